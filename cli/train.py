"""``followme train``: fit a predictor on the train split, selecting on val (``followme_core.api.train``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from followme_core import TrainConfig, api

from .options import (
    command_line,
    dataset_options,
    echo_json,
    expected_errors,
    horizon_option,
    json_option,
    predictor_by_name,
    seed_option,
    summary_lines,
)


@click.command()
@predictor_by_name(required=True, help="Registered trainable predictor.")
@horizon_option()
@click.option("--trainer", "trainer_name", default=None, help="Registered trainer; default the predictor's own.")
@click.option("--recipe", default=None, help="Named training recipe, where the trainer has several.")
@click.option("--epochs", type=click.IntRange(min=1), default=None, help="Epochs, for iterative trainers.")
@seed_option
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None, help="Run folder; default runs/PREDICTOR-HORIZON.")
@click.option("--resume", is_flag=True, help="Continue the run in --out where it stopped.")
@click.option(
    "--nproc",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Data-parallel workers on this machine (DDP over gloo); under torchrun, leave it at 1.",
)
@click.option(
    "--threads",
    type=click.IntRange(min=1),
    default=None,
    help="torch threads per worker; default half this machine's cores, shared among the workers.",
)
@json_option
@dataset_options
@expected_errors
def train(
    predictor_name, predictor_options, horizon, trainer_name, recipe, epochs, seed, out_dir, resume, nproc, threads, as_json, data
) -> None:
    """Train a predictor and save it to a run folder that `followme eval --checkpoint` reads.

    With --nproc N, or under `torchrun ... -m followme_cli train ...`, the windows are shared among
    data-parallel workers; only rank 0 writes the run folder.
    """
    out = api.check_writable(Path(out_dir) if out_dir else Path("runs") / f"{predictor_name}-{horizon}", "--out", is_dir=True)
    threads = threads or api.default_threads(nproc if nproc > 1 else None)
    config = TrainConfig(out_dir=out, horizon=horizon, seed=seed, epochs=epochs, resume=resume, recipe=recipe, threads=threads)
    options = dict(data)
    run = api.train(predictor_name, config, options.pop("name"), options, trainer_name, command_line(), predictor_options, nproc)
    if run is None:  # a torchrun worker other than rank 0
        return
    click.echo(f"followme: saved {predictor_name} to {out}", err=True)
    if as_json:
        echo_json({"out": str(out), "trainer": run["trainer"], "summary": run["summary"]})
    else:
        click.echo("\n".join(summary_lines(without_tried(run["summary"]))))


def without_tried(value: Any) -> Any:
    """``value`` with every ``tried`` list of a calibration dropped (hundreds of grid rows; ``--json`` keeps them)."""
    if isinstance(value, dict):
        return {k: without_tried(v) for k, v in value.items() if k != "tried"}
    return value
