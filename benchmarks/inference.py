"""Inference latency and throughput of an exported model: onnxruntime (1 and 2 threads) against
torch eager on the same model, in one run. Prints a table and the ratios.

    python benchmarks/inference.py models_onnx/stgcnn-default-3s.onnx [--scenes 500]
    python benchmarks/inference.py models_onnx/stgcnn-plan-3s.onnx      # with the lead's plan as an input

Latency: one scene per call, 20 samples, p50/p99 over many real test windows (the whole
predict path: centring, seeded noise, the session, adding the origin back), after one warm-up
pass over the scenes, in which the runtime makes its sessions specialised to each vehicle count
(their one-off cost is printed); "dynamic session" is the same runtime without them. Throughput:
windows per second at batch 256. The floor is onnxruntime's fixed cost per run, measured with a
trivial one-node graph in the same run. ``--cpu-time`` times each call by this process's CPU
time instead of the wall clock: on a machine whose cores other jobs share, that is what a call
costs a core of its own (meaningful for the one-thread rows; two threads' spinning counts in).
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import numpy as np


def percentiles(seconds: list[float]) -> tuple[float, float]:
    ms = np.array(seconds) * 1e3
    return float(np.percentile(ms, 50)), float(np.percentile(ms, 99))


def time_calls(call, items, clock=time.perf_counter, repeat: int = 1) -> list[float]:
    """Seconds of each ``call(item)`` after a warm-up pass, by ``clock`` (wall, or ``time.process_time``)."""
    for item in items:  # warm-up
        call(item)
    out = []
    for _ in range(repeat):
        for item in items:
            start = clock()
            call(item)
            out.append(clock() - start)
    return out


def trivial_session_seconds(threads: int, runs: int = 2000) -> list[float]:
    import onnxruntime
    from onnx import TensorProto, helper

    graph = helper.make_graph(
        [helper.make_node("Identity", ["x"], ["y"])],
        "trivial",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    session = onnxruntime.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])
    x = {"x": np.zeros(1, np.float32)}
    return time_calls(lambda _: session.run(None, x), list(range(runs)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", type=Path)
    parser.add_argument("--scenes", type=int, default=500)
    parser.add_argument("--samples", type=int, default=20)
    parser.add_argument("--cpu-time", action="store_true", help="Time calls by process CPU time, not wall time.")
    args = parser.parse_args()
    clock = time.process_time if args.cpu_time else time.perf_counter

    import torch

    from followme_core.api import create_predictor, open_dataset
    from followme_core.runtime import OnnxPredictor, read_card
    from followme_core.seeding import standard_normal

    card = read_card(args.model)
    windows = open_dataset(card.get("dataset", "followme")).windows("test", card["horizon"]).batch
    scenes = [windows[i : i + 1] for i in range(min(args.scenes, len(windows)))]
    big = windows[:256]

    runtimes = {f"{threads} thread{'s' if threads > 1 else ''}": OnnxPredictor(args.model, threads) for threads in (1, 2)}
    runtimes["1 thread, dynamic session"] = OnnxPredictor(args.model, 1, specialise=False)
    start = time.perf_counter()
    runtimes["1 thread"].predict(scenes[0], args.samples)
    first_call = time.perf_counter() - start
    predictor = create_predictor(card["predictor"], card.get("source_checkpoint"))
    module = predictor.export_module(card["obs_len"], card["pred_len"]).eval()
    inputs = list(card["inputs"])

    def torch_predict(batch):
        origin = batch.last_ego_position
        feeds = {
            "obs": torch.tensor(np.where(batch.mask[:, None, :, None], batch.obs - origin[:, None, None], 0.0), dtype=torch.float32),
            "classes": torch.tensor(batch.classes, dtype=torch.int64),
            "mask": torch.tensor(batch.mask, dtype=torch.float32),
            "noise": torch.tensor(standard_normal(0, batch, (args.samples, *card["noise"]["dims"])), dtype=torch.float32),
        }
        if "plan" in inputs:  # a model that reads the lead's plan
            feeds["plan"] = torch.tensor(batch.lead_plan.positions - origin[:, None], dtype=torch.float32)
            feeds["plan_valid"] = torch.tensor(batch.lead_plan.valid, dtype=torch.float32)
        with torch.inference_mode():
            return module(*(feeds[name] for name in inputs)).numpy() + origin[:, None, None]

    rows = []
    for label, runtime in runtimes.items():
        latency = percentiles(time_calls(lambda b, r=runtime: r.predict(b, args.samples), scenes, clock))
        start = time.perf_counter()
        for _ in range(5):
            runtime.predict(big, args.samples)
        rows.append((f"onnxruntime, {label}", *latency, 5 * len(big) / (time.perf_counter() - start)))
    for threads in (1, 2):
        torch.set_num_threads(threads)
        latency = percentiles(time_calls(torch_predict, scenes, clock))
        start = time.perf_counter()
        for _ in range(5):
            torch_predict(big)
        rows.append((f"torch eager, {threads} thread{'s' if threads > 1 else ''}", *latency, 5 * len(big) / (time.perf_counter() - start)))
    floor = percentiles(trivial_session_seconds(1))

    timed_by = "process CPU time" if args.cpu_time else "wall time"
    print(f"model {args.model} ({card['predictor']}, {card['horizon']}), {len(scenes)} scenes, K = {args.samples}, latency by {timed_by}")
    width = max(len(row[0]) for row in rows) + 2
    print(f"{'engine':<{width}}{'p50 ms/scene':>14}{'p99 ms/scene':>14}{'windows/s @256':>16}")
    for name, p50, p99, rate in rows:
        print(f"{name:<{width}}{p50:>14.3f}{p99:>14.3f}{rate:>16.0f}")
    print(f"{'trivial graph, 1 thread':<{width}}{floor[0]:>14.3f}{floor[1]:>14.3f}")
    torch_1 = next(r for r in rows if r[0] == "torch eager, 1 thread")
    print(
        f"ratio torch eager / onnxruntime (1 thread, p50): {torch_1[1] / rows[0][1]:.1f}x "
        f"(dynamic session only: {torch_1[1] / rows[2][1]:.1f}x)"
    )
    print(
        f"specialised sessions: {runtimes['1 thread'].specialised_session_count} (one per vehicle count); "
        f"the first call of a vehicle count, which makes one, takes {first_call * 1e3:.0f} ms"
    )
    print(f"peak resident memory: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
