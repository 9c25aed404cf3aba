"""``followme whatif``: what the driver of one scene will do on each candidate lead plan (route design)."""

from __future__ import annotations

import math
from typing import Any

import click

from followme_core import api
from followme_core.errors import OptionError

from .options import (
    echo_json,
    expected_errors,
    file_option,
    format_table,
    horizon_option,
    json_option,
    model_option,
    model_sampling_options,
    parse_predictor_options,
    predictor_option_values,
    stacked,
)

EDIT_OPTIONS = {"shift_lateral": "--shift-lateral", "speed_scale": "--speed-scale", "turn_radius_scale": "--turn-radius-scale"}
TABLE = [
    ("lateral ft", "lateral_deviation_ft"),
    ("spread ft", "lateral_spread_ft"),
    ("gap s", "time_gap_s"),
    ("min gap s", "time_gap_min_s"),
    ("closest ft", "closest_approach_ft"),
    ("lane exits", "lane_exit_fraction"),
]
#: Rows of the candidate table under --optimise (best first).
OPTIMISE_ROWS = 10


def parse_grid(specs: tuple[str, ...]) -> dict[str, list[float]]:
    """``("shift-lateral=-6:6:13", ...)`` -> ``{"shift_lateral": [-6, -5, ..., 6]}``: NAME=LOW:HIGH:COUNT, evenly spaced."""
    grid: dict[str, list[float]] = {}
    for spec in specs:
        name, _, values = spec.partition("=")
        name = name.strip().replace("-", "_")
        parts = values.split(":")
        try:
            low, high, count = float(parts[0]), float(parts[1]), int(parts[2])
        except (ValueError, IndexError):
            raise OptionError(f"--grid {spec!r}: expected NAME=LOW:HIGH:COUNT, e.g. shift-lateral=-6:6:13") from None
        if name not in EDIT_OPTIONS:
            raise OptionError(
                f"--grid {spec!r}: {name.replace('_', '-')!r} is not one of {', '.join(o.lstrip('-') for o in EDIT_OPTIONS.values())}"
            )
        if count < 1 or (count > 1 and not high > low) or not (math.isfinite(low) and math.isfinite(high)):
            raise OptionError(f"--grid {spec!r}: needs LOW < HIGH and COUNT >= 1 (COUNT 1 takes LOW)")
        grid[name] = [low + (high - low) * i / (count - 1) for i in range(count)] if count > 1 else [low]
    return grid


def _rows(results: list[Any]) -> list[list[Any]]:
    return [[r.label, *(r.measures[key] for _, key in TABLE)] for r in results]


def load_plan_model(model_path: str | None, predictor_spec: str | None, option_values: tuple[str, ...], threads: int) -> Any:
    if (model_path is None) == (predictor_spec is None):
        raise click.UsageError("give the model: --model FILE.onnx or --predictor NAME[@RUN_DIR] (one of them)")
    if model_path is not None:
        if option_values:
            raise click.UsageError("--predictor-option applies to --predictor; an exported model's settings are in its graph")
        return api.load_model(model_path, threads)
    name, _, run = predictor_spec.partition("@")
    return api.create_predictor(name, run or None, frame_rate=10.0, **parse_predictor_options(option_values, name))


def _horizon_frames(predictor: Any, horizon: str | None, frame_rate: float) -> int | None:
    """Frames the prediction covers: the model's, else ``--horizon`` (e.g. 8s); None when neither says."""
    model_frames = getattr(predictor, "pred_len", None)
    if horizon is None:
        return model_frames
    try:
        frames = int(round(float(horizon.removesuffix("s")) * frame_rate))
    except ValueError:
        raise OptionError(f"--horizon {horizon!r}: expected seconds such as 3s, 5s or 8s") from None
    if model_frames is not None and frames != model_frames:
        raise OptionError(f"--horizon {horizon}: the model predicts {model_frames} frames ({model_frames / frame_rate:g}s)")
    return frames


