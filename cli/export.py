"""``followme export``: a trained predictor to ``models_onnx/NAME.onnx`` with its model card (``followme_core.api.export_model``)."""

from __future__ import annotations

from pathlib import Path

import click

from followme_core import api

from .options import (
    checkpoint_option,
    command_line,
    dataset_options,
    echo_json,
    expected_errors,
    horizon_option,
    json_option,
    predictor_by_name,
    samples_option,
    seed_option,
)


@click.command("export")
@checkpoint_option(help="Run folder from `followme train`.")
@predictor_by_name(required=False, help="Export an untrained predictor with default settings instead (e.g. kalman).")
@horizon_option(None, "Horizon, when exporting with --predictor.")
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="The .onnx file; its card NAME.json is written beside it.")
@click.option(
    "--evaluate/--no-evaluate",
    "run_evaluation",
    default=True,
    show_default=True,
    help="Score the exported file on the test split and record the metrics in the card.",
)
@click.option(
    "--dtype",
    type=click.Choice(["float32", "float64"]),
    default="float32",
    show_default=True,
    help="Precision of the graph (float64 keeps ONNX within 1e-4 ft of torch for outputs of hundreds of feet).",
)
@click.option(
    "--exporter",
    type=click.Choice(["torchscript", "dynamo"]),
    default="torchscript",
    show_default=True,
    help="torch's ONNX exporter: torchscript (legacy, fast) or dynamo (torch.export; needs onnxscript, 7-80x slower to export).",
)
@samples_option
@seed_option
@json_option
@dataset_options
@expected_errors
def export(
    checkpoint, predictor_name, predictor_options, horizon, out, run_evaluation, dtype, exporter, num_samples, seed, as_json, data
) -> None:
    """Export to ONNX (noise as an explicit input, dynamic batch, vehicle and sample axes), check the
    graph with onnx's checker, and write the model card the runtime verifies."""
    if (checkpoint is None) == (predictor_name is None):
        raise click.UsageError("give exactly one of --checkpoint RUN or --predictor NAME")
    if checkpoint is None and horizon is None:
        raise click.UsageError("--horizon is needed with --predictor")
    api.check_writable(out, "--out")
    card = api.export_model(
        out,
        checkpoint,
        predictor_name,
        horizon,
        data,
        dtype,
        run_evaluation,
        num_samples,
        seed,
        command_line(),
        predictor_options,
        exporter,
    )
    candidates = f", its candidate-plans graph {Path(out).parent / card['candidates']['file']}" if "candidates" in card else ""
    click.echo(f"followme: wrote {out}{candidates} and its card {api.card_path(out)}", err=True)
    if as_json:
        echo_json(card)
