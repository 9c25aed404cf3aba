"""``followme import-checkpoint``: a checkpoint of another code base (e.g. the paper's own) as a followme run folder."""

from __future__ import annotations

import shlex
import sys

import click

from followme_core.api import import_checkpoint

from .options import dataset_options, echo_json, expected_errors, horizon_option, json_option, open_dataset_from_options


@click.command("import-checkpoint")
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--from", "source", required=True, help="Its format, e.g. followme-paper (the paper's published .npz state dicts).")
@horizon_option(default=None, help="The horizon it predicts, e.g. 3s, 5s, 8s (required).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True, help="The run folder to write.")
@json_option
@dataset_options
@expected_errors
def import_command(file, source, horizon, out_dir, as_json, **data_options) -> None:
    """Convert FILE into a run folder that `followme eval --checkpoint` and `followme export` read.

    Every tensor of FILE must map to one parameter of the predictor's network with its shape;
    nothing is unpickled.
    """
    if horizon is None:
        raise click.UsageError("--horizon is needed: the horizon the checkpoint predicts")
    run = import_checkpoint(source, file, open_dataset_from_options(**data_options), horizon, out_dir,
                            shlex.join(["followme", *sys.argv[1:]]))
    click.echo(f"followme: imported {file} as {run['predictor']} into {out_dir}", err=True)
    if as_json:
        echo_json(run)
    else:
        for key, value in run["summary"].items():
            click.echo(f"{key}: {value}")
