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
every edit has a true outcome. On ``--scenes`` windows of ``--split`` (default test) whose lead's plan has a turn, a
3 x 3 x 3 grid of edits (shift, speed, turn radius over the bounds below) is searched by ``optimise`` and
every candidate re-simulated. Ranked are *effects*, each edited plan's measure minus the unedited
plan's (the truth's: the re-simulated future minus the recorded future), for time gap, lateral
deviation, speed and the ego's mean offset from the recorded plan's path (where it drives, rather
than how it follows); and beside the predictor's, the two no-reaction baselines' (``SOURCES``): the
recorded future scored against each edited plan, and the predictor's samples on the unedited plan
scored against each edited plan. Both ignore the edit, so whatever they rank is the edit's geometry.
Printed: Spearman's rank correlation (``followme_core.whatif.spearman``) of each guess's effects
against the true effects, pooled over all edited plans and within scenes (mean over scenes; within a
scene an effect ranks as its level does), with 95% bootstrap intervals over scenes; the level
correlation the study reported before, for comparison; the response beyond the geometry (the
predictor's change from its own unedited prediction scored on the same edited plan, against the
re-simulated future's change from the recorded future scored on it: what is left once the edit's
geometry is taken out, which no no-reaction guess has); the predictor's margin over the better
baseline (paired bootstrap); the same within scenes for each edit varied alone; and how far the
candidate ``optimise``'s rule picks (lowest guessed lateral deviation, guessed expected smallest time
gap >= 1 s) is from the truly best one among the same candidates, per guess.
``--dataset synthetic-plans-gipps`` re-simulates with the second driver family (Gipps and a Stanley
controller, ``plugins/datasets/simulator/gipps_stanley.py``), whose law no predictor shares.

    python benchmarks/whatif_validation.py synthetic --dataset synthetic-plans-gipps --predictor idm --checkpoint RUN_FIT_ON_SYNTHETIC_PLANS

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
    parser.add_argument(
        "--val-recordings", type=int, default=None, help="synthetic --split val: simulate this many val recordings (default 2)."
    )
    parser.add_argument("--resamples", type=int, default=1000, help="synthetic: bootstrap resamples of the scenes.")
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


#: The guesses of each effect the synthetic study ranks: the predictor's, and the two no-reaction baselines.
SOURCES = {
    "predictor": "the predictor on the edited plan",
    "recorded future": "no reaction: the recorded future scored against the edited plan",
    "unedited prediction": "no reaction: the predictor on the unedited plan, scored against the edited plan",
}
SYNTHETIC_MEASURES = ("time_gap_s", "lateral_deviation_ft", "speed_ft_s", "offset_from_recorded_ft")


def scene_effects(predictor, dataset, batch, row: int, grid, args) -> dict:
    """One scene's C edited plans re-simulated and guessed: ``{"levels": {source: {measure: [C]}}, "effects": {source:
    {measure: [C]}}, "edits": [C edit dicts]}``, the sources "true" (the re-simulated future) and ``SOURCES``; a level
    is a measure scored on the edited plan (and "feasible", its expected smallest time gap at least ``--min-time-gap``),
    an effect the level minus the source's level on the unedited plan (the truth's: the recorded future's)."""
    from followme_core.lead_plan import LeadPlan
    from followme_core.whatif import edited_candidates, following_measures, optimise, project_onto_plan

    scene = replace(batch.scene(row), future=None, lead_future=None)
    future = batch.future[row]
    result = optimise(predictor, scene, scene.lead_plan, grid, "lateral-deviation", args.min_time_gap, args.samples, args.seed)
    candidates = edited_candidates(scene.lead_plan, grid, include_base=False)
    count = len(candidates)
    plans = LeadPlan.concatenate([c.plan for c in candidates])
    recorded_plan = LeadPlan.concatenate([scene.lead_plan] * count)
    start = np.repeat(scene.obs[None, -1, 0], count, 0)
    outcome = np.stack([dataset.simulate_window(scene.source, scene.start_frame, batch.pred_len, c.plan) for c in candidates])
    edited_samples = np.stack([r.samples for r in result.results])  # [C, K, T, 2]
    unedited_samples = np.broadcast_to(result.recorded.samples, edited_samples.shape)
    trajectories = {
        "true": outcome[:, None],
        "predictor": edited_samples,
        "recorded future": np.broadcast_to(future, outcome.shape)[:, None],
        "unedited prediction": unedited_samples,
    }
    # The unedited plan's level each effect is measured from: the recorded future's, the predictor's on that plan.
    bases = {"true": future[None, None], "recorded future": future[None, None]}
    bases["predictor"] = bases["unedited prediction"] = result.recorded.samples[None]
    levels, effects = {}, {}
    for source, paths in trajectories.items():
        measured = following_measures(paths, plans, start)
        base = following_measures(bases[source], scene.lead_plan, start[:1])
        # Where the driver goes, not how it follows: its mean signed offset from the recorded plan's path.
        measured["offset_from_recorded_ft"] = project_onto_plan(paths, recorded_plan, start)[1].mean(axis=(1, 2))
        base["offset_from_recorded_ft"] = project_onto_plan(bases[source], scene.lead_plan, start[:1])[1].mean(axis=(1, 2))
        measured["feasible"] = measured["time_gap_min_s"] >= args.min_time_gap
        levels[source] = measured
        effects[source] = {m: measured[m] - base[m][0] for m in SYNTHETIC_MEASURES}
    return {"levels": levels, "effects": effects, "edits": [c.edits for c in candidates]}