#: The plan edits, as ``shifts``, ``speeds`` and ``radii`` (each a tuple of values; ``edit_values`` reads them).
edit_options = stacked(
    click.option(
        "--shift-lateral",
        "shifts",
        type=float,
        multiple=True,
        help="Edit: move the lead's path FT feet sideways (left positive); repeatable.",
    ),
    click.option(
        "--speed-scale", "speeds", type=float, multiple=True, help="Edit: the lead drives X times as fast from now on; repeatable."
    ),
    click.option(
        "--turn-radius-scale",
        "radii",
        type=float,
        multiple=True,
        help="Edit: the lead takes its turns with X times their radius; repeatable.",
    ),
)


def edit_values(shifts: tuple[float, ...], speeds: tuple[float, ...], radii: tuple[float, ...]) -> dict[str, list[float]]:
    """The edit options' values as edit name -> values, leaving out the edits not given."""
    return {name: list(values) for name, values in zip(EDIT_OPTIONS, (shifts, speeds, radii)) if values}


@click.command("whatif")
@model_option(help="An exported .onnx model that reads the lead's plan (its card beside it).")
@click.option(
    "--predictor",
    "predictor_spec",
    default=None,
    help="Or a registered plan-using predictor, NAME[@RUN_DIR] (route-follow, idm, stgcnn-plan@runs/x).",
)
@predictor_option_values
@file_option("--input", "input_path", help="Observed scene: scene.npy ([T_obs, N, 5], the data set's layout) or scene.json; needs --plan.")
@file_option(
    "--recording", "recording_path", help="Or a recording ([T, N, 5] .npy): its window starting at --frame, with its recorded lead plan."
)
@click.option("--frame", "start_frame", type=click.IntRange(min=0), default=None, help="First observed frame of the --recording window.")
@horizon_option(default=None, help="Seconds predicted (3s, 5s, 8s); default the model's.")
@file_option(
    "--plan",
    "plan_paths",
    multiple=True,
    help="A candidate plan file (space-time JSON form); repeat for more. With --input the first is the plan edits apply to.",
)
@edit_options
@click.option("--optimise", is_flag=True, help="Grid search over --grid for the best candidate (exhaustive, deterministic).")
@click.option(
    "--grid", "grid_specs", multiple=True, help="With --optimise: NAME=LOW:HIGH:COUNT, e.g. shift-lateral=-6:6:13; repeat per edit."
)
@click.option(
    "--objective",
    type=click.Choice(["lateral-deviation", "lateral-spread", "lane-exit"]),
    default="lateral-deviation",
    show_default=True,
    help="What --optimise minimises.",
)
@click.option(
    "--min-time-gap",
    type=float,
    default=None,
    help="With --optimise: keep candidates whose expected smallest time gap is at least this (s).",
)
@model_sampling_options
@click.option(
    "--lane-width",
    "lane_width_ft",
    type=click.FloatRange(min=0, min_open=True),
    default=12.0,
    show_default=True,
    help="Lane width (ft) for lane exits, about the plan's lane (an edited plan's is the recorded one's), else the lead's path.",
)
@json_option
@click.option(
    "--plot", "plot_path", type=click.Path(dir_okay=False), default=None, help="Draw the lead paths and ego samples per candidate (.png)."
)
@expected_errors
def whatif(
    model_path,
    predictor_spec,
    option_values,
    input_path,
    recording_path,
    start_frame,
    horizon,
    plan_paths,
    shifts,
    speeds,
    radii,
    optimise,
    grid_specs,
    objective,
    min_time_gap,
    num_samples,
    seed,
    threads,
    lane_width_ft,
    as_json,
    plot_path,
) -> None:
    """Predict the ego of one scene on candidate lead plans and compare how it follows (feet, seconds).

    Candidates: the recorded plan (--recording) or the first --plan, every further --plan, and the
    recorded plan edited by every combination of the --shift-lateral, --speed-scale and
    --turn-radius-scale values. All run through the model in one batched call. The measures are the
    model's prediction, not a measurement of drivers.
    """
    predictor = load_plan_model(model_path, predictor_spec, option_values, threads)
    if getattr(predictor, "plan_form", None) is None:
        raise OptionError(
            f"{model_path or predictor_spec} takes no lead plan, so candidate plans cannot change its prediction; use a plan-using model"
        )
    frame_rate = getattr(predictor, "frame_rate", None) or 10.0
    pred_len = _horizon_frames(predictor, horizon, frame_rate)
    if (input_path is None) == (recording_path is None):
        raise click.UsageError("give the scene: --input scene.npy (with --plan) or --recording FILE --frame F")
    plans = [api.Candidate(path.stem, api.read_space_time_plan(path, pred_len, frame_rate)) for path in plan_paths]
    if recording_path is not None:
        if start_frame is None:
            raise click.UsageError("--recording needs --frame F (the window's first observed frame)")
        if pred_len is None:
            raise click.UsageError("--recording with this predictor needs --horizon (e.g. 8s)")
        scene = api.scene_from_recording(recording_path, start_frame, pred_len, frame_rate)
        base = api.Candidate("recorded", scene.lead_plan)
    else:
        if not plans:
            raise click.UsageError("--input needs at least one --plan FILE (the scene file holds no lead plan)")
        scene = api.read_scene(input_path)
        base, plans = plans[0], plans[1:]
    edits = edit_values(shifts, speeds, radii)
    if optimise:
        if edits:
            raise click.UsageError("--optimise searches --grid; give edit values there (NAME=LOW:HIGH:COUNT), not as --shift-lateral etc.")
        grid = parse_grid(grid_specs)
        if not grid:
            raise click.UsageError("--optimise needs at least one --grid NAME=LOW:HIGH:COUNT")
        click.echo(f"followme: searching {math.prod(len(v) for v in grid.values())} candidates (exhaustive grid)", err=True)
        result = api.optimise_plan(predictor, scene, base.plan, grid, objective, min_time_gap, num_samples, seed, lane_width_ft)
        _report_optimise(result, grid, as_json)
        shown = [result.recorded] + ([result.best] if result.best is not None else [])
        plotted = [base.plan] + ([result.best_plan] if result.best is not None else [])
    else:
        if grid_specs:
            raise click.UsageError("--grid applies with --optimise")
        candidates = api.whatif_candidates(base, plans, edits)
        shown = api.whatif(predictor, scene, candidates, num_samples, seed, lane_width_ft)
        plotted = [c.plan for c in candidates]
        if as_json:
            echo_json(
                {
                    "units": {"length": "ft", "time": "s"},
                    "samples_per_candidate": num_samples,
                    "seed": seed,
                    "lane_width_ft": lane_width_ft,
                    "candidates": [r.to_dict(with_samples=True) for r in shown],
                }
            )
        else:
            click.echo(format_table(["candidate", *(h for h, _ in TABLE)], _rows(shown)))
    if plot_path is not None:
        api.plot_whatif(scene, plotted, shown, plot_path)
        click.echo(f"followme: wrote {plot_path}", err=True)


