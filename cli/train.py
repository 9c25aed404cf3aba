"""``followme train``: fit a predictor on the train split, selecting on val."""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

import click

from followme_core.api import default_threads, read_run, train_in_workers, train_predictor
from followme_core.interfaces import TrainConfig
from followme_core.paths import check_writable

from .options import dataset_kwargs, dataset_options, echo_json, expected_errors, open_dataset_from_options, parse_predictor_options, predictor_option_values


@click.command()
@click.option("--predictor", "predictor_name", required=True, help="Registered trainable predictor.")
@click.option("--horizon", default="3s", show_default=True, help="Prediction horizon, e.g. 3s, 5s, 8s.")
@click.option("--trainer", "trainer_name", default=None, help="Registered trainer; default the predictor's own.")
@click.option("--recipe", default=None, help="Named training recipe, where the trainer has several.")
@click.option("--epochs", type=click.IntRange(min=1), default=None, help="Epochs, for iterative trainers.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed: the same seed gives the same model.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None, help="Run folder; default runs/PREDICTOR-HORIZON.")
@click.option("--resume", is_flag=True, help="Continue the run in --out where it stopped.")
@click.option("--nproc", type=click.IntRange(min=1), default=1, show_default=True,
              help="Data-parallel workers on this machine (DDP over gloo); under torchrun, leave it at 1.")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="torch threads per worker; default half this machine's cores, shared among the workers.")
@predictor_option_values
@click.option("--json", "as_json", is_flag=True, help="Print the trainer's summary as JSON.")
@dataset_options
@expected_errors
def train(predictor_name, horizon, trainer_name, recipe, epochs, seed, out_dir, resume, nproc, threads, option_values, as_json, **data_options) -> None:
    """Train a predictor and save it to a run folder that `followme eval --checkpoint` reads.

    With --nproc N, or under `torchrun ... -m followme_cli train ...`, the windows are shared among
    data-parallel workers; only rank 0 writes the run folder.
    """
    from followme_core.train import distributed

    out = check_writable(Path(out_dir) if out_dir else Path("runs") / f"{predictor_name}-{horizon}", "--out", is_dir=True)
    threads = threads or default_threads(nproc if nproc > 1 else int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
    config = TrainConfig(out_dir=out, horizon=horizon, seed=seed, epochs=epochs, resume=resume, recipe=recipe, threads=threads)
    command = shlex.join(["followme", *sys.argv[1:]])
    predictor_settings = parse_predictor_options(option_values, predictor_name)
    if nproc > 1:
        options = dataset_kwargs(**data_options)
        train_in_workers(nproc, predictor_name, options.pop("name"), options, config, trainer_name, command, predictor_settings)
    elif distributed.launched_by_torchrun():
        distributed.init_process_group()
        try:
            train_predictor(predictor_name, open_dataset_from_options(**data_options), config, trainer_name, command, predictor_settings)
        finally:
            distributed.destroy_process_group()
        if os.environ["RANK"] != "0":
            return
    else:
        train_predictor(predictor_name, open_dataset_from_options(**data_options), config, trainer_name, command, predictor_settings)
    run = read_run(out)
    click.echo(f"followme: saved {predictor_name} to {out}", err=True)
    if as_json:
        echo_json({"out": str(out), "trainer": run["trainer"], "summary": run["summary"]})
    else:
        for key, value in run["summary"].items():
            click.echo(f"{key}: {value}")
