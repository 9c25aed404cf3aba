"""How far ``whatif``'s predictions can be trusted, where data can check them (issue 18, item 4).

    python benchmarks/whatif_validation.py followme --predictor route-follow [--split test --horizon 8s]
    python benchmarks/whatif_validation.py synthetic --predictor route-follow [--scenes 25] [--predictor-option lane_keeping=0.5]
    python benchmarks/whatif_validation.py synthetic --predictor idm --checkpoint RUN --test-recordings 12 --scenes 100   # more scenes
    python benchmarks/whatif_validation.py ... --model models_onnx/stgcnn-plan-8s.onnx      # an exported plan model

followme: the data's only plan variation is the lead's speed (30 against 40 mph runs over the same
roads). Every 30 mph window is predicted under its recorded plan and under the plan driven 40/30 as
fast (``speed_scale``), and compared with the 40 mph drivers measured at the same place (windows of
40 mph recordings whose ego, at its last observed frame, is within ``--match-ft`` feet and 30 degrees
of heading); and the other way round (40 -> 30, scale 30/40). Printed: the mean of each following
measure for the drivers themselves, the predictions under the recorded and the edited plan, and the
other condition's drivers at the same places, with the mean absolute error of each prediction
against those drivers (window by window).

synthetic: the simulator re-runs a window with an edited lead plan (same driver, same noise), so
every edit has a true outcome. On ``--scenes`` test windows whose lead's plan has a turn, a 3 x 3 x 3
grid of edits (shift, speed, turn radius over the bounds below) is searched by ``optimise`` and
every candidate re-simulated; printed:
Spearman's rank correlation (``followme_core.whatif.spearman``) between the predicted and the true
mean lateral deviation and time gap (and the ego's mean offset from the recorded plan's path: where
it drives, rather than how it follows), over all edited plans pooled and within scenes (mean over
scenes), with the spread of each across a scene's candidates, the same within scenes for each edit
varied alone (the other two fixed at each of their grid values), and how far the candidate ``optimise``'s rule picks (lowest predicted lateral deviation,
expected smallest time gap >= 1 s) is from the truly best one among the same candidates.

rule: the README study (item 5); see ``rule_study``.

    python benchmarks/whatif_validation.py rule --predictor idm --checkpoint RUN --figure docs/whatif-turn.png
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

SYNTHETIC_BOUNDS = {"shift_lateral": (-4.0, 4.0), "speed_scale": (0.8, 1.25), "turn_radius_scale": (0.7, 1.5)}
COMPARED = ("time_gap_s", "lateral_deviation_ft", "speed_ft_s")
MIN_PATH_FT = 100.0


def load_model(args):
    from followme_cli.options import parse_predictor_options
    from followme_core.api import create_predictor
    from followme_core.runtime import OnnxPredictor

    if args.model:
        return OnnxPredictor(args.model, threads=1)
    return create_predictor(
        args.predictor, args.checkpoint, frame_rate=10.0, **parse_predictor_options(tuple(args.predictor_option), args.predictor)
    )


def measures_of(predictor, batch, plan, num_samples: int, seed: int) -> dict[str, np.ndarray]:
    """Predicted following measures ``[B]`` of ``batch`` under ``plan`` (one call), and the truth's under the same plan."""
    from followme_core.whatif import following_measures

    edited = replace(batch, lead_plan=plan)
    samples = predictor.predict(edited, num_samples, seed)
    return following_measures(samples, plan, batch.last_ego_position)


def true_measures(batch) -> dict[str, np.ndarray]:
    from followme_core.whatif import following_measures

    return following_measures(batch.future[:, None], batch.lead_plan, batch.last_ego_position)


def matches(batch, rows_from: np.ndarray, rows_to: np.ndarray, match_ft: float) -> list[np.ndarray]:
    """For each window of ``rows_from``, the windows of ``rows_to`` whose ego ended its observation within
    ``match_ft`` feet of it, heading within 30 degrees."""
    position = batch.last_ego_position
    step = batch.obs[:, -1, 0] - batch.obs[:, -4, 0]
    heading = step / np.maximum(np.linalg.norm(step, axis=-1, keepdims=True), 1e-9)
    near = np.linalg.norm(position[rows_from, None] - position[None, rows_to], axis=-1) < match_ft
    aligned = heading[rows_from] @ heading[rows_to].T > np.cos(np.radians(30))
    return [rows_to[np.flatnonzero(row)] for row in near & aligned]