def synthetic_study(args) -> None:
    """Effects of edited plans (edited minus unedited, per scene) ranked against the re-simulated effects, beside the
    two no-reaction baselines, with bootstrap intervals over scenes; see the module's docstring."""
    from followme_core.api import open_dataset
    from followme_core.plan_edits import find_turns
    from followme_core.whatif import SceneRankCorrelation, bootstrap_scenes, spearman

    predictor = load_model(args)
    recordings = {"test": args.test_recordings, "val": args.val_recordings}.get(args.split)
    options = (
        {}
        if recordings is None
        # The other splits keep the synthetic data sets' default counts (6, 2, 3).
        else {"num_recordings": tuple(recordings if s == args.split else d for s, d in zip(("train", "val", "test"), (6, 2, 3)))}
    )
    dataset = open_dataset(args.dataset, **options)
    batch = dataset.windows(args.split, args.horizon).batch
    moving = np.linalg.norm(np.diff(batch.lead_plan.positions, axis=1), axis=-1).sum(axis=1) > MIN_PATH_FT
    turning = np.array(
        [bool(moving[i]) and bool(find_turns(batch.lead_plan.positions[i, batch.lead_plan.valid[i]])) for i in range(len(batch))]
    )
    rows = np.flatnonzero(turning)
    rows = rows[np.linspace(0, len(rows) - 1, min(args.scenes, len(rows))).astype(int)]
    grid = {name: list(np.linspace(low, high, 3)) for name, (low, high) in SYNTHETIC_BOUNDS.items()}
    scenes = [scene_effects(predictor, dataset, batch, int(row), grid, args) for row in rows]
    total = sum(len(s["edits"]) for s in scenes)
    print(
        f"{args.dataset} (family {getattr(dataset, 'family', '?')}) {args.split} {args.horizon}: {len(rows)} scenes with a turn in the lead's plan, "
        f"{total} edited plans ({' x '.join(f'{k} {v[0]:g}..{v[-1]:g}' for k, v in grid.items())}), predictor {args.model or args.predictor}, "
        f"K = {args.samples}; Spearman with 95% bootstrap intervals over scenes ({args.resamples} resamples)"
    )
    print("effect = the measure on the edited plan minus on the unedited one (truth: the re-simulated minus the recorded future)")
    for source, description in SOURCES.items():
        print(f"  {source}: {description}")

    def effects(source, measure):
        return [scene["effects"][source][measure] for scene in scenes]

    def levels(source, measure):
        return [scene["levels"][source][measure] for scene in scenes]

    def interval_text(value, bounds):
        return f"{value:6.3f} [{bounds[0]:6.3f}, {bounds[1]:6.3f}]" if np.isfinite(value) else f"{'const':>6s} {'':16s}"

    header = f"  {'measure':24s} {'guess':20s} {'effects pooled':>25s} {'within scenes':>25s} {'levels pooled':>14s}"
    print(header)
    for measure in SYNTHETIC_MEASURES:
        for source in SOURCES:
            statistic = SceneRankCorrelation(effects(source, measure), effects("true", measure))
            pooled, within = statistic()
            bounds = bootstrap_scenes(statistic, len(scenes), args.resamples, args.seed)
            level = spearman(np.concatenate(levels(source, measure)), np.concatenate(levels("true", measure)))
            print(
                f"  {measure:24s} {source:20s} {interval_text(pooled, bounds[0]):>25s} {interval_text(within, bounds[1]):>25s} "
                f"{level:14.3f}"
            )
    print(
        "  response beyond the geometry (guessed: the predictor minus the unedited prediction, both on the edited plan; true: the "
        "re-simulated minus the recorded future on the edited plan); a no-reaction guess has none:"
    )
    for measure in SYNTHETIC_MEASURES:
        guessed = [s["levels"]["predictor"][measure] - s["levels"]["unedited prediction"][measure] for s in scenes]
        responses = SceneRankCorrelation(guessed, [s["levels"]["true"][measure] - s["levels"]["recorded future"][measure] for s in scenes])
        value = responses()
        bounds = bootstrap_scenes(responses, len(scenes), args.resamples, args.seed)
        print(f"    {measure:24s} pooled {interval_text(value[0], bounds[0])}  within {interval_text(value[1], bounds[1])}")
    print("  the predictor's margin over the better no-reaction baseline (a constant baseline counts as 0), paired bootstrap:")
    for measure in SYNTHETIC_MEASURES:
        truth = effects("true", measure)
        correlations = [SceneRankCorrelation(effects(s, measure), truth) for s in SOURCES]

        def margins(picked, correlations=correlations):
            ours, *baselines = (correlation(picked) for correlation in correlations)
            best = [max(np.nan_to_num(b[k], nan=0.0) for b in baselines) for k in range(2)]
            return [ours[k] - best[k] for k in range(2)]

        value = margins(None)
        bounds = bootstrap_scenes(margins, len(scenes), args.resamples, args.seed)
        verdict = "  (>= 0.2 both: met)" if min(value) >= 0.2 else "  (>= 0.2 both: not met)"
        print(
            f"    {measure:24s} pooled {interval_text(value[0], bounds[0])}  within {interval_text(value[1], bounds[1])}"
            + (verdict if measure in ("time_gap_s", "lateral_deviation_ft") else "")
        )
    # Each edit varied alone: within a scene, the candidates sharing the other edits' values (the grid is the same in every scene).
    edits = scenes[0]["edits"]
    print(
        "  one edit varied, the others fixed (Spearman within scenes, mean over scenes and the others' values): predictor / recorded future / unedited prediction"
    )
    for edit in grid:
        others = [tuple(v for k, v in e.items() if k != edit) for e in edits]
        groups = [np.flatnonzero([o == key for o in others]) for key in dict.fromkeys(others)]
        cells = []
        for measure in ("lateral_deviation_ft", "time_gap_s"):
            rho = []
            for source in SOURCES:
                values = [
                    spearman(g[group], t[group]) for g, t in zip(effects(source, measure), effects("true", measure)) for group in groups
                ]
                finite = [v for v in values if np.isfinite(v)]
                rho.append(f"{np.mean(finite):6.3f}" if finite else " const")
            cells.append(f"{measure} {' / '.join(rho)}")
        print(f"    {edit:20s} " + "   ".join(cells))
    print(
        f"optimise's rule (lowest guessed lateral deviation, guessed expected smallest time gap >= {args.min_time_gap:g} s) against the "
        f"truly best of the same grid, per guess:"
    )
    for source in SOURCES:
        regret, hit = [], []
        for scene in scenes:
            truth, guess = scene["levels"]["true"], scene["levels"][source]
            best = np.where(truth["feasible"], truth["lateral_deviation_ft"], np.inf)
            pick = np.where(guess["feasible"], guess["lateral_deviation_ft"], np.inf)
            if np.isfinite(pick).any() and np.isfinite(best).any():
                chosen = int(np.argmin(pick))
                regret.append(truth["lateral_deviation_ft"][chosen] - best.min())
                hit.append(chosen == int(np.argmin(best)))
        print(
            f"  {source:20s} over {len(regret)} scenes: the true best in {np.mean(hit):.0%}, true lateral deviation "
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
