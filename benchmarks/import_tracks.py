"""Benchmark: `followme data import --format ngsim` on a generated NGSIM-format CSV, in rows per second.

Writes a trajectory CSV in NGSIM's schema (all 25 columns, vehicles following each other at
10 Hz, feet) of ``--rows`` rows in chunks, then times, on one core and in the same run:

- baseline: reading the same file with Python's csv module, nothing else;
- import: ``import_tracks("ngsim", ...)`` (parse, check, convert, write the track table);
- import with ``--frame-rate 5`` resampling;
- import of the same rows saved as a spreadsheet program does (every row has a quoted number with
  thousands separators, so every row goes through the csv module: the reader's slow path).

The reader is CSV-correct on every path: lines without quotes and with the header's number of
fields go to numpy's C reader (splitting at commas is all of CSV there), any other line to the
csv module.

The target is at least 1 million rows per 10 s (100,000 rows/s). Peak RSS is printed too: the
import streams, so it stays flat however large the file.

    OMP_NUM_THREADS=1 nice -n 10 python benchmarks/import_tracks.py [--rows 1000000] [--dir /tmp/ngsim-bench]
"""

from __future__ import annotations

import argparse
import csv
import resource
import shutil
import time
from pathlib import Path

import numpy as np

from followme_core.data.track_import import import_tracks

COLUMNS = (
    "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_length,v_Width,v_Class,"
    "v_Vel,v_Acc,Lane_ID,O_Zone,D_Zone,Int_ID,Section_ID,Direction,Movement,Preceding,Following,"
    "Space_Headway,Time_Headway,Location"
)
TARGET_ROWS_PER_S = 100_000


def write_ngsim(path: Path, rows: int, frames_per_vehicle: int = 500, lanes: int = 5, spreadsheet: bool = False) -> None:
    """``rows`` rows of NGSIM-like trajectories: vehicle v follows v - lanes in its lane, sorted by vehicle then frame.

    ``spreadsheet``: Global_Time written as a spreadsheet program saves it, quoted with thousands separators.
    """
    vehicles = -(-rows // frames_per_vehicle)
    rng = np.random.default_rng(0)
    with open(path, "w") as handle:
        handle.write(COLUMNS + "\n")
        written = 0
        for v in range(1, vehicles + 1):
            n = min(frames_per_vehicle, rows - written)
            entry = (v // lanes) * 3
            frames = entry + np.arange(n)
            y = 6.0 * np.arange(n) + rng.uniform(0, 5)
            lane = v % lanes + 1
            preceding = v - lanes if v > lanes else 0
            following = v + lanes if v + lanes <= vehicles else 0
            lines = (
                f"{v},{f},{n},{_time(1118846980000 + 100 * f, spreadsheet)},{6.0 + 12 * (lane - 1):.3f},{yy:.3f},{6042000 + yy:.3f},{2133000 + yy:.3f},"
                f"15.0,6.0,2,40.00,0.00,{lane},101,201,0,0,2,1,{preceding},{following},80.00,2.00,us-101\n"
                for f, yy in zip(frames.tolist(), y.tolist())
            )
            handle.writelines(lines)
            written += n


def _time(ms: int, spreadsheet: bool) -> str:
    return f'"{ms:,}"' if spreadsheet else str(ms)


def csv_read(path: Path) -> int:
    with open(path, newline="") as handle:
        return sum(1 for _ in csv.reader(handle)) - 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rows", type=int, default=1_000_000)
    parser.add_argument("--dir", type=Path, default=Path("/tmp/followme-import-bench"))
    args = parser.parse_args()
    shutil.rmtree(args.dir, ignore_errors=True)
    args.dir.mkdir(parents=True)
    src = args.dir / "trajectories.csv"
    write_ngsim(src, args.rows)
    print(f"NGSIM-format CSV: {args.rows} rows, {src.stat().st_size / 1e6:.0f} MB (machine shared and loaded: compare within this run)")
    results = []
    started, cpu = time.perf_counter(), time.process_time()
    count = csv_read(src)
    results.append(("csv.reader only (baseline)", count, time.perf_counter() - started, time.process_time() - cpu))
    quoted = args.dir / "trajectories-spreadsheet.csv"
    write_ngsim(quoted, args.rows, spreadsheet=True)
    runs = (
        ("import --format ngsim", src, None),
        ("import --format ngsim --frame-rate 5", src, 5.0),
        ("import, every row quoted (csv module)", quoted, None),
    )
    for label, path, rate in runs:
        out = args.dir / f"out-{label}"
        started, cpu = time.perf_counter(), time.process_time()
        report = import_tracks("ngsim", path, out, frame_rate=rate)
        results.append((label, report["rows_read"], time.perf_counter() - started, time.process_time() - cpu))
    baseline = results[0][1] / results[0][2]
    print(f"{'step':42s} {'rows':>10s} {'seconds':>8s} {'rows/s':>10s} {'vs baseline':>11s} {'CPU s':>6s} {'rows/CPU s':>11s}")
    for label, rows, seconds, cpu_seconds in results:
        print(
            f"{label:42s} {rows:10d} {seconds:8.2f} {rows / seconds:10,.0f} {rows / seconds / baseline:10.2f}x "
            f"{cpu_seconds:6.2f} {rows / cpu_seconds:11,.0f}"
        )
    rate = results[1][1] / results[1][2]
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"target >= {TARGET_ROWS_PER_S:,} rows/s (1 M rows per 10 s): {'met' if rate >= TARGET_ROWS_PER_S else 'NOT met'} "
        f"({rate:,.0f} rows/s); peak RSS {peak_mb:.0f} MB"
    )
    shutil.rmtree(args.dir, ignore_errors=True)


if __name__ == "__main__":
    main()