def followme_study(args) -> None:
    from followme_core.api import open_dataset
    from followme_core.plan_edits import edit_variants

    predictor = load_model(args)
    batch = open_dataset("followme").windows(args.split, args.horizon).batch
    # Windows where the lead stands still (before its start or after its route's end) have no path to edit.
    batch = batch[np.linalg.norm(np.diff(batch.lead_plan.positions, axis=1), axis=-1).sum(axis=1) > MIN_PATH_FT]
    speed = batch.metadata["lead speed"]  # "30 mph" / "40 mph", from each window's recording
    truth = true_measures(batch)
    recorded = measures_of(predictor, batch, batch.lead_plan, args.samples, args.seed)
    print(
        f"followme {args.split} {args.horizon}, {len(batch)} windows whose lead drives over {MIN_PATH_FT:g} ft of plan, predictor {args.model or args.predictor}, K = {args.samples}"
    )
    print(f"matching the other condition's drivers within {args.match_ft:g} ft and 30 degrees; means over matched windows\n")
    for source, target, scale in (("30 mph", "40 mph", 40 / 30), ("40 mph", "30 mph", 30 / 40)):
        rows_from, rows_to = np.flatnonzero(speed == source), np.flatnonzero(speed == target)
        sub = batch[rows_from]
        (edited_plan,) = edit_variants(sub.lead_plan, "speed_scale", [scale])
        edited = measures_of(predictor, sub, edited_plan, args.samples, args.seed)
        matched = matches(batch, rows_from, rows_to, args.match_ft)
        keep = np.array([len(m) > 0 for m in matched])
        print(f"{source} windows edited to {target} (speed_scale {scale:.3f}): {keep.sum()} of {len(rows_from)} matched")
        print(
            f"  {'measure':22s} {'own drivers':>12s} {'pred recorded':>14s} {'pred edited':>12s} {'other drivers':>14s} "
            f"{'MAE recorded':>13s} {'MAE edited':>11s} {'MAE own':>8s}"
        )
        for name in COMPARED:
            other = np.array([truth[name][m].mean() for m, k in zip(matched, keep) if k])
            own, before, after = truth[name][rows_from][keep], recorded[name][rows_from][keep], edited[name][keep]
            print(
                f"  {name:22s} {own.mean():12.3f} {before.mean():14.3f} {after.mean():12.3f} {other.mean():14.3f} "
                f"{np.abs(before - other).mean():13.3f} {np.abs(after - other).mean():11.3f} {np.abs(own - other).mean():8.3f}"
            )
        print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", choices=["followme", "synthetic", "rule"])
    parser.add_argument("--predictor", default="route-follow")
    parser.add_argument("--checkpoint", default=None, help="Run folder of a trained predictor.")
    parser.add_argument("--predictor-option", action="append", default=[], metavar="KEY=VALUE", help="As followme's; repeatable.")
    parser.add_argument("--model", default=None, help="An exported plan model (.onnx) instead of --predictor.")
    parser.add_argument("--split", default="test")
    parser.add_argument("--horizon", default="8s")
    parser.add_argument("--samples", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--match-ft", type=float, default=25.0)
    parser.add_argument(
        "--dataset", default=None, help="synthetic: a data set that re-simulates windows (default synthetic-plans); rule: followme."
    )
    parser.add_argument("--figure", default=None, help="rule: draw the turn where the rule matters most here (.png).")
    parser.add_argument("--scenes", type=int, default=25)
    parser.add_argument(
        "--test-recordings",
        type=int,
        default=None,
        help="synthetic: simulate this many test recordings (the data set's default 3); the train and val ones stay as they are.",
    )
    parser.add_argument("--min-time-gap", type=float, default=1.0)
    args = parser.parse_args()
    if args.study == "followme":
        followme_study(args)
    elif args.study == "rule":
        args.dataset = args.dataset or "followme"
        rule_study(args)
    else:
        args.dataset = args.dataset or "synthetic-plans"
        synthetic_study(args)


def synthetic_study(args) -> None:
    from followme_core.api import open_dataset
    from followme_core.lead_plan import LeadPlan
    from followme_core.plan_edits import find_turns
    from followme_core.whatif import edited_candidates, following_measures, optimise, project_onto_plan, spearman

    predictor = load_model(args)
    options = {} if args.test_recordings is None else {"num_recordings": (6, 2, args.test_recordings)}
    dataset = open_dataset(args.dataset, **options)
    batch = dataset.windows("test", args.horizon).batch
    moving = np.linalg.norm(np.diff(batch.lead_plan.positions, axis=1), axis=-1).sum(axis=1) > MIN_PATH_FT
    turning = np.array(
        [bool(moving[i]) and bool(find_turns(batch.lead_plan.positions[i, batch.lead_plan.valid[i]])) for i in range(len(batch))]
    )
    rows = np.flatnonzero(turning)
    rows = rows[np.linspace(0, len(rows) - 1, min(args.scenes, len(rows))).astype(int)]
    grid = {name: list(np.linspace(low, high, 3)) for name, (low, high) in SYNTHETIC_BOUNDS.items()}
    compared = ("lateral_deviation_ft", "time_gap_s", "offset_from_recorded_ft")
    predicted, true, regret, hit = {m: [] for m in compared}, {m: [] for m in compared}, [], []
    within = {m: [] for m in predicted}
    for row in rows:
        scene = batch.scene(int(row))
        scene = replace(scene, future=None, lead_future=None)
        result = optimise(predictor, scene, scene.lead_plan, grid, "lateral-deviation", args.min_time_gap, args.samples, args.seed)
        candidates = edited_candidates(scene.lead_plan, grid, include_base=False)
        plans = LeadPlan.concatenate([c.plan for c in candidates])
        outcome = np.stack([dataset.simulate_window(scene.source, scene.start_frame, batch.pred_len, c.plan) for c in candidates])
        start = np.repeat(scene.obs[None, -1, 0], len(candidates), 0)
        truth = following_measures(outcome[:, None], plans, start)
        # Where the driver goes, not how it follows: its mean signed offset from the recorded plan's path.
        recorded = LeadPlan.concatenate([scene.lead_plan] * len(candidates))
        samples = np.stack([r.samples for r in result.results])
        guesses = {name: np.array([r.measures[name] for r in result.results]) for name in compared[:2]}
        guesses["offset_from_recorded_ft"] = project_onto_plan(samples, recorded, start)[1].mean(axis=(1, 2))
        truth["offset_from_recorded_ft"] = project_onto_plan(outcome[:, None], recorded, start)[1].mean(axis=(1, 2))
        for name, guess in guesses.items():
            predicted[name].append(guess)
            true[name].append(truth[name])
            within[name].append(spearman(guess, truth[name]))
        feasible = truth["time_gap_min_s"] >= args.min_time_gap
        best = np.where(feasible, truth["lateral_deviation_ft"], np.inf)
        if result.best is not None and feasible.any():
            chosen = [r.label for r in result.results].index(result.best.label)
            regret.append(truth["lateral_deviation_ft"][chosen] - best.min())
            hit.append(chosen == int(best.argmin()))
    total = sum(len(p) for p in predicted["time_gap_s"])
    print(
        f"{args.dataset} test {args.horizon}: {len(rows)} scenes with a turn in the lead's plan, {total} edited plans "
        f"({' x '.join(f'{k} {v[0]:g}..{v[-1]:g}' for k, v in grid.items())}), predictor {args.model or args.predictor}, K = {args.samples}"
    )
    print(
        f"  {'measure':22s} {'Spearman pooled':>16s} {'within scenes (mean)':>21s} {'true std within':>16s} {'predicted std within':>21s}"
    )
    for name in predicted:
        pooled = spearman(np.concatenate(predicted[name]), np.concatenate(true[name]))
        print(
            f"  {name:22s} {pooled:16.3f} {np.nanmean(within[name]):21.3f} {np.mean([t.std() for t in true[name]]):16.3f} "
            f"{np.mean([p.std() for p in predicted[name]]):21.3f}"
        )
    # Each edit varied alone: within a scene, the candidates sharing the other edits' values (the grid is the same in every scene).
    edits = [c.edits for c in candidates]
    print("  one edit varied, the others fixed (Spearman within scenes, mean over scenes and the others' values):")
    for edit in grid:
        others = [tuple(v for k, v in e.items() if k != edit) for e in edits]
        groups = [np.flatnonzero([o == key for o in others]) for key in dict.fromkeys(others)]
        rho = {m: [spearman(p[g], t[g]) for p, t in zip(predicted[m], true[m]) for g in groups] for m in compared[:2]}
        print(f"    {edit:20s} " + "  ".join(f"{m} {np.nanmean(r):6.3f}" for m, r in rho.items()))
    print(
        f"optimise (lowest predicted lateral deviation, expected smallest time gap >= {args.min_time_gap:g} s) against the truly best "
        f"of the same grid, over {len(regret)} scenes: the true best in {np.mean(hit):.0%}, true lateral deviation "
        f"{np.mean(regret):.3f} ft above it on average (max {np.max(regret):.3f})"
    )


RULE_GRID = {"shift_lateral": [-2.0, -1.0, 0.0, 1.0, 2.0], "speed_scale": [0.9, 1.0, 1.1], "turn_radius_scale": [0.8, 1.0, 1.25]}


def rule_study(args) -> None:
    """The README study: the one edit (of ``RULE_GRID``) that minimises the mean predicted lateral deviation over
    the validation windows, with the mean expected smallest time gap at least ``--min-time-gap``, applied as a rule
    to every test window; prints what it changes in the predicted measures and draws the turn where it changes most."""
    from pathlib import Path

    from followme_core import OptionError
    from followme_core.api import open_dataset
    from followme_core.lead_plan import LeadPlan
    from followme_core.plan_edits import apply_edits
    from followme_core.scoring.analysis import heading_change_degrees
    from followme_core.scoring.plotting import plot_whatif
    from followme_core.whatif import Candidate, edit_grid, edit_label, edited_candidates, whatif

    predictor = load_model(args)
    dataset = open_dataset(args.dataset)

    def windows(split):
        batch = dataset.windows(split, args.horizon).batch
        return batch[np.linalg.norm(np.diff(batch.lead_plan.positions, axis=1), axis=-1).sum(axis=1) > MIN_PATH_FT]

    def edited_plans(batch):
        """``{edit tuple: LeadPlan of every window}`` for every edit of ``RULE_GRID`` (and the recorded plan, key ());
        a window where an edit is refused keeps its recorded plan under that edit; also the refusal counts."""
        combos = edit_grid(RULE_GRID)
        rows, refused = {(): []}, {}
        for combo in combos:
            rows[tuple(combo.items())], refused[tuple(combo.items())] = [], 0
        for i in range(len(batch)):
            plan = batch.lead_plan.select(np.array([i]))
            rows[()].append(plan)
            try:
                variants = [c.plan for c in edited_candidates(plan, RULE_GRID, include_base=False)]
            except OptionError:  # one edit of the grid is refused here: edit one by one
                variants = []
                for combo in combos:
                    try:
                        variants.append(apply_edits(plan, combo))
                    except OptionError:
                        variants.append(plan)
                        refused[tuple(combo.items())] += 1
            for combo, variant in zip(combos, variants):
                rows[tuple(combo.items())].append(variant)
        return {key: LeadPlan.concatenate(plans) for key, plans in rows.items()}, refused

    def predicted(batch, plans):
        return {key: measures_of(predictor, batch, plan, args.samples, args.seed) for key, plan in plans.items()}

    val = windows("val")
    val_measures = predicted(val, edited_plans(val)[0])
    scores = {
        key: (m["lateral_deviation_ft"].mean() if m["time_gap_min_s"].mean() >= args.min_time_gap else np.inf)
        for key, m in val_measures.items()
        if key
    }
    key = min(scores, key=scores.get)
    rule = dict(key)
    print(
        f"{args.dataset} {args.horizon}, predictor {args.model or args.predictor}, K = {args.samples}; rule chosen on val "
        f"({len(val)} windows, {len(scores)} edits of {RULE_GRID}): {rule} (val mean lateral deviation {scores[key]:.3f} ft against "
        f"{val_measures[()]['lateral_deviation_ft'].mean():.3f} recorded)"
    )
    test = windows("test")
    test_plans, refused = edited_plans(test)
    recorded = measures_of(predictor, test, test_plans[()], args.samples, args.seed)
    ruled = measures_of(predictor, test, test_plans[key], args.samples, args.seed)
    print(f"test: {len(test)} windows (the rule refused, plan kept, in {refused[key]})")
    print(f"  {'measure':24s} {'recorded plan':>14s} {'rule':>10s} {'change':>9s} {'windows better':>15s}")
    for name in (
        "lateral_deviation_ft",
        "lateral_spread_ft",
        "time_gap_s",
        "time_gap_min_s",
        "closest_approach_ft",
        "lane_exit_fraction",
        "speed_ft_s",
    ):
        better = (ruled[name] < recorded[name]).mean() if name != "closest_approach_ft" else (ruled[name] > recorded[name]).mean()
        print(
            f"  {name:24s} {recorded[name].mean():14.3f} {ruled[name].mean():10.3f} {ruled[name].mean() - recorded[name].mean():+9.3f} "
            f"{better:15.0%}"
        )
    if args.figure:
        change = recorded["lateral_deviation_ft"] - ruled["lateral_deviation_ft"]
        turning = np.array([abs(heading_change_degrees(f)) > 60 for f in test.future])
        i = int(np.argmax(np.where(turning, change, -np.inf)))
        scene = replace(test.scene(i), future=None, lead_future=None)
        candidates = [
            Candidate("recorded plan", scene.lead_plan),
            Candidate("rule: " + edit_label(rule), test_plans[key].select(np.array([i])), rule),
        ]
        results = whatif(predictor, scene, candidates, args.samples, args.seed)
        title = f"{scene.source.removesuffix('.daq.csv.npy')}, frame {scene.start_frame}\n{args.model or args.predictor}'s prediction, not a measurement"
        plot_whatif(scene, [c.plan for c in candidates], results, Path(args.figure), title)
        print(
            f"figure: {args.figure} (test window {scene.source}:{scene.start_frame}, the turn where the rule changes the predicted "
            f"lateral deviation most: {change[i]:+.3f} ft)"
        )


if __name__ == "__main__":
    main()
