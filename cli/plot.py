"""``followme plot``: predicted samples of one or more predictors on chosen windows (``followme_core.api.plot_predictions``)."""

from __future__ import annotations

import click

from followme_core import api

from .options import (
    build_predictors,
    dataset_options,
    expected_errors,
    horizon_option,
    open_dataset_from_options,
    predictor_options,
    samples_option,
    seed_option,
    split_option,
)


@click.command()
@predictor_options(multiple=True)
@horizon_option()
@split_option
@click.option("--window", "window_ids", multiple=True, help="A window as FILE:FRAME (its first observed frame); repeatable.")
@click.option("--random", type=click.IntRange(min=1), default=None, help="N random windows (seeded by --seed).")
@click.option("--worst", type=click.IntRange(min=1), default=None, help="The N windows where the first predictor's ADE is largest.")
@samples_option
@seed_option
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="Figure file (.png, .pdf, .svg).")
@dataset_options
@expected_errors
def plot(
    predictor_specs,
    checkpoint,
    model_path,
    option_values,
    horizon,
    split,
    window_ids,
    random,
    worst,
    num_samples,
    seed,
    out,
    **data_options,
) -> None:
    """Plot observed vehicles, the true future and K samples per predictor, side by side (feet)."""
    api.check_writable(out, "--out")
    dataset = open_dataset_from_options(**data_options)
    predictors = build_predictors(predictor_specs, checkpoint, model_path, option_values, dataset)
    chosen = api.plot_predictions(predictors, out, dataset, split, horizon, window_ids, random, worst, num_samples, seed)
    click.echo(f"followme: wrote {out}", err=True)
    for name in chosen:
        click.echo(name)
