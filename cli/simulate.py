"""``followme simulate``: closed-loop rollouts of simulated drivers over a whole recording's route."""

from __future__ import annotations

from typing import Any

import click

from followme_core import api
from followme_core.errors import OptionError

from .options import (
    echo_json,
    expected_errors,
    file_option,
    format_table,
    json_option,
    model_option,
    predictor_option_values,
    seed_option,
    threads_option,
)
from .whatif import edit_options, edit_values, load_plan_model

#: Columns of the human table: header -> measure (the median over drivers; flags: how many drivers).
TABLE = [
    ("gap s", "time_gap_s"),
    ("gap ft", "distance_gap_ft"),
    ("lateral ft", "lateral_deviation_ft"),
    ("closest ft", "closest_approach_ft"),
    ("speed ft/s", "speed_ft_s"),
    ("accel sd", "accel_std_ft_s2"),
    ("lane exits", "lane_exit"),
    ("hit lead", "collision_lead"),
    ("hit other", "collision_other"),
]


def parse_seconds(text: str, option: str) -> float:
    """``"1s"``, ``"1.5"``, ``"500ms"`` -> seconds."""
    value = text.strip().lower()
    scale = 1.0
    if value.endswith("ms"):
        value, scale = value[:-2], 1e-3
    elif value.endswith("s"):
        value = value[:-1]
    try:
        return float(value) * scale
    except ValueError:
        raise OptionError(f"{option} {text!r}: expected seconds such as 1s, 0.5s or 500ms") from None


def _row(label: str, summary: dict[str, Any]) -> list[Any]:
    overall = summary["overall"]
    return [label, *(overall[key].get("median", overall[key].get("count")) for _, key in TABLE)]


@click.command("simulate")
@file_option("--recording", "recording_path", required=True, help="The recording ([T, N, 5] .npy, row 1 the lead) whose route is driven.")
@click.option("--start-frame", type=click.IntRange(min=0), default=0, show_default=True, help="First frame (the warm start begins here).")
@edit_options
@click.option("--drivers", type=click.IntRange(min=1), default=32, show_default=True, help="Simulated drivers per candidate.")
@click.option("--replan", "replan", default="1s", show_default=True, help="Seconds between predictions (a whole number of frames).")
@seed_option
@model_option(help="An exported .onnx plan model (its card beside it); default: the shipped models_onnx/simulator.onnx.")
@click.option("--predictor", "predictor_spec", default=None, help="Or a registered plan-using predictor, NAME[@RUN_DIR].")
@predictor_option_values
@threads_option
@click.option(
    "--lane-width",
    "lane_width_ft",
    type=click.FloatRange(min=0, min_open=True),
    default=12.0,
    show_default=True,
    help="Lane width (ft) for lane exits, about the recorded lead path.",
)
@click.option(
    "--save", "save_path", type=click.Path(dir_okay=False), default=None, help="Write the rollouts (.npz: ego, frames, lead, labels)."
)
@json_option
@click.option(
    "--plot",
    "plot_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Draw the route and every driver's path per candidate (.png).",
)
@expected_errors
def simulate(
    recording_path,
    start_frame,
    shifts,
    speeds,
    radii,
    drivers,
    replan,
    seed,
    model_path,
    predictor_spec,
    option_values,
    threads,
    lane_width_ft,
    save_path,
    as_json,
    plot_path,
) -> None:
    """Drive simulated drivers behind the lead over the whole route of a recording (closed loop, feet, seconds).

    The first frames are the real driver's (the warm start); then the model predicts each driver from
    what the simulation produced, re-planning every --replan; the lead drives its recorded plan, or
    the plan edited by every combination of --shift-lateral, --speed-scale and --turn-radius-scale
    (each a candidate); the other vehicles are replayed. The measures are the model's drivers, not
    measurements of people; the recorded driver's are printed beside them.
    """
    if save_path is not None:
        api.check_writable(save_path, "--save")
    if plot_path is not None:
        api.check_writable(plot_path, "--plot")
        api.check_plotting()
    replan_s = parse_seconds(replan, "--replan")
    if model_path is None and predictor_spec is None:
        if option_values:
            raise click.UsageError("--predictor-option applies to --predictor")
        model = api.default_simulator(threads)
    else:
        model = load_plan_model(model_path, predictor_spec, option_values, threads)
    edits = edit_values(shifts, speeds, radii)
    click.echo(f"followme: simulating {drivers} drivers over {recording_path.name}, re-planning every {replan_s:g} s", err=True)
    result = api.simulate(
        recording_path,
        model,
        start_frame=start_frame,
        edits=edits,
        drivers=drivers,
        replan_s=replan_s,
        seed=seed,
        threads=threads,
        lane_width_ft=lane_width_ft,
    )
    if save_path is not None:
        api.save_rollouts(result.rollouts, save_path)
        click.echo(f"followme: wrote {save_path}", err=True)
    if plot_path is not None:
        api.plot_rollouts(result, plot_path)
        click.echo(f"followme: wrote {plot_path}", err=True)
    summary = result.to_dict()
    if as_json:
        for candidate in summary["candidates"]:
            if candidate["label"] == "recorded":  # against the other real drivers of its route and condition (docs/realism.md)
                candidate["realism"] = api.rollouts_realism(result.rollouts, recording_path)
        echo_json(summary)
        return
    header = ["candidate", *(h for h, _ in TABLE)]
    rows = [_row(c["label"], c) for c in summary["candidates"]] + [_row("recorded driver", summary["recorded_driver"])]
    click.echo(format_table(header, rows))
    click.echo(f"(median over {drivers} drivers; lane exits and hits: how many drivers)")
