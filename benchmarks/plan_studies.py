"""Studies of the plan-using FollowMe-STGCNN (issue 17), test split, K = 20, seed 0. Prints a table.

    python benchmarks/plan_studies.py substitute --checkpoint models_onnx/checkpoints/stgcnn-plan-8s --horizon 8s
    python benchmarks/plan_studies.py twins --plan RUN --plan-free RUN --dataset synthetic --horizon 8s

``substitute``: FollowMe's natural experiment. Every 40 mph test window is predicted twice: with
its own plan (the 40 mph lead's), and with the 30 mph lead's plan of the same route substituted at
the same route position (the 30 mph lead's track, taken from the first train recording of that
route at 30 mph, shifted in time so that at the ego's last observed frame it stands where the
40 mph lead stands; valid from where it passed nearest the ego, as the data set makes plans).
Reports best-of-20 ADE/FDE and along/cross-track error against the truth under each plan, and how
far the predicted mean end point moves, along the true path's direction (negative: the
prediction falls behind).

``twins``: the plan model against its plan-free twin (same data set and horizon): ADE/FDE and
along/cross-track error of each, and the plan model's gain in percent.

``counterfactual``: on ``synthetic-plans`` test windows, the lead's plan is edited (its pace along
its path after the ego's last observed frame scaled by each ``--factors``) and the window
re-simulated (same driver, seed and past); the plan model predicts under the edited plan and under
the original one, both scored best-of-20 against the re-simulated truth; "closer": the fraction
of windows where the edited-plan prediction is.

    python benchmarks/plan_studies.py counterfactual --checkpoint RUN --horizon 8s

``across``: what the shipped plan model's move across the lead's path (its calibrated route snap
and lateral scale) does on FollowMe test windows: the largest move of any sample per window
(percentiles), and best-of-20 ADE with and without the move, over the windows moved more than
``--far-ft`` feet and over the rest.

    python benchmarks/plan_studies.py across --checkpoint models_onnx/checkpoints/stgcnn-plan-8s --horizon 8s

``lateral``: where the cross-track error of the best-of-20 sample comes from, on a split (validation
by default): the ``cross-track-error`` metric (the sample with the lowest ADE), the same error of
the sample closest across the path alone, and of the samples' mean.

    python benchmarks/plan_studies.py lateral stgcnn-plan@models_onnx/checkpoints/stgcnn-plan-5s --horizon 5s

``table``: test-split rows for the README's results table of issue 17 (``followme eval``'s scores
for each predictor and horizon, every metric including the following ones, in one table).

    python benchmarks/plan_studies.py table kalman stgcnn@models_onnx/checkpoints/stgcnn-default-{horizon}
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from followme_core import Batch, LeadPlan
from followme_core.api import create_predictor, open_dataset
from followme_plugins.metrics.along_track import along_track_error
from followme_plugins.metrics.cross_track import cross_track_error

SEED, SAMPLES = 0, 20


def scores(samples: np.ndarray, batch: Batch) -> dict[str, float]:
    """Best-of-K ADE, FDE and the best sample's mean along- and cross-track error (the metrics
    ``along-track-error`` and ``cross-track-error``), feet."""
    error = np.linalg.norm(samples - batch.future[:, None], axis=-1)  # [B, K, T]
    last = batch.last_ego_position
    return {
        "ade": float(error.mean(-1).min(-1).mean()),
        "fde": float(error[..., -1].min(-1).mean()),
        "along": float(along_track_error(samples, batch.future, last).mean()),
        "cross": float(cross_track_error(samples, batch.future, last).mean()),
    }


def substituted_plans(batch: Batch, lead_track: dict[str, np.ndarray], route_of: list[str]) -> tuple[LeadPlan, np.ndarray]:
    """The 30 mph plan at each window's route position, and which windows have one (the 30 mph
    track must reach ``first_frame`` before and ``pred_len`` after the matched frame)."""
    plan = batch.lead_plan
    first, pred_len = plan.first_frame, plan.pred_len
    now = plan.positions[:, -first]  # [B, 2] the 40 mph lead at the ego's last observed frame
    positions = np.empty_like(plan.positions)
    valid = np.zeros_like(plan.valid)
    usable = np.zeros(len(batch), bool)
    for i, route in enumerate(route_of):
        track = lead_track[route]
        frame = int(np.linalg.norm(track - now[i], axis=-1).argmin())
        frames = frame + np.arange(first, pred_len + 1)
        if frames[0] < 0 or frames[-1] >= len(track):
            continue
        positions[i] = track[frames]
        past = np.linalg.norm(positions[i, : 1 - first] - batch.last_ego_position[i], axis=-1)
        valid[i] = np.arange(len(frames)) >= past.argmin()
        usable[i] = True
    positions[~usable], valid[~usable] = plan.positions[~usable], plan.valid[~usable]
    return LeadPlan(positions, valid, first, plan.frame_rate), usable


def substitute(args: argparse.Namespace) -> None:
    from followme_plugins.datasets.followme import recording_conditions

    dataset = open_dataset("followme")
    windows = dataset.windows("test", args.horizon).batch
    conditions = [recording_conditions(name) for name in windows.sources]
    fast = windows[np.array([c["speed_mph"] == 40 for c in conditions])]
    lead_track = {}
    for name, recording in dataset.recordings("train"):
        condition = recording_conditions(name)
        if condition["speed_mph"] == 30 and condition["route"] not in lead_track:
            lead_track[condition["route"]] = recording[:, 1, :2]
    plan30, usable = substituted_plans(fast, lead_track, [recording_conditions(n)["route"] for n in fast.sources])
    fast, plan30 = fast[usable], plan30.select(np.flatnonzero(usable))
    predictor = create_predictor("stgcnn-plan", args.checkpoint)
    own = predictor.predict(fast, SAMPLES, SEED)
    swapped = predictor.predict(replace(fast, lead_plan=plan30), SAMPLES, SEED)
    end_shift = swapped[:, :, -1].mean(1) - own[:, :, -1].mean(1)  # [B, 2]
    heading = fast.future[:, -1] - fast.future[:, -2]
    heading /= np.maximum(np.linalg.norm(heading, axis=-1, keepdims=True), 1e-6)
    lead_gap = np.linalg.norm(plan30.future[:, -1] - fast.lead_plan.future[:, -1], axis=-1)
    print(f"FollowMe test, 40 mph windows at {args.horizon}: {len(fast)} of {usable.size} have a 30 mph plan at their route position")
    print(f"the substituted plan's lead ends {lead_gap.mean():.1f} ft (mean) behind the 40 mph lead's planned end point")
    print(f"{'plan':<28}{'ADE':>8}{'FDE':>8}{'along':>8}{'cross':>8}")
    for label, samples in (("own (40 mph)", own), ("30 mph substituted", swapped)):
        s = scores(samples, fast)
        print(f"{label:<28}{s['ade']:>8.2f}{s['fde']:>8.2f}{s['along']:>8.2f}{s['cross']:>8.2f}")
    along = (end_shift * heading).sum(-1)
    print(
        f"predicted mean end point moves {np.linalg.norm(end_shift, axis=-1).mean():.2f} ft (mean), "
        f"{along.mean():+.2f} ft along the true path (median {np.median(along):+.2f})"
    )


def twins(args: argparse.Namespace) -> None:
    windows = open_dataset(args.dataset, windows=args.windows).windows("test", args.horizon).batch
    rows = {}
    for label, name, checkpoint in (("plan-free twin", "stgcnn", args.plan_free), ("plan model", "stgcnn-plan", args.plan)):
        rows[label] = scores(create_predictor(name, checkpoint).predict(windows, SAMPLES, SEED), windows)
    print(f"{args.dataset} test at {args.horizon}, {len(windows)} windows, K = {SAMPLES}, seed {SEED}")
    print(f"{'predictor':<20}{'ADE':>8}{'FDE':>8}{'along':>8}{'cross':>8}")
    for label, s in rows.items():
        print(f"{label:<20}{s['ade']:>8.2f}{s['fde']:>8.2f}{s['along']:>8.2f}{s['cross']:>8.2f}")
    gain = {k: 100 * (1 - rows["plan model"][k] / rows["plan-free twin"][k]) for k in rows["plan model"]}
    print(f"{'gain %':<20}" + "".join(f"{gain[k]:>8.1f}" for k in ("ade", "fde", "along", "cross")))


def retimed(plan: LeadPlan, factor: float) -> LeadPlan:
    """``plan`` (one window) with the lead's progress along its path after frame 0 scaled by ``factor``
    (0.5: it drives on at half its planned pace from the ego's last observed frame)."""
    positions = plan.positions[0]
    start = plan.valid[0].argmax()
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(positions, axis=0), axis=-1))])
    now = -plan.first_frame
    wanted = arc.copy()
    wanted[now + 1 :] = arc[now] + factor * (arc[now + 1 :] - arc[now])
    # Interpolate along the valid path by arc length (the padding before it repeats its first point).
    path_arc, path = arc[start:], positions[start:]
    keep = np.concatenate([[True], np.diff(path_arc) > 1e-9])
    edited = np.stack([np.interp(wanted, path_arc[keep], path[keep, d]) for d in (0, 1)], axis=-1)
    return LeadPlan(edited[None], plan.valid, plan.first_frame, plan.frame_rate)


