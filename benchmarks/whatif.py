"""Route design throughput: ``whatif`` on 100 candidate plans of one scene, one batched call against the
per-candidate loop it replaces, and ``--optimise`` over a 3-parameter grid; one onnxruntime thread.

    python benchmarks/whatif.py                                                     # models_onnx/stgcnn-plan-8s.onnx
    python benchmarks/whatif.py --model models_onnx/stgcnn-plan-3s.onnx --horizon-frames 30

Targets (issue 18): 100 candidates with K = 20 through the ONNX model under 50 ms in total; an
optimise over >= 500 candidates under 1 s. The scene is a FollowMe test window whose ego turns
within the horizon (a synthetic one where the recordings are absent). Each row is the median of
``--repeat`` runs after one warm-up; route-follow and idm (numpy) run the same workload for
comparison.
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
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()

    from followme_core import FollowMeError
    from followme_core.api import create_predictor
    from followme_core.runtime import OnnxPredictor
    from followme_core.whatif import edited_candidates, optimise, whatif

    label, scene = turning_scene(args.horizon_frames)
    scene = type(scene)(scene.obs, scene.classes, None, scene.source, scene.start_frame, scene.lead_plan)
    models = {}
    try:
        model_label = f"onnx {args.model.name}"
        onnx = OnnxPredictor(args.model, threads=1)
        if onnx.plan_form is None:
            raise FollowMeError(f"{args.model} takes no lead plan")
        models[model_label] = onnx
    except FollowMeError as exc:
        model_label = None
        print(f"no plan ONNX model here ({exc}); timing the numpy plan predictors only")
    models.update({"route-follow (numpy)": create_predictor("route-follow"), "idm (numpy)": create_predictor("idm")})
    candidates = edited_candidates(scene.lead_plan, CANDIDATE_GRID, include_base=False)
    print(
        f"scene {label}; {len(candidates)} candidates, K = {args.samples}, {args.horizon_frames} frames; one thread; median of {args.repeat}"
    )
    print("(timed on the machine this ran on; compare rows of one run only)\n")
    grid_size = int(np.prod([len(v) for v in OPTIMISE_GRID.values()]))
    print(f"milliseconds, wall / CPU; optimise: the {grid_size}-candidate grid, edits, prediction and measures")
    print(f"{'model':50s} {'batched':>15s} {'loop':>17s} {'loop/batched':>13s} {'optimise':>17s}")
    for name, model in models.items():
        batched = median_ms(lambda model=model: whatif(model, scene, candidates, args.samples), args.repeat)
        loop = median_ms(lambda model=model: [whatif(model, scene, [c], args.samples) for c in candidates], max(1, args.repeat // 3))
        optimised = median_ms(
            lambda model=model: optimise(model, scene, scene.lead_plan, OPTIMISE_GRID, min_time_gap_s=1.0, num_samples=args.samples),
            max(1, args.repeat // 3),
        )
        print(
            f"{name:50s} {batched[0]:7.1f} / {batched[1]:6.1f} {loop[0]:8.1f} / {loop[1]:6.1f} {loop[1] / batched[1]:13.1f} "
            f"{optimised[0]:8.1f} / {optimised[1]:6.1f}"
        )
    edits = median_ms(lambda: edited_candidates(scene.lead_plan, OPTIMISE_GRID), max(1, args.repeat // 3))
    print(f"\nof which: making the {grid_size} edited plans {edits[0]:.1f} / {edits[1]:.1f} ms")
    if model_label is not None:
        predict_only = median_ms(lambda: models[model_label].predict(_batch(scene, candidates), args.samples), args.repeat)
        print(f"          the ONNX predict call of the 100 candidates {predict_only[0]:.1f} / {predict_only[1]:.1f} ms")


def _batch(scene, candidates):
    from followme_core import Batch, LeadPlan

    count = len(candidates)
    return Batch(
        np.repeat(scene.obs[None], count, 0),
        np.repeat(scene.classes[None], count, 0),
        np.ones((count, scene.num_vehicles), bool),
        scene.lead_plan.pred_len,
        None,
        (scene.source,) * count,
        np.full(count, scene.start_frame),
        LeadPlan.concatenate([c.plan for c in candidates]),
    )


if __name__ == "__main__":
    main()
