"""``followme plot``: predicted samples of one or more predictors on chosen windows (``followme_core.api.plot_predictions``)."""

from __future__ import annotations

import click

from followme_core import api

from .options import dataset_options, expected_errors, open_data, prediction_options


@click.command()
@prediction_options(multiple=True)
@click.option("--window", "window_ids", multiple=True, help="A window as FILE:FRAME (its first observed frame); repeatable.")
@click.option("--random", type=click.IntRange(min=1), default=None, help="N random windows (seeded by --seed).")
@click.option("--worst", type=click.IntRange(min=1), default=None, help="The N windows where the first predictor's ADE is largest.")
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="Figure file (.png, .pdf, .svg).")
@dataset_options
@expected_errors
def plot(chosen, horizon, split, num_samples, seed, window_ids, random, worst, out, data) -> None:
    """Plot observed vehicles, the true future and K samples per predictor, side by side (feet)."""
    api.check_writable(out, "--out")
    dataset = open_data(data)
    predictors = chosen.build(dataset)
    chosen = api.plot_predictions(predictors, out, dataset, split, horizon, window_ids, random, worst, num_samples, seed)
    click.echo(f"followme: wrote {out}", err=True)
    for name in chosen:
        click.echo(name)