def counterfactual(args: argparse.Namespace) -> None:
    dataset = open_dataset(args.dataset, windows=args.windows)
    windows = dataset.windows("test", args.horizon).batch
    windows = windows[np.linspace(0, len(windows) - 1, min(args.max_windows, len(windows))).astype(int)]
    predictor = create_predictor("stgcnn-plan", args.checkpoint)
    original = predictor.predict(windows, SAMPLES, SEED)
    print(
        f"{args.dataset} test at {args.horizon}: {len(windows)} windows, each re-simulated under an edited plan "
        f"(same driver, seed and past); K = {SAMPLES}, seed {SEED}"
    )
    print(f"{'edit':<40}{'truth moves':>12}{'ADE edited':>12}{'ADE original':>14}{'closer':>8}")
    for factor in args.factors:
        plans = [retimed(windows.lead_plan.select(np.array([i])), factor) for i in range(len(windows))]
        truth = np.stack(
            [
                dataset.simulate_window(windows.sources[i], int(windows.start_frames[i]), windows.pred_len, plan)
                for i, plan in enumerate(plans)
            ]
        )
        edited = replace(windows, lead_plan=LeadPlan.concatenate(plans), future=truth)
        under_edit = predictor.predict(edited, SAMPLES, SEED)
        ade = {
            label: np.linalg.norm(samples - truth[:, None], axis=-1).mean(-1).min(-1)
            for label, samples in (("edited", under_edit), ("original", original))
        }
        moved = np.linalg.norm(truth - windows.future, axis=-1).mean()
        print(
            f"{f'lead at {factor:g} x its pace after frame 0':<40}{moved:>12.2f}{ade['edited'].mean():>12.2f}"
            f"{ade['original'].mean():>14.2f}{(ade['edited'] < ade['original']).mean():>8.0%}"
        )


