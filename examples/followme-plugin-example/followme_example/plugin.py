"""The hook implementations followme loads through this package's entry point."""

from __future__ import annotations

import click

from followme_core import hookimpl


@hookimpl
def register_predictors(register):
    from .ctrv import CTRVPredictor

    register("ctrv", CTRVPredictor, description="constant turn rate and velocity, sampled turn-rate and speed variants")


@hookimpl
def register_metrics(register):
    from .gap_error import GapError

    register("gap-error", GapError, description="best-of-K sample's mean |error| of the distance to the lead (ft)")


@hookimpl
def register_datasets(register):
    from .csv_tracks import CsvTracksDataset

    register("csv-tracks", CsvTracksDataset, description="tracks from CSV files (frame,vehicle,class,x,y; feet, 10 Hz)")


@hookimpl
def register_commands(cli):
    @cli.command("miss-curve")
    @click.argument("samples_file", type=click.Path(exists=True, dir_okay=False))
    @click.option("--thresholds", default="1,3,6,10,20", show_default=True, help="Comma-separated thresholds in feet.")
    def miss_curve(samples_file, thresholds):
        """Miss rate at several thresholds for a file from `followme eval --save-samples`."""
        import numpy as np

        from followme_plugins.metrics.miss_rate import miss_rate

        try:
            with np.load(samples_file, allow_pickle=False) as data:
                samples, truth = data["samples"], data["gt"]
        except (KeyError, ValueError, OSError) as exc:
            raise click.ClickException(f"{samples_file}: not a samples file with `samples` and `gt` ({exc})") from None
        for threshold in (float(t) for t in thresholds.split(",")):
            click.echo(f"{threshold:8.2f} ft  {miss_rate(samples, truth, threshold).mean():.4f}")
