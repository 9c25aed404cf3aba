"""``followme calibrate``: choose a trained model's sample spread (a plan model's route snap, and the samples'
smoothing in time) on the validation split (``followme_core.api.calibrate_spread``)."""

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
@click.option("--snap-grid", default=None, help="Comma-separated route snaps to try (plan models); default 0 to 1 in steps of 0.1.")
@click.option(
    "--lateral-scale-grid", default=None, help="Comma-separated lateral scales to try (plan models); default 0.5 to 2 in steps of 0.1."
)
@click.option("--dry-run", is_flag=True, help="Report the choice without storing it.")
@options.json_option
@options.dataset_options
@options.expected_errors
def calibrate_command(
    predictor_name, checkpoint, horizon, num_samples, seed, grid, snap_grid, lateral_scale_grid, dry_run, as_json, data
) -> None:
    """Widen the model's K samples about their mean by the factor (1 = as trained) with the lowest
    best-of-K ADE on the validation split, and store it with the model. A model that reads the
    lead's plan (stgcnn-plan) is then calibrated across the lead's path at that spread: the route
    snap (how far the samples' mean moves onto the line route-follow drives, moved by the model's
    lateral head where it has one; 0 = as trained) and the lateral scale (of their spread across
    it; 1 = as trained) with the lowest ADE among the pairs that do not raise the validation KDE NLL.
    Last, the samples are smoothed in time: the degree of the polynomial their per-frame
    displacements are projected onto (0 = as trained) with the lowest ADE among those whose mean
    |dv/dt| is within 1.5x the true futures' either way, so that each sample is a drivable trajectory.

    IMLE-trained samples come out tighter than the errors they make, and jitter from frame to
    frame; all of these are chosen on validation only, and `followme export` carries them into the
    ONNX graph.
    """
    factors = api.SPREAD_GRID if grid is None else numbers(grid, "--grid")
    snaps = api.ROUTE_SNAP_GRID if snap_grid is None else numbers(snap_grid, "--snap-grid")
    scales = api.LATERAL_SCALE_GRID if lateral_scale_grid is None else numbers(lateral_scale_grid, "--lateral-scale-grid")
    click.echo(f"followme: calibrating {predictor_name} from {checkpoint} on the val split at {horizon}", err=True)
    record = api.calibrate_spread(
        predictor_name,
        checkpoint,
        options.open_data(data),
        horizon,
        factors,
        num_samples,
        seed,
        write=not dry_run,
        route_snap_grid=snaps,
        lateral_scale_grid=scales,
    )
    if as_json:
        options.echo_json(record)
        return
    rows = [[row["spread"], row["ade"], row["fde"], "<- chosen" if row["spread"] == record["spread"] else ""] for row in record["tried"]]
    click.echo(options.format_table(["spread", "val ADE", "val FDE", ""], rows))
    stored = " (not stored: --dry-run)" if dry_run else f" (stored in {checkpoint})"
    click.echo(f"sample spread: {record['spread']}" + stored)
    if "across_path" in record:
        across = record["across_path"]
        chosen = (across["route_snap"], across["lateral_scale"])
        checked = sorted((row for row in across["tried"] if "kde_nll" in row), key=lambda row: row["ade"])
        rows = [
            [
                row["route_snap"],
                row["lateral_scale"],
                row["ade"],
                row["fde"],
                row["kde_nll"],
                "<- chosen" if (row["route_snap"], row["lateral_scale"]) == chosen else "",
            ]
            for row in checked
        ]
        click.echo(
            f"across the lead's path ({len(across['tried'])} pairs; those checked for KDE NLL, {across['kde_nll_with_neither']:.3f} with neither):"
        )
        click.echo(options.format_table(["route snap", "lateral scale", "val ADE", "val FDE", "val KDE NLL", ""], rows))
        click.echo(f"route snap: {chosen[0]}, lateral scale: {chosen[1]}" + stored)
    if "smoothing" in record:
        smoothing = record["smoothing"]
        rows = [
            [row["degree"], row["ade"], row["fde"], row["accel_ratio"], "<- chosen" if row["degree"] == smoothing["degree"] else ""]
            for row in smoothing["tried"]
        ]
        click.echo("smoothing in time (degree 0: as trained; |dv/dt| ratio: the samples' mean over the true futures'):")
        click.echo(options.format_table(["degree", "val ADE", "val FDE", "|dv/dt| ratio", ""], rows))
        click.echo(f"smoothing: degree {smoothing['degree']}" + stored)


def numbers(text: str, option: str) -> list[float]:
    """The comma-separated numbers of option ``option``'s value ``text``; BadParameter when one is not a number."""
    try:
        return [float(part) for part in options.split_names(text) or []]
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a comma-separated list of numbers", param_hint=option) from None