def table(args: argparse.Namespace) -> None:
    import json

    from followme_core.api import check_plan_support, create_metrics
    from followme_core.scoring.evaluation import evaluate

    dataset = open_dataset(args.dataset)
    names = args.metrics.split(",")
    print(f"| predictor | plan form | horizon | {' | '.join(names)} |")
    print("| --- | --- | --- |" + " --- |" * len(names))
    for spec in args.predictors:
        name, _, checkpoint = spec.partition("@")
        for horizon in args.horizons:
            predictor = create_predictor(name, (checkpoint.format(horizon=horizon) or None), dataset.frame_rate)
            check_plan_support(predictor, dataset)
            windows = dataset.windows("test", horizon).batch
            result = evaluate(
                predictor, windows, create_metrics(names), SAMPLES, SEED, frame_rate=dataset.frame_rate, length_unit=dataset.length_unit
            )
            values = {k: (v.get("value") if isinstance(v, dict) else v) for k, v in result.metrics.items()}
            if args.out:
                with open(args.out, "a") as out:
                    out.write(json.dumps({"predictor": spec, "plan_form": predictor.plan_form, "horizon": horizon, **values}) + "\n")
            cells = " | ".join("n/a" if values.get(k) is None else f"{values[k]:.3g}" for k in names)
            print(f"| {spec} | {predictor.plan_form or 'none'} | {horizon} | {cells} |", flush=True)


