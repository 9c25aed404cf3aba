"""Closed-loop simulation cost: 32 drivers over a whole ~3000-frame recording, re-planning at 1 Hz with an ONNX plan
model, one candidate, on one core, beside the open-loop ``whatif`` call of the same model in the same run.

    python benchmarks/simulate.py                                           # models_onnx/simulator.onnx, else stgcnn-plan-3s
    python benchmarks/simulate.py --model models_onnx/stgcnn-plan-3s.onnx --drivers 32 --repeat 3

Target (issue 28): at most 5 s of CPU time for the rollout with its measures and collision checks, with
the simulator model. The baseline is one ``whatif`` call of the same model on the recording's middle
window with K = D samples: one batched model call for D futures, what one re-plan of the rollout
costs at the least. The rollout's overhead is its CPU time per re-plan over that call's. The
recording is the longest FollowMe test recording with traffic (a synthetic 5-minute drive where the recordings are
absent). CPU time is process time with one onnxruntime thread and ``OMP_NUM_THREADS=1``; each row is
the median of ``--repeat`` runs after a warm-up.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "followme" / "processed" / "test"
MODELS = Path(__file__).resolve().parents[1] / "models_onnx"


def longest_recording(data: Path) -> tuple[str, np.ndarray]:
    """The longest FollowMe test recording with traffic in ``data`` (the others' collision checks are part of
    the workload), or a synthetic 5-minute drive with traffic."""
    files = sorted(data.glob("*.npy"))
    if files:
        recordings = {path.name: np.load(path, allow_pickle=False) for path in files}
        name = max(recordings, key=lambda n: (recordings[n].shape[1] > 2, len(recordings[n])))
        return name, recordings[name]
    from followme_plugins.datasets.simulator.drive import simulate_drive

    return "synthetic 300 s drive", simulate_drive(0, duration_s=300.0, lead_speed_mph=40.0, traffic=True).recording()


def median_cpu_s(call, repeat: int) -> tuple[float, float]:
    """Median wall and process CPU seconds of ``call`` over ``repeat`` runs after a warm-up."""
    call()
    wall, cpu = [], []
    for _ in range(repeat):
        start, start_cpu = time.perf_counter(), time.process_time()
        call()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return float(np.median(wall)), float(np.median(cpu))


def main() -> None:
    default = MODELS / "simulator.onnx"
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=default if default.is_file() else MODELS / "stgcnn-plan-3s.onnx")
    parser.add_argument("--drivers", type=int, default=32)
    parser.add_argument("--replan", type=float, default=1.0, help="Seconds between predictions.")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--data", type=Path, default=DATA, help="The FollowMe test recordings (processed/test).")
    args = parser.parse_args()

    from followme_core.data.windows import WindowProtocol, windows_from_recordings
    from followme_core.lead_plan import plan_first_frame
    from followme_core.runtime import OnnxPredictor
    from followme_core.simulation.measures import rollout_measures
    from followme_core.simulation.rollout import replan_schedule, simulate
    from followme_core.whatif import Candidate, whatif

    name, recording = longest_recording(args.data)
    model = OnnxPredictor(args.model, threads=1)
    predictions = len(replan_schedule(len(recording), model.obs_len, model.pred_len, int(round(args.replan * 10))))
    print(f"{name}: {len(recording)} frames ({len(recording) / 600:.1f} min), {recording.shape[1] - 2} other rows")
    print(
        f"model {args.model.name}; {args.drivers} drivers, re-planning every {args.replan:g} s ({predictions} predictions), one candidate"
    )
    print(f"one thread; median of {args.repeat} after a warm-up (timed on the machine this ran on; compare rows of one run only)\n")

    rollouts = simulate(model, recording, name, drivers=args.drivers, replan_s=args.replan)
    rollout_only = median_cpu_s(lambda: simulate(model, recording, name, drivers=args.drivers, replan_s=args.replan), args.repeat)
    measures_only = median_cpu_s(lambda: rollout_measures(rollouts, recording), args.repeat)
    both = median_cpu_s(
        lambda: rollout_measures(simulate(model, recording, name, drivers=args.drivers, replan_s=args.replan), recording), args.repeat
    )
    middle = len(recording) // 2  # a window where the lead drives (it stands still at some recordings' start)
    protocol = WindowProtocol(pred_len=model.pred_len, stride=1, lead_plan_from=plan_first_frame(10.0))
    scene = windows_from_recordings([(name, recording)], protocol, lambda n, r, s: s == middle).batch.scene(0)
    scene = type(scene)(scene.obs, scene.classes, None, scene.source, scene.start_frame, scene.lead_plan)
    candidate = [Candidate("recorded", scene.lead_plan)]
    baseline = median_cpu_s(lambda: whatif(model, scene, candidate, args.drivers), max(args.repeat, 20))

    rows = [
        ("whatif: one window, K = D samples (open loop)", baseline),
        ("simulate: the rollout", rollout_only),
        ("route measures and collision checks", measures_only),
        ("simulate + measures (the target's workload)", both),
    ]
    print(f"{'':52s} {'wall s':>9s} {'CPU s':>9s}")
    for label, (wall, cpu) in rows:
        print(f"{label:52s} {wall:9.4f} {cpu:9.4f}")
    per_prediction = rollout_only[1] / predictions
    print(
        f"\nper re-plan: {1000 * per_prediction:.2f} ms CPU against {1000 * baseline[1]:.2f} ms for the whatif call "
        f"(ratio {per_prediction / baseline[1]:.2f}); whole route: {both[1] / baseline[1]:.0f} whatif calls' CPU"
    )
    print(f"target: simulate + measures <= 5 s CPU: {both[1]:.2f} s ({'met' if both[1] <= 5.0 else 'NOT met'} with {args.model.name})")


if __name__ == "__main__":
    main()
