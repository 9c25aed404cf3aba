"""Closed-loop check of a simulator model against the real drivers, recording by recording.

Rolls the model out with ``followme_core.simulation.rollout.simulate`` over whole FollowMe recordings
(D drivers each, re-planning every second) and measures, for the simulated drivers and for the real
one on the same frames (after the warm start, where the lead moves faster than 5 ft/s): collisions
with the lead (overlapping 15 x 6 ft boxes), closest approach (centre to centre), the spread of
longitudinal acceleration and jerk, and the median time gap and distance to the lead. With
``--effect``, the held-out speed effect: per participant who drove both lead speeds, the median time
gap and distance gap at 40 mph minus at 30 mph (means over the participant's recordings of each
speed), averaged over participants, simulated against real, with a bootstrap 95% interval over
participants. A model ignoring the lead's speed (the null, "no response") has an effect of 0.

    python benchmarks/simulator_closed_loop.py --model models_onnx/simulator.onnx --split val --json
    python benchmarks/simulator_closed_loop.py --model models_onnx/simulator-30mph.onnx --split all --effect --json

Feet, seconds. Progress on stderr, the table (or ``--json``, one object) on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from followme_core.api import open_dataset
from followme_core.data.recordings import load_recording
from followme_core.paths import strict_json
from followme_core.runtime import OnnxPredictor
from followme_core.simulation.collisions import collisions
from followme_core.simulation.features import trace_features
from followme_core.simulation.rollout import simulate
from followme_plugins.datasets.followme import recording_conditions

MOVING_LEAD_FT_S = 5.0


def measures(ego: np.ndarray, lead: np.ndarray, keep: np.ndarray, frame_rate: float) -> dict[str, np.ndarray]:
    """Per trace of ``ego [D, T, 2]`` behind ``lead [T, 2]`` on frames ``keep [T]``: ``[D]`` each."""
    features = trace_features(ego, lead, frame_rate=frame_rate)
    with_lead, _ = collisions(ego, lead, None, frame_rate)
    distance = np.linalg.norm(ego - lead, axis=-1)
    return {
        "collision": with_lead[:, keep].any(axis=-1),
        "closest_ft": distance[:, keep].min(axis=-1),
        "accel_sd": features["accel_ft_s2"][:, keep].std(axis=-1),
        "jerk_sd": features["jerk_ft_s3"][:, keep].std(axis=-1),
        "time_gap_s": np.median(features["time_gap_s"][:, keep], axis=-1),
        "distance_gap_ft": np.median(distance[:, keep], axis=-1),
        "reversals": (((ego[:, 2:] - ego[:, 1:-1]) * (ego[:, 1:-1] - ego[:, :-2])).sum(-1) < 0)[:, keep[1:-1]].mean(axis=-1),
    }


def recording_row(model: OnnxPredictor, path: Path, drivers: int, seed: int, frame_rate: float) -> dict[str, object]:
    recording = load_recording(path)
    rollouts = simulate(model, recording, path.name, drivers=drivers, seed=seed, frame_rate=frame_rate)
    ego, lead = rollouts.ego[0], rollouts.lead[0]
    real = recording[rollouts.frames, 0, :2][None]
    lead_speed = np.linalg.norm(np.gradient(lead, axis=0), axis=-1) * frame_rate
    keep = (np.arange(len(lead)) >= rollouts.warm_frames) & (lead_speed > MOVING_LEAD_FT_S)
    sim, ref = measures(ego, lead, keep, frame_rate), measures(real, lead, keep, frame_rate)
    return {
        "recording": path.name,
        **recording_conditions(path.name),
        "frames": int(keep.sum()),
        "sim_collisions": int(sim["collision"].sum()),
        "sim_closest_ft": float(sim["closest_ft"].min()),
        "real_closest_ft": float(ref["closest_ft"][0]),
        **{f"sim_{k}": float(np.median(sim[k])) for k in ("accel_sd", "jerk_sd", "time_gap_s", "distance_gap_ft", "reversals")},
        **{f"real_{k}": float(ref[k][0]) for k in ("accel_sd", "jerk_sd", "time_gap_s", "distance_gap_ft", "reversals")},
        "sim_time_gap_driver_sd": float(sim["time_gap_s"].std()),
    }


def speed_effect(rows: list[dict[str, object]], who: str, measure: str, seed: int, resamples: int = 2000) -> dict[str, float]:
    """Mean over participants who drove both speeds of (mean at 40 mph - mean at 30 mph) of ``who``'s ``measure``, with a
    bootstrap 95% interval over participants."""
    by_participant: dict[int, dict[int, list[float]]] = {}
    for row in rows:
        by_participant.setdefault(int(row["participant"]), {}).setdefault(int(row["speed_mph"]), []).append(float(row[f"{who}_{measure}"]))
    effects = np.array([np.mean(s[40]) - np.mean(s[30]) for s in by_participant.values() if 30 in s and 40 in s])
    if not len(effects):
        return {"participants": 0}
    draws = np.random.default_rng(seed).integers(0, len(effects), (resamples, len(effects)))
    low, high = np.percentile(effects[draws].mean(axis=1), [2.5, 97.5])
    return {"participants": len(effects), "effect": float(effects.mean()), "low": float(low), "high": float(high)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True, help="exported simulator (.onnx with its card)")
    parser.add_argument("--split", default="val", choices=["train", "val", "test", "all"])
    parser.add_argument("--drivers", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--speed", type=int, default=None, help="only recordings of this lead speed (mph)")
    parser.add_argument("--effect", action="store_true", help="report the 40 - 30 mph effect over participants")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    dataset = open_dataset("followme")
    model = OnnxPredictor(args.model, threads=1)
    splits = ["train", "val", "test"] if args.split == "all" else [args.split]
    rows = []
    began = time.perf_counter()
    for split in splits:
        for path in dataset.files(split):
            if args.speed is not None and recording_conditions(path.name)["speed_mph"] != args.speed:
                continue
            rows.append({"split": split, **recording_row(model, path, args.drivers, args.seed, dataset.frame_rate)})
            print(f"{path.name}: {time.perf_counter() - began:.0f} s", file=sys.stderr)
    summary: dict[str, object] = {
        "model": args.model,
        "card_conditions": model.card.get("training_summary", {}).get("conditions"),
        "recordings": len(rows),
        "drivers": args.drivers,
        "sim_collisions": sum(int(r["sim_collisions"]) for r in rows),
        "sim_closest_ft": min(float(r["sim_closest_ft"]) for r in rows),
        "real_closest_ft": min(float(r["real_closest_ft"]) for r in rows),
    }
    for speed in (30, 40):
        group = [r for r in rows if r["speed_mph"] == speed]
        if group:
            summary[f"{speed}mph"] = {
                key: float(np.median([r[key] for r in group]))
                for key in group[0]
                if key.startswith(("sim_", "real_")) and key not in ("sim_collisions", "sim_closest_ft", "real_closest_ft")
            } | {"recordings": len(group)}
    if args.effect:
        summary["effect_40_minus_30"] = {
            f"{who}_{measure}": speed_effect(rows, who, measure, args.seed)
            for measure in ("time_gap_s", "distance_gap_ft")
            for who in ("sim", "real")
        }
    summary["seconds"] = round(time.perf_counter() - began, 1)
    if args.json:
        print(json.dumps(strict_json({**summary, "rows": rows})))
    else:
        for row in rows:
            print(" ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
        print(json.dumps(strict_json(summary), indent=1))


if __name__ == "__main__":
    main()