def across(args: argparse.Namespace) -> None:
    windows = open_dataset("followme").windows("test", args.horizon).batch
    predictor = create_predictor("stgcnn-plan", args.checkpoint)
    pair = predictor.route_snap, predictor.lateral_scale
    moved = np.concatenate([predictor.predict(part, SAMPLES, SEED) for part in windows.batches(512)])
    predictor.route_snap, predictor.lateral_scale = 0.0, 1.0
    plain = np.concatenate([predictor.predict(part, SAMPLES, SEED) for part in windows.batches(512)])
    largest = np.linalg.norm(moved - plain, axis=-1).max(axis=(1, 2))  # [B] feet
    far = largest > args.far_ft
    print(
        f"followme test at {args.horizon}, {len(windows)} windows, K = {SAMPLES}, seed {SEED}; route snap {pair[0]}, lateral scale {pair[1]}"
    )
    print(
        "largest move of a sample per window, ft: "
        + ", ".join(f"p{q} {v:.2f}" for q, v in zip((50, 90, 99, 100), np.percentile(largest, [50, 90, 99, 100])))
    )
    print(f"{'windows':<28}{'count':>7}{'ADE without':>13}{'ADE with':>10}")
    for label, rows in ((f"moved over {args.far_ft:g} ft", far), ("the rest", ~far)):
        before, after = scores(plain[rows], windows[rows]), scores(moved[rows], windows[rows])
        print(f"{label:<28}{int(rows.sum()):>7}{before['ade']:>13.2f}{after['ade']:>10.2f}")


def lateral(args: argparse.Namespace) -> None:
    from followme_core.scoring.analysis import along_across

    windows = open_dataset("followme").windows(args.split, args.horizon).batch
    truth, last = windows.future, windows.last_ego_position
    print(
        f"followme {args.split} at {args.horizon}, {len(windows)} windows, K = {SAMPLES}, seed {SEED}; mean |error across the true path|, ft"
    )
    print(f"{'predictor':<60}{'lowest-ADE sample':>19}{'closest across':>16}{'samples mean':>14}")
    for spec in args.predictors:
        name, _, checkpoint = spec.partition("@")
        predictor = create_predictor(name, checkpoint or None)
        samples = np.concatenate([predictor.predict(part, SAMPLES, SEED) for part in windows.batches(512)])  # [B, K, T, 2]
        across = np.stack([along_across(samples[:, k] - truth, truth, last)[1] for k in range(samples.shape[1])], 1)  # [B, K, T]
        closest_across = np.abs(across).mean(-1).min(-1).mean()
        of_mean = np.abs(along_across(samples.mean(1) - truth, truth, last)[1]).mean()
        print(f"{spec:<60}{cross_track_error(samples, truth, last).mean():>19.3f}{closest_across:>16.3f}{of_mean:>14.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    sub = commands.add_parser("substitute")
    sub.add_argument("--checkpoint", required=True)
    sub.add_argument("--horizon", default="8s")
    tw = commands.add_parser("twins")
    tw.add_argument("--plan", required=True)
    tw.add_argument("--plan-free", required=True)
    tw.add_argument("--dataset", default="synthetic")
    tw.add_argument("--horizon", default="8s")
    tw.add_argument("--windows", default="intersections", choices=["intersections", "all"])
    cf = commands.add_parser("counterfactual")
    cf.add_argument("--checkpoint", required=True)
    cf.add_argument("--dataset", default="synthetic-plans")
    cf.add_argument("--horizon", default="8s")
    cf.add_argument("--windows", default="intersections", choices=["intersections", "all"])
    cf.add_argument("--max-windows", type=int, default=300)
    cf.add_argument("--factors", type=float, nargs="+", default=[0.5, 0.75])
    ac = commands.add_parser("across")
    ac.add_argument("--checkpoint", required=True)
    ac.add_argument("--horizon", default="8s")
    ac.add_argument("--far-ft", type=float, default=10.0)
    la = commands.add_parser("lateral")
    la.add_argument("predictors", nargs="+", help="NAME or NAME@CHECKPOINT")
    la.add_argument("--horizon", default="5s")
    la.add_argument("--split", default="val")
    tb = commands.add_parser("table")
    tb.add_argument("predictors", nargs="+", help="NAME or NAME@CHECKPOINT ({horizon} is filled in)")
    tb.add_argument("--dataset", default="followme")
    tb.add_argument("--horizons", nargs="+", default=["3s", "5s", "8s"])
    tb.add_argument(
        "--metrics",
        default="ade,fde,amd,amv,kde-nll,along-track-error,cross-track-error,lateral-deviation,time-gap-error,within-car-length,miss-rate",
    )
    tb.add_argument("--out", default=None, help="append one JSON line per row here")
    args = parser.parse_args()
    {"table": table, "substitute": substitute, "twins": twins, "counterfactual": counterfactual, "across": across, "lateral": lateral}[
        args.command
    ](args)


if __name__ == "__main__":
    main()
