"""``followme eval``: score a predictor on a split with every metric."""

from __future__ import annotations

import io
import sys
from pathlib import Path

import click
import numpy as np

from followme_core.api import create_metrics, create_predictor
from followme_core.scoring.evaluation import evaluate
from followme_core.interfaces import metric_unit
from followme_core.paths import atomic_write_bytes

from .options import dataset_options, echo_json, expected_errors, format_table, open_dataset_from_options, split_names


@click.command("eval")
@click.option("--predictor", "predictor_name", required=True, help="Registered predictor (see `followme plugins`).")
@click.option("--horizon", default="3s", show_default=True, help="Prediction horizon, e.g. 3s, 5s, 8s.")
@click.option("--split", default="test", show_default=True, help="Which split to score.")
@click.option("--samples", "num_samples", type=click.IntRange(min=1), default=20, show_default=True, help="Samples K per window.")
@click.option("--seed", type=int, default=0, show_default=True, help="Sampling seed; the same seed gives the same samples.")
@click.option("--checkpoint", type=click.Path(), default=None, help="Run folder of a trained predictor (from `followme train`).")
@click.option("--model", "model_path", type=click.Path(dir_okay=False), default=None, help="Model file, for predictors that read one (e.g. onnx).")
@click.option("--metrics", "metric_names", default=None, help="Comma-separated metrics; default every registered metric.")
@click.option("--batch-size", type=click.IntRange(min=1), default=512, show_default=True, help="Windows per predictor call.")
@click.option("--save-samples", type=click.Path(dir_okay=False), default=None, help="Write gt [B,T,2], samples [B,K,T,2] and obs to this .npz.")
@click.option("--json", "as_json", is_flag=True, help="One JSON object instead of a table.")
@dataset_options
@expected_errors
def eval_command(predictor_name, horizon, split, num_samples, seed, checkpoint, model_path, metric_names, batch_size, save_samples, as_json, **data_options) -> None:
    """Evaluate a predictor: best-of-K ADE/FDE and the other metrics, in feet."""
    metrics = create_metrics(split_names(metric_names))
    dataset = open_dataset_from_options(**data_options)
    predictor = create_predictor(predictor_name, checkpoint, dataset.frame_rate, **({"model": model_path} if model_path else {}))
    windows = dataset.windows(split, horizon)
    with click.progressbar(length=len(windows.batch), label=f"{predictor_name} on {dataset.name} {split} {horizon}", file=sys.stderr) as bar:
        result = evaluate(predictor, windows.batch, metrics, num_samples, seed, batch_size, keep_samples=save_samples is not None, progress=bar.update)
    if save_samples is not None:
        batch = windows.batch
        buffer = io.BytesIO()
        np.savez_compressed(buffer, gt=batch.future, samples=result.samples, obs=batch.obs, mask=batch.mask,
                            sources=np.array(batch.sources, dtype=str), start_frames=batch.start_frames)
        atomic_write_bytes(Path(save_samples), buffer.getvalue())
        click.echo(f"followme: wrote samples to {save_samples}", err=True)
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
        return
    rows = []
    for name, value in result.metrics.items():
        if isinstance(value, dict):
            rows.extend([f"{name}.{key}", v, units[name] if key == "value" else ""] for key, v in value.items())
        else:
            rows.append([name, value, units[name]])
    click.echo(f"{predictor_name} on {dataset.name} {split} at {horizon}: {result.n_windows} windows, K={num_samples}, seed {seed}")
    click.echo(format_table(["metric", "value", "unit"], rows))
