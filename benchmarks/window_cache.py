"""Benchmark: windowing and caching 1 million track windows, and one pass over them, in peak resident memory.

Writes synthetic highway recordings in the track format (feet, 10 Hz; see
``followme_plugins.datasets.synthetic.highway_tracks``) with enough followers for ``--windows``
train windows at 3 s, then runs two fresh processes, each measured with ``getrusage``
(``ru_maxrss``, which counts memory-mapped file pages too) and /proc/self/status:

- build: ``TracksDataset.windows("train", "3s")``: read the tables, cut the windows and stream
  them into the memory-mapped cache;
- pass: open the cache and score the constant-velocity predictor on every window
  (``followme_core.scoring.evaluation.evaluate``, batches of 4096), the access pattern of an evaluation;
- train (with ``--train``): one epoch of ``followme train --predictor stgcnn --dataset tracks`` (the
  ``default`` recipe, validation included) over the cached windows.

RssAnon and RssFile are the process's private and file-backed resident memory at the end of a
phase: the pass's file pages are the cache's, shared by every process that maps it and dropped
by the kernel under memory pressure.

The baseline, in the same run, is the size of the windows' arrays: what a cache that loads
everything into memory would hold. The target is a peak RSS under 2 GB for the build.

    OMP_NUM_THREADS=1 nice -n 10 python benchmarks/window_cache.py [--windows 1000000] [--max-others 4] [--dir /tmp/window-bench] [--train]
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

TARGET_BYTES = 2 * 1024**3
FOLLOWERS_PER_RECORDING = 36  # 4 lanes of 10 vehicles, the first of each lane has no lead
DURATION_S = 600.0


def generate(root: Path, windows: int) -> int:
    from followme_plugins.datasets.synthetic import write_highway_tracks
    from followme_core.data.windows import WindowProtocol, start_frames

    per_recording = FOLLOWERS_PER_RECORDING * len(start_frames(int(DURATION_S * 10), WindowProtocol(pred_len=30)))
    recordings = -(-windows // per_recording)
    write_highway_tracks(root, recordings=(recordings, 1, 1), duration_s=DURATION_S, lanes=4, vehicles_per_lane=10)
    return recordings


def memory_status() -> dict[str, float]:
    status = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "RssAnon", "RssFile"):
            status[key] = int(value.split()[0]) / 1024
    usage = resource.getrusage(resource.RUSAGE_SELF)
    status["peak_rss_mb"] = usage.ru_maxrss / 1024
    status["cpu_seconds"] = usage.ru_utime + usage.ru_stime
    return status


def phase(name: str, root: Path, cache: Path, max_others: int | None) -> None:
    from followme_plugins.datasets.tracks import TracksDataset

    started = time.perf_counter()
    if name == "train":
        from followme_cli.main import cli

        data = ["--dataset", "tracks", "--data", str(root), "--cache-dir", str(cache)]
        run = ["--horizon", "3s", "--epochs", "1", "--threads", "2", "--out", str(root.parent / "run")]
        cli(["train", "--predictor", "stgcnn", *data, *run], standalone_mode=False)
        print(json.dumps({"seconds": time.perf_counter() - started, **memory_status()}))
        return
    dataset = TracksDataset(root, cache_dir=cache, max_others=max_others)
    windows = dataset.windows("train", "3s")
    result: dict[str, object] = {"windows": len(windows.batch), "vehicles": int(windows.batch.obs.shape[2])}
    if name == "pass":
        from followme_core.api import create_metrics, create_predictor
        from followme_core.scoring.evaluation import evaluate

        scores = evaluate(
            create_predictor("constant-velocity", frame_rate=10.0),
            windows.batch,
            create_metrics(["ade", "fde"]),
            num_samples=1,
            batch_size=4096,
        ).metrics
        result["scores_ft"] = scores
    result["seconds"] = time.perf_counter() - started
    result.update(memory_status())
    print(json.dumps(result))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--windows", type=int, default=1_000_000)
    parser.add_argument("--max-others", type=int, default=4)
    parser.add_argument("--dir", type=Path, default=Path("/tmp/followme-window-bench"))
    parser.add_argument("--train", action="store_true", help="Also train stgcnn for one epoch on the cached windows.")
    parser.add_argument("--phase", choices=("build", "pass", "train"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    root, cache = args.dir / "tracks", args.dir / "cache"
    if args.phase:
        phase(args.phase, root, cache, args.max_others)
        return
    shutil.rmtree(args.dir, ignore_errors=True)
    started = time.perf_counter()
    recordings = generate(root, args.windows)
    (root / "followme-tracks.json").write_text(json.dumps({"max_others": args.max_others}))  # read by `followme train`
    rows = sum(1 for table in (root / "train").glob("*.csv") for _ in open(table)) - recordings
    print(
        f"{recordings} synthetic highway recordings, {rows} rows, written in {time.perf_counter() - started:.0f} s "
        f"(machine shared and loaded: compare within this run)"
    )
    results = {}
    for name in ("build", "pass", "train") if args.train else ("build", "pass"):
        proc = subprocess.run(
            [sys.executable, __file__, "--phase", name, "--dir", str(args.dir), "--max-others", str(args.max_others)],
            capture_output=True,
            text=True,
            check=True,
        )
        results[name] = json.loads(proc.stdout.strip().splitlines()[-1])
    entry = next(cache.glob("windows/tracks-train-3s-*"))  # the train split's entry (train also caches val)
    on_disk = sum(f.stat().st_size for f in entry.iterdir())
    windows = results["build"]["windows"]
    print(
        f"{windows} windows of up to {results['build']['vehicles']} vehicles (max_others {args.max_others}); "
        f"arrays {on_disk / 1e9:.2f} GB ({on_disk / windows:.0f} bytes per window) = the in-memory baseline"
    )
    print(
        f"{'phase':8s} {'seconds':>8s} {'CPU s':>7s} {'peak RSS MB':>12s} {'RssAnon MB':>11s} {'RssFile MB':>11s} {'peak / baseline':>16s}"
    )
    for name, r in results.items():
        print(
            f"{name:8s} {r['seconds']:8.1f} {r['cpu_seconds']:7.1f} {r['peak_rss_mb']:12.0f} {r['RssAnon']:11.0f} {r['RssFile']:11.0f} "
            f"{r['peak_rss_mb'] * 2**20 / on_disk:15.2f}x"
        )
    for name, r in results.items():
        peak = r["peak_rss_mb"] * 2**20
        print(f"target: {name} peak RSS < 2 GiB: {'met' if peak < TARGET_BYTES else 'NOT met'} ({peak / 2**30:.2f} GiB)")
    print(f"pass scores (constant velocity, ft): {results['pass']['scores_ft']}")
    shutil.rmtree(args.dir, ignore_errors=True)


if __name__ == "__main__":
    main()