def _report_optimise(result: Any, grid: dict[str, list[float]], as_json: bool) -> None:
    measure = result.measure
    improvement = result.improvement
    if as_json:
        echo_json(
            {
                "search": "exhaustive grid",
                "grid": grid,
                "objective": result.objective,
                "measure": measure,
                "min_time_gap_s": result.min_time_gap_s,
                "evaluated": len(result.results),
                "feasible": len(result.feasible),
                "recorded": result.recorded.to_dict(),
                "best": None if result.best is None else result.best.to_dict(),
                "improvement": improvement,
                "candidates": [r.to_dict() for r in result.results],
            }
        )
        return
    floor = "" if result.min_time_gap_s is None else f", expected smallest time gap >= {result.min_time_gap_s:g} s"
    click.echo(f"exhaustive grid search: {len(result.results)} candidates, {len(result.feasible)} feasible{floor}; minimising {measure}")
    ranked = sorted(result.feasible, key=lambda r: r.measures[measure])[:OPTIMISE_ROWS]
    click.echo(format_table(["candidate", *(h for h, _ in TABLE)], _rows([result.recorded, *ranked])))
    if result.best is None:
        click.echo("no candidate meets the time-gap floor")
        return
    click.echo(
        f"best: {result.best.label}: {measure} {result.best.measures[measure]:.3f} against {result.recorded.measures[measure]:.3f} "
        f"on the recorded plan (improvement {improvement:.3f})"
    )
