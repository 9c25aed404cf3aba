"""``followme export``: a trained predictor to ``models_onnx/NAME.onnx`` with its model card."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import click

from followme_core.api import create_metrics, create_predictor, read_run
from followme_core.scoring.evaluation import evaluate
from followme_core.interfaces import metric_unit
from followme_core.paths import check_writable

from .options import dataset_options, echo_json, expected_errors, open_dataset_from_options, parse_predictor_options, predictor_option_values


@click.command("export")
@click.option("--checkpoint", type=click.Path(file_okay=False), default=None, help="Run folder from `followme train`.")
@click.option("--predictor", "predictor_name", default=None, help="Export an untrained predictor with default settings instead (e.g. kalman).")
@click.option("--horizon", default=None, help="Horizon, when exporting with --predictor.")
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="The .onnx file; its card NAME.json is written beside it.")
@click.option("--evaluate/--no-evaluate", "run_evaluation", default=True, show_default=True,
              help="Score the exported file on the test split and record the metrics in the card.")
@click.option("--dtype", type=click.Choice(["float32", "float64"]), default="float32", show_default=True,
              help="Precision of the graph (float64 keeps ONNX within 1e-4 ft of torch for outputs of hundreds of feet).")
@click.option("--samples", "num_samples", type=click.IntRange(min=1), default=20, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@predictor_option_values
@click.option("--json", "as_json", is_flag=True, help="Print the card.")
@dataset_options
@expected_errors
def export(checkpoint, predictor_name, horizon, out, run_evaluation, dtype, num_samples, seed, option_values, as_json, **data_options) -> None:
    """Export to ONNX (noise as an explicit input, dynamic batch, vehicle and sample axes), check the
    graph with onnx's checker, and write the model card the runtime verifies."""
    from followme_core.runtime.export import export_onnx, write_card
    from followme_core.runtime import OnnxPredictor

    if (checkpoint is None) == (predictor_name is None):
        raise click.UsageError("give exactly one of --checkpoint RUN or --predictor NAME")
    check_writable(out, "--out")
    extra = {}
    if checkpoint is not None:
        run = read_run(checkpoint)
        predictor_name, horizon = run["predictor"], run["config"]["horizon"]
        data_options["dataset_name"] = run["dataset"]
        extra = {"source_checkpoint": str(checkpoint), "training_command": run.get("command"), "training_summary": run.get("summary")}
    elif horizon is None:
        raise click.UsageError("--horizon is needed with --predictor")
    dataset = open_dataset_from_options(**data_options)
    predictor = create_predictor(predictor_name, checkpoint, dataset.frame_rate, dataset.length_unit, **parse_predictor_options(option_values, predictor_name))
    out = Path(out)
    windows = dataset.windows("test", horizon)
    obs_len = windows.protocol["obs_len"]
    card = export_onnx(predictor, out, horizon, obs_len, dataset.pred_len(horizon), dataset.frame_rate, {"dataset": dataset.name, **extra}, dtype)
    click.echo(f"followme: wrote {out} and {out.with_suffix('.json')}", err=True)
    if run_evaluation:
        metrics = create_metrics()
        result = evaluate(OnnxPredictor(out), windows.batch, metrics, num_samples, seed)
        card["test_metrics"] = {
            "split": "test", "n_windows": result.n_windows, "num_samples": num_samples, "seed": seed,
            "protocol": windows.protocol, "metrics": result.metrics, "units": {name: metric_unit(m, dataset.length_unit) for name, m in metrics.items()},
            "measured_with": shlex.join(["followme", "eval", "--predictor", "onnx", "--model", str(out), "--horizon", horizon,
                                         "--dataset", dataset.name, "--samples", str(num_samples), "--seed", str(seed), "--json"]),
        }
        write_card(out, card)
    card["export_command"] = shlex.join(["followme", *sys.argv[1:]])
    write_card(out, card)
    if as_json:
        echo_json(card)
