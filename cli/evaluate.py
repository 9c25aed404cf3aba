"""``followme eval``: score a predictor on a split with every metric (``followme_core.api.evaluate``)."""

from __future__ import annotations

import click

from followme_core import api

from .options import (
    Progress,
    dataset_options,
    echo_json,
    expected_errors,
    format_table,
    metric_rows,
    json_option,
    open_data,
    prediction_options,
    split_names,
    warn,
)


@click.command("eval")
@prediction_options()
@click.option("--metrics", "metric_names", default=None, help="Comma-separated metrics; default every registered metric.")
@click.option("--batch-size", type=click.IntRange(min=1), default=512, show_default=True, help="Windows per predictor call.")
@click.option(
    "--save-samples",
    type=click.Path(dir_okay=False),
    default=None,
    help="Write gt [B,T,2], samples [B,K,T,2] and the metric context (obs, classes, mask, lead plan, ...) to this .npz.",
)
@json_option
@dataset_options
@expected_errors
def eval_command(chosen, horizon, split, num_samples, seed, metric_names, batch_size, save_samples, as_json, data) -> None:
    """Evaluate a predictor: best-of-K ADE/FDE and the other metrics, in feet."""
    if save_samples is not None:
        api.check_writable(save_samples, "--save-samples")
    dataset = open_data(data)
    ((label, predictor),) = chosen.build(dataset).items()
    with Progress(f"{label} on {dataset.name} {split} {horizon}") as progress:
        result = api.evaluate(
            predictor,
            dataset,
            split,
            horizon,
            split_names(metric_names),
            num_samples,
            seed,
            batch_size,
            keep_samples=save_samples is not None,
            progress=progress,
            checkpoint=chosen.checkpoint,
            warn=warn,
        )
    report = result.report
    if as_json:
        echo_json(report)
    else:
        click.echo(f"{label} on {dataset.name} {split} at {horizon}: {report['n_windows']} windows, K={num_samples}, seed {seed}")
        click.echo(format_table(["metric", "value", "unit", "notes"], metric_rows(report["metrics"], report["units"])))
    if save_samples is not None:  # after the scores are out, so a failed write loses none of them
        result.save_samples(save_samples)
        click.echo(f"followme: wrote samples to {save_samples}", err=True)
