"""Route design throughput: ``whatif`` on 100 candidate plans of one scene, one batched call against the
per-candidate loop it replaces, and ``--optimise`` over a 3-parameter grid; one onnxruntime thread.

The ONNX model runs twice: on its candidate-plans graph (the card's ``candidates``: the scene's part
of the network once, the plan encoder and head per candidate) and, as before that graph existed, on
its main graph with the scene repeated once per candidate (``OnnxPredictor(..., candidates=False)``).

    python benchmarks/whatif.py                                                     # models_onnx/stgcnn-plan-8s.onnx
    python benchmarks/whatif.py --model models_onnx/stgcnn-plan-3s.onnx --horizon-frames 30

Targets (issue 18): 100 candidates with K = 20 through the ONNX model under 50 ms in total; an
optimise over >= 500 candidates under 1 s. The scene is a FollowMe test window whose ego turns
within the horizon (a synthetic one where the recordings are absent). Each row is the median of
``--repeat`` runs after one warm-up; route-follow and idm (numpy) run the same workload for
comparison. The loop column is always the loop the batched call replaces: one ``whatif`` call per
candidate, each a ``predict`` of one window (for the ONNX model, on its main graph).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from inference import percentiles

os.environ.setdefault("OMP_NUM_THREADS", "1")
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "followme" / "processed" / "test"
MODELS = Path(__file__).resolve().parents[1] / "models_onnx"
CANDIDATE_GRID = {
    "shift_lateral": [-4.0, -2.0, 0.0, 2.0, 4.0],
    "speed_scale": [0.8, 0.9, 1.0, 1.1, 1.2],
    "turn_radius_scale": [0.8, 1.0, 1.2, 1.4],
}
OPTIMISE_GRID = {
    "shift_lateral": list(np.linspace(-6, 6, 11)),
    "speed_scale": list(np.linspace(0.8, 1.2, 7)),
    "turn_radius_scale": list(np.linspace(0.7, 1.4, 9)),
}


def turning_scene(pred_len: int):
    """A window whose ego turns (> 60 degrees) within the horizon, with its recorded lead plan."""
    from followme_core.api import scene_from_recording
    from followme_core.scoring.analysis import heading_change_degrees

    files = sorted(DATA.glob("*.npy"))
    if files:
        path = files[0]
        recording = np.load(path, allow_pickle=False)
        for start in range(0, len(recording) - pred_len - 11, 10):
            scene = scene_from_recording(path, start, pred_len)
            if abs(heading_change_degrees(scene.future)) > 60 and scene.lead_plan.valid[0].sum() > pred_len + 40:
                return f"{path.name}:{start}", scene
    from followme_core.api import open_dataset

    batch = open_dataset("synthetic", num_recordings=(1, 1, 1)).windows("test", f"{pred_len // 10}s").batch
    turning = [i for i in range(len(batch)) if abs(heading_change_degrees(batch.future[i])) > 60]
    return f"synthetic test window {turning[0]}", batch.scene(turning[0])


def median_ms(call, repeat: int) -> tuple[float, float]:
    """Median wall-clock and process CPU milliseconds of ``call`` over ``repeat`` runs after a warm-up. With one
    thread, the CPU time is what the call costs a core of its own; on a shared, loaded machine the wall time
    also counts the waits for one."""
    call()  # warm-up: sessions, caches
    wall, cpu = [], []
    for _ in range(repeat):
        start, start_cpu = time.perf_counter(), time.process_time()
        call()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return percentiles(wall)[0], percentiles(cpu)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=MODELS / "stgcnn-plan-8s.onnx", help="An exported plan model (.onnx).")
    parser.add_argument("--horizon-frames", type=int, default=80)
    parser.add_argument("--samples", type=int, default=20)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()

    from followme_core import Batch, FollowMeError, LeadPlan
    from followme_core.api import create_predictor
    from followme_core.runtime import OnnxPredictor
    from followme_core.whatif import edited_candidates, following_measures, optimise, whatif

    label, scene = turning_scene(args.horizon_frames)
    scene = type(scene)(scene.obs, scene.classes, None, scene.source, scene.start_frame, scene.lead_plan)
    models = {}
    try:
        onnx = OnnxPredictor(args.model, threads=1)
        if onnx.plan_form is None:
            raise FollowMeError(f"{args.model} takes no lead plan")
        repeated = OnnxPredictor(args.model, threads=1, candidates=False)
        if onnx.use_candidates_graph:
            models[f"onnx {args.model.name}, candidates graph"] = (onnx, repeated)
        models[f"onnx {args.model.name}, scene repeated (before)"] = (repeated, repeated)
    except FollowMeError as exc:
        onnx = None
        print(f"no plan ONNX model here ({exc}); timing the numpy plan predictors only")
    models.update({name: (create_predictor(name), create_predictor(name)) for name in ("route-follow", "idm")})
    candidates = edited_candidates(scene.lead_plan, CANDIDATE_GRID, include_base=False)
    print(
        f"scene {label}; {len(candidates)} candidates, K = {args.samples}, {args.horizon_frames} frames; one thread; median of {args.repeat}"
    )
    print("(timed on the machine this ran on; compare rows of one run only)\n")
    grid_size = int(np.prod([len(v) for v in OPTIMISE_GRID.values()]))
    print(f"milliseconds, wall / CPU; optimise: the {grid_size}-candidate grid, edits, prediction and measures")
    print(f"{'model':50s} {'batched':>15s} {'loop':>17s} {'loop/batched':>13s} {'optimise':>17s}")
    for name, (model, per_candidate) in models.items():
        batched = median_ms(lambda model=model: whatif(model, scene, candidates, args.samples), args.repeat)
        loop = median_ms(lambda model=per_candidate: [whatif(model, scene, [c], args.samples) for c in candidates], args.repeat)
        optimised = median_ms(
            lambda model=model: optimise(model, scene, scene.lead_plan, OPTIMISE_GRID, min_time_gap_s=1.0, num_samples=args.samples),
            args.repeat,
        )
        print(
            f"{name:50s} {batched[0]:7.1f} / {batched[1]:6.1f} {loop[0]:8.1f} / {loop[1]:6.1f} {loop[1] / batched[1]:13.1f} "
            f"{optimised[0]:8.1f} / {optimised[1]:6.1f}"
        )
    edits = median_ms(lambda: edited_candidates(scene.lead_plan, OPTIMISE_GRID), args.repeat)
    print(f"\nof which: making the {grid_size} edited plans {edits[0]:.1f} / {edits[1]:.1f} ms")
    plans = LeadPlan.concatenate([c.plan for c in candidates])
    if onnx is not None:
        batch = Batch.for_plans(scene, plans)
        if onnx.use_candidates_graph:
            graph = median_ms(lambda: onnx.predict_plans(scene, plans, args.samples), args.repeat)
            print(f"          the ONNX call of the {len(candidates)} candidates, candidates graph {graph[0]:.1f} / {graph[1]:.1f} ms")
        before = median_ms(lambda: repeated.predict(batch, args.samples), args.repeat)
        print(f"          the ONNX call of the {len(candidates)} candidates, scene repeated {before[0]:.1f} / {before[1]:.1f} ms")
        samples = onnx.predict_plans(scene, plans, args.samples)
        start = batch.last_ego_position
        measures = median_ms(lambda: following_measures(samples, plans, start), args.repeat)
        print(f"          the following measures of the {len(candidates)} candidates {measures[0]:.1f} / {measures[1]:.1f} ms")


if __name__ == "__main__":
    main()
