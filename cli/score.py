"""``followme score``: score saved predictions from any source with the registered metrics (``followme_core.api.score``)."""

from __future__ import annotations

from pathlib import Path

import click

from followme_core import api

from .options import echo_json, expected_errors, format_table, json_option, metric_rows, split_names, warn


@click.command("score")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--metrics", "metric_names", default=None, help="Comma-separated metrics; default every registered metric.")
@click.option("--unit", "length_unit", default=None, help="Length unit of the positions (m for ETH/UCY); default the file's, else ft.")
@json_option
@expected_errors
def score(file: Path, metric_names: str | None, length_unit: str | None, as_json: bool) -> None:
    """Score predictions saved in FILE.npz: `gt` [B, T, 2] and `samples` [B, K, T, 2], feet unless --unit.

    This is the format `followme eval --save-samples` writes. Metrics that need the batch context
    (e.g. the lead's future) read the context arrays that command saves beside them (obs, classes,
    mask, lead_future, lead_plan_*, frame_rate, length_unit); a file without the ones a metric
    needs is refused in one line. Other arrays in FILE are ignored.
    """
    report = api.score(file, split_names(metric_names), length_unit, warn=warn)
    if as_json:
        echo_json(report)
        return
    click.echo(f"{file}: {report['n_windows']} windows, K={report['num_samples']} samples, {report['pred_len']} future steps")
    click.echo(format_table(["metric", "value", "unit", "notes"], metric_rows(report["metrics"], report["units"])))
