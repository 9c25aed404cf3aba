"""Kinematic realism of the shipped models' samples on the FollowMe test split (``kinematic-realism``).

    python benchmarks/kinematics.py [--split test] [--samples 20] [--models models_onnx/stgcnn-plan-8s.onnx ...]

For every shipped ``.onnx`` (default: all of ``models_onnx/``) and the numpy baselines (constant-velocity,
idm with its defaults, route-follow) at each horizon the model covers: best-of-K ADE beside the samples' mean
|dv/dt| (central differences of the step speeds, the first step from the last observed position), the
forward-difference |dv/dt|, the mean |jerk| and the fraction of steps reversing direction, and the true
futures' values of each; the ratio of the samples' central |dv/dt| to the truth's (the issue's target: at most
1.5). One markdown table on stdout, progress on stderr. The same numbers as
``followme eval --predictor onnx --model FILE --horizon H --metrics ade,fde,kinematic-realism``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

BASELINES = ("constant-velocity", "idm", "route-follow")
HORIZONS = ("3s", "5s", "8s")


def main() -> None:
    from followme_core.api import create_predictor, evaluate, load_model, open_dataset

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="test")
    parser.add_argument("--samples", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--models", nargs="*", default=None, help="Exported models (default: every models_onnx/*.onnx but candidates graphs)."
    )
    args = parser.parse_args()
    root = Path(__file__).resolve().parent.parent / "models_onnx"
    models = args.models or sorted(str(p) for p in root.glob("*.onnx") if not p.name.endswith(".candidates.onnx"))
    dataset = open_dataset("followme")
    runs = [(Path(m).stem, lambda m=m: load_model(m, threads=1)) for m in models]
    runs += [(f"{name} ({h})", lambda name=name: create_predictor(name, frame_rate=10.0)) for name in BASELINES for h in HORIZONS]
    print(
        f"followme {args.split}, K = {args.samples}, seed {args.seed}; |dv/dt| ft/s^2 (central / forward differences), |jerk| ft/s^3, "
        "reversals: fraction of steps; each samples / truth\n"
    )
    print("| model | horizon | windows | ADE ft | mean abs dv/dt, central: samples / truth (ratio) | forward | jerk | reversals |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, make in runs:
        predictor = make()
        horizon = label.rsplit("(", 1)[1].rstrip(")") if "(" in label else predictor.card["horizon"]
        print(f"followme: {label} at {horizon}", file=sys.stderr)
        report = evaluate(predictor, dataset, args.split, horizon, ["ade", "kinematic-realism"], args.samples, args.seed).report
        k = report["metrics"]["kinematic-realism"]
        print(
            f"| {label.split(' (')[0]} | {horizon} | {report['n_windows']} | {report['metrics']['ade']:.3f} | "
            f"{k['accel_ft_s2']:.2f} / {k['true_accel_ft_s2']:.2f} ({k['accel_ratio']:.1f}x) | "
            f"{k['accel_forward_ft_s2']:.2f} / {k['true_accel_forward_ft_s2']:.2f} | {k['jerk_ft_s3']:.1f} / {k['true_jerk_ft_s3']:.2f} | "
            f"{k['reversal_fraction']:.4f} / {k['true_reversal_fraction']:.4f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
