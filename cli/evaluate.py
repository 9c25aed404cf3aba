"""``followme eval``: score a predictor on a split with every metric."""

from __future__ import annotations

import io
import sys
from pathlib import Path

import click
import numpy as np

from followme_core.api import check_plan_support, create_metrics
from followme_core.scoring.evaluation import evaluate, split_by_context
from followme_core.interfaces import metric_unit
from followme_core.metric_context import MetricContext
from followme_core.paths import atomic_write_bytes, check_writable

from .options import build_predictors, dataset_options, echo_json, expected_errors, format_table, open_dataset_from_options, predictor_options, split_names


@click.command("eval")
@predictor_options()
@click.option("--horizon", default="3s", show_default=True, help="Prediction horizon, e.g. 3s, 5s, 8s.")
@click.option("--split", default="test", show_default=True, help="Which split to score.")
@click.option("--samples", "num_samples", type=click.IntRange(min=1), default=20, show_default=True, help="Samples K per window.")
@click.option("--seed", type=int, default=0, show_default=True, help="Sampling seed; the same seed gives the same samples.")
@click.option("--metrics", "metric_names", default=None, help="Comma-separated metrics; default every registered metric.")
@click.option("--batch-size", type=click.IntRange(min=1), default=512, show_default=True, help="Windows per predictor call.")
@click.option("--save-samples", type=click.Path(dir_okay=False), default=None, help="Write gt [B,T,2], samples [B,K,T,2] and the metric context (obs, classes, mask, lead plan, ...) to this .npz.")
@click.option("--json", "as_json", is_flag=True, help="One JSON object instead of a table.")
@dataset_options
@expected_errors
def eval_command(predictor_specs, checkpoint, model_path, option_values, horizon, split, num_samples, seed, metric_names, batch_size, save_samples, as_json, **data_options) -> None:
    """Evaluate a predictor: best-of-K ADE/FDE and the other metrics, in feet."""
    if save_samples is not None:
        check_writable(save_samples, "--save-samples")
    metrics = create_metrics(split_names(metric_names))
    dataset = open_dataset_from_options(**data_options)
    (predictor_name, predictor), = build_predictors(predictor_specs, checkpoint, model_path, option_values, dataset).items()
    check_plan_support(predictor, dataset)
    windows = dataset.windows(split, horizon)
    source = f"data set {dataset.name!r}"
    if metric_names is None:
        metrics, skipped = split_by_context(metrics, MetricContext.from_batch(windows.batch, dataset.frame_rate, dataset.length_unit, source))
        for problem in skipped:
            click.echo(f"followme: skipped: {problem}", err=True)
    with click.progressbar(length=len(windows.batch), label=f"{predictor_name} on {dataset.name} {split} {horizon}", file=sys.stderr) as bar:
        result = evaluate(predictor, windows.batch, metrics, num_samples, seed, batch_size, keep_samples=save_samples is not None, progress=bar.update,
                          frame_rate=dataset.frame_rate, length_unit=dataset.length_unit, source=source)
    units = {name: metric_unit(metric, dataset.length_unit) for name, metric in metrics.items()}
    report = {
        "predictor": predictor.describe(),
        "checkpoint": checkpoint,
        "dataset": dataset.name,
        "split": split,
        "horizon": horizon,
        "num_samples": num_samples,
        "seed": seed,
        "n_windows": result.n_windows,
        "protocol": windows.protocol,
        "windows_report": windows.report.to_dict(),
        "metrics": result.metrics,
        "units": units,
    }
    if as_json:
        echo_json(report)
    else:
        _print_table(predictor_name, report)
    if save_samples is not None:  # after the scores are out, so a failed write loses none of them
        batch = windows.batch
        buffer = io.BytesIO()
        context = MetricContext.from_batch(batch, dataset.frame_rate, dataset.length_unit)
        np.savez_compressed(buffer, gt=batch.future, samples=result.samples, sources=np.array(batch.sources, dtype=str),
                            start_frames=batch.start_frames, **context.to_arrays())
        atomic_write_bytes(Path(save_samples), buffer.getvalue())
        click.echo(f"followme: wrote samples to {save_samples}", err=True)


def _print_table(label: str, report: dict) -> None:
    units = report["units"]
    rows = []
    for name, value in report["metrics"].items():
        if isinstance(value, dict):
            rows.extend([f"{name}.{key}", v, units[name] if key == "value" else ""] for key, v in value.items())
        else:
            rows.append([name, value, units[name]])
    click.echo(f"{label} on {report['dataset']} {report['split']} at {report['horizon']}: {report['n_windows']} windows, "
               f"K={report['num_samples']}, seed {report['seed']}")
    click.echo(format_table(["metric", "value", "unit"], rows))
