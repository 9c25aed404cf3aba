"""``followme import-checkpoint``: a checkpoint of another code base (e.g. the paper's own) as a followme run folder."""

from __future__ import annotations

import click

from followme_core.api import import_checkpoint

from .options import command_line, dataset_options, echo_json, expected_errors, horizon_option, json_option, open_data


@click.command("import-checkpoint")
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--from", "source", required=True, help="Its format, e.g. followme-paper (the paper's published .npz state dicts).")
@horizon_option(None, "The horizon it predicts, e.g. 3s, 5s, 8s.", required=True)
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True, help="The run folder to write.")
@json_option
@dataset_options
@expected_errors
def import_command(file, source, horizon, out_dir, as_json, data) -> None:
    """Convert FILE into a run folder that `followme eval --checkpoint` and `followme export` read.

    Every tensor of FILE must map to one parameter of the predictor's network with its shape;
    nothing is unpickled.
    """
    run = import_checkpoint(source, file, open_data(data), horizon, out_dir, command_line())
    click.echo(f"followme: imported {file} as {run['predictor']} into {out_dir}", err=True)
    if as_json:
        echo_json(run)
    else:
        for key, value in run["summary"].items():
            click.echo(f"{key}: {value}")
