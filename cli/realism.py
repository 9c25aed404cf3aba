"""``followme realism``: how realistic a simulator's drivers are against the real FollowMe drivers (docs/realism.md)."""

from __future__ import annotations

from typing import Any

import click

from followme_core import api

from .options import (
    Progress,
    data_dir_option,
    echo_json,
    expected_errors,
    format_table,
    json_option,
    model_option,
    seed_option,
    split_option,
    threads_option,
)

#: Rows of the human table: the score names, meta first.
ROWS = ("meta", "speed_ft_s", "accel_ft_s2", "jerk_ft_s3", "yaw_rate_rad_s", "time_gap_s", "gap_along_path_ft", "lateral_offset_ft")
ROWS += ("nearest_other_ft", "collision", "lane_exit")


def _interval(value: dict[str, float] | None) -> str:
    if value is None:
        return "-"
    return f"{value['value']:.3f} [{value['low']:.3f}, {value['high']:.3f}]"


@click.command("realism")
@model_option(help="An exported .onnx plan model (its card beside it) to roll out as the simulator.")
@click.option(
    "--predictor",
    "predictor_spec",
    default=None,
    help="A registered plan-reading predictor as the simulator; NAME@RUN_DIR loads a trained run.",
)
@click.option("--baseline", type=click.Choice(sorted(api.REALISM_BASELINES)), default=None, help="A baseline simulator (docs/realism.md).")
@split_option
@click.option("--drivers", type=click.IntRange(min=1), default=16, show_default=True, help="Simulated drivers per recording.")
@click.option("--recording", "recordings", multiple=True, help="Score only this recording of the split (file name or stem); repeatable.")
@click.option("--subsets", type=click.IntRange(min=1), default=8, show_default=True, help="R-rollout subsets averaged per recording.")
@click.option("--resamples", type=click.IntRange(min=1), default=2000, show_default=True, help="Bootstrap resamples of the recordings.")
@click.option("--replan", "replan_s", type=float, default=1.0, show_default=True, help="Seconds between two predictions of the rollout.")
@data_dir_option
@threads_option
@click.option("--facts", is_flag=True, help="Print the real drivers' facts instead (placement, the paired 40 - 30 mph effect, spreads).")
@click.option(
    "--effect", is_flag=True, help="Print the simulator's paired 40 - 30 mph effect on time gap and distance gap beside the real drivers'."
)
@seed_option
@json_option
@expected_errors
def realism(
    model_path: str | None,
    predictor_spec: str | None,
    baseline: str | None,
    split: str,
    drivers: int,
    recordings: tuple[str, ...],
    subsets: int,
    resamples: int,
    replan_s: float,
    data_dir: str | None,
    threads: int,
    facts: bool,
    effect: bool,
    seed: int,
    as_json: bool,
) -> None:
    """Score every recording of a split: its real driver under the simulator's rollouts, beside the human
    ceiling (the other real drivers of its route and condition) and the floor (one of them replayed),
    per feature and as a meta score in [0, 1], with bootstrap intervals over recordings.

    Give one of --model, --predictor or --baseline; or --facts for what the real drivers do.
    """
    if facts:
        if model_path or predictor_spec or baseline:
            raise click.UsageError("--facts scores no simulator; leave out --model, --predictor and --baseline")
        _print_facts(api.real_driver_facts(data_dir, resamples, seed), as_json)
        return
    chosen = [given for given in (model_path, predictor_spec, baseline) if given]
    if len(chosen) != 1:
        raise click.UsageError("give exactly one of --model FILE.onnx, --predictor NAME[@RUN] or --baseline NAME")
    simulator: Any = model_path
    if predictor_spec:
        name, _, run = predictor_spec.partition("@")
        simulator = api.create_predictor(name, run or None, frame_rate=10.0)
    if effect:
        with Progress(f"speed effect of {chosen[0]}") as progress:
            found = api.speed_effect(
                simulator,
                baseline=baseline,
                drivers=drivers,
                seed=seed,
                resamples=resamples,
                replan_s=replan_s,
                threads=threads,
                data_dir=data_dir,
                progress=progress,
            )
        _print_effect(found, as_json)
        return
    with Progress(f"realism of {chosen[0]} on {split}") as progress:
        result = api.realism(
            simulator,
            baseline=baseline,
            split=split,
            drivers=drivers,
            seed=seed,
            subsets=subsets,
            resamples=resamples,
            replan_s=replan_s,
            threads=threads,
            data_dir=data_dir,
            recordings=list(recordings) or None,
            progress=progress,
        )
    if as_json:
        echo_json(result)
        return
    rows = [
        [name, *(_interval(result["summary"][name][kind]) for kind in ("simulator", "ceiling", "floor", "normalised"))] for name in ROWS
    ]
    click.echo(f"{chosen[0]} on {split}: {len(result['recordings'])} recordings, means with bootstrap 95% intervals over recordings")
    click.echo(format_table(["score", "simulator", "ceiling (real R)", "floor (1 real x R)", "(sim-floor)/(ceil-floor)"], rows))


def _print_facts(facts: dict[str, Any], as_json: bool) -> None:
    if as_json:
        echo_json(facts)
        return
    effect = facts["speed_effect"]
    click.echo(f"Paired effect of the lead's speed, 40 minus 30 mph, {len(effect['participants'])} participants (bootstrap 95%):")
    for name, m in effect["measures"].items():
        click.echo(f"  {name}: {m['effect']:+.3f} [{m['low']:+.3f}, {m['high']:+.3f}], negative for {m['negative']}")
    rows = []
    for condition, placed in facts["placement"].items():
        spread, distance = facts["time_gap_spread"][condition], facts["distance_gap_spread"][condition]
        offsets = placed["offsets_ft"].values()
        rows.append(
            [condition, placed["recordings"], f"{min(offsets):.0f}-{max(offsets):.0f}", placed["timing_spread_s"]]
            + [spread["mean"], spread["sd"], distance["mean"], distance["sd"]]
        )
    header = ["route and condition", "recordings", "offsets ft", "lead timing spread s", "time gap s", "SD", "distance ft", "SD"]
    click.echo(format_table(header, rows))


def _print_effect(found: dict[str, Any], as_json: bool) -> None:
    if as_json:
        echo_json(found)
        return
    rows = []
    for name, real in found["real"]["measures"].items():
        sim = found["simulated"]["measures"][name]
        rows.append(
            [
                name,
                f"{sim['effect']:+.3f} [{sim['low']:+.3f}, {sim['high']:+.3f}]",
                f"{real['effect']:+.3f} [{real['low']:+.3f}, {real['high']:+.3f}]",
            ]
        )
        rows[-1].append(found["ratio"][name])
    click.echo(f"40 minus 30 mph, {len(found['real']['participants'])} participants, {found['recordings']} recordings (bootstrap 95%):")
    click.echo(format_table(["measure", "simulator", "real drivers", "simulator / real"], rows))
