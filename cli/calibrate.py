"""``followme calibrate``: choose a trained model's sample spread (and a plan model's route snap) on the validation split
(``followme_core.api.calibrate_spread``)."""

from __future__ import annotations

import click

from followme_core import api

from . import options


@click.command("calibrate")
@click.option("--predictor", "predictor_name", required=True, help="Registered predictor with a sample spread (stgcnn, stgcnn-plan).")
@options.checkpoint_option(required=True, help="Run folder of the trained model; the chosen spread is stored there.")
@options.horizon_option()
@options.samples_option
@options.seed_option
@click.option("--grid", default=None, help="Comma-separated factors to try; default 1 to 3 in steps of 0.05.")
@click.option("--snap-grid", default=None, help="Comma-separated route snaps to try (plan models); default 0 to 1 in steps of 0.05.")
@click.option("--dry-run", is_flag=True, help="Report the choice without storing it.")
@options.json_option
@options.dataset_options
@options.expected_errors
def calibrate_command(predictor_name, checkpoint, horizon, num_samples, seed, grid, snap_grid, dry_run, as_json, data) -> None:
    """Widen the model's K samples about their mean by the factor (1 = as trained) with the lowest
    best-of-K ADE on the validation split, and store it with the model. A model that reads the
    lead's plan (stgcnn-plan) then also gets the route snap (0 = as trained, 1 = every sample on
    the route-follow line across the lead's path) with the lowest ADE at that spread.

    IMLE-trained samples come out tighter than the errors they make; both are chosen on
    validation only, and `followme export` carries them into the ONNX graph.
    """
    factors = api.SPREAD_GRID if grid is None else numbers(grid, "--grid")
    snaps = api.ROUTE_SNAP_GRID if snap_grid is None else numbers(snap_grid, "--snap-grid")
    click.echo(f"followme: calibrating {predictor_name} from {checkpoint} on the val split at {horizon}", err=True)
    record = api.calibrate_spread(
        predictor_name, checkpoint, options.open_data(data), horizon, factors, num_samples, seed, write=not dry_run, route_snap_grid=snaps
    )
    if as_json:
        options.echo_json(record)
        return
    rows = [[row["spread"], row["ade"], row["fde"], "<- chosen" if row["spread"] == record["spread"] else ""] for row in record["tried"]]
    click.echo(options.format_table(["spread", "val ADE", "val FDE", ""], rows))
    stored = " (not stored: --dry-run)" if dry_run else f" (stored in {checkpoint})"
    click.echo(f"sample spread: {record['spread']}" + stored)
    if "route_snap" in record:
        snap = record["route_snap"]
        rows = [[row["snap"], row["ade"], row["fde"], "<- chosen" if row["snap"] == snap["snap"] else ""] for row in snap["tried"]]
        click.echo(options.format_table(["route snap", "val ADE", "val FDE", ""], rows))
        click.echo(f"route snap: {snap['snap']}" + stored)


def numbers(text: str, option: str) -> list[float]:
    """The comma-separated numbers of option ``option``'s value ``text``; BadParameter when one is not a number."""
    try:
        return [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a comma-separated list of numbers", param_hint=option) from None
