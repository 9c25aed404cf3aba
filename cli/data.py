"""``followme data``: inspect and fetch data sets."""

from __future__ import annotations

from pathlib import Path

import click

from followme_core.data import download as dl
from followme_core.errors import FollowMeError

from .options import dataset_options, echo_json, expected_errors, format_table, open_dataset_from_options


@click.group()
def data() -> None:
    """Inspect and fetch data sets."""


@data.command("info")
@click.option("--json", "as_json", is_flag=True, help="One JSON object instead of a table.")
@dataset_options
@expected_errors
def info(as_json: bool, **data_options) -> None:
    """Files, minutes and windows (with what each filter removed) per split and horizon."""
    report = open_dataset_from_options(**data_options).info()
    if as_json:
        echo_json(report)
        return
    click.echo(f"{report['dataset']} in {report['root']} ({report['window_mode']} windows)")
    rows = []
    for split, facts in report["splits"].items():
        for horizon, counts in facts["windows"].items():
            removed = ", ".join(f"{n} by {name}" for name, n in counts["removed"].items()) or "none"
            rows.append([split, facts["files"], facts["minutes"], horizon, counts["candidates"], removed, counts["kept"]])
    click.echo(format_table(["split", "files", "minutes", "horizon", "candidates", "removed", "windows"], rows))


@data.command("download")
@click.option(
    "--to",
    "dest",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Destination folder; files land in DIR/processed/<split>/. Default: the user data folder, where followme looks.",
    metavar="DIR",
)
@click.option(
    "--base-url",
    default=None,
    metavar="URL",
    help=f"Folder URL holding <split>/<file> (default: ${dl.BASE_URL_ENV}, else {dl.DEFAULT_BASE_URL}).",
)
@click.option("--split", "splits", multiple=True, type=click.Choice(dl.SPLITS), help="Fetch only this split (repeatable).")
@click.option("--retries", default=3, show_default=True, type=click.IntRange(min=0), help="Retries per file after a dropped connection.")
def download(dest: Path | None, base_url: str | None, splits: tuple[str, ...], retries: int) -> None:
    """Fetch the FollowMe recordings, verified against the shipped SHA-256 list.

    Resumes partial downloads and skips files already present and intact; progress on stderr,
    a summary on stdout.
    """
    target = dest if dest is not None else dl.default_destination()
    url = dl.resolve_base_url(base_url)
    click.echo(f"Fetching FollowMe recordings from {url} into {target}", err=True)
    try:
        report = dl.download_followme(target, url, _print_progress, splits=splits or None, retries=retries)
    except FollowMeError as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(
        f"{len(report.downloaded)} downloaded ({_megabytes(report.bytes_fetched)}), "
        f"{len(report.present)} already present; recordings in {report.processed_dir}"
    )
    if dest is not None:
        click.echo(f"Use them with --data {report.dest} or FOLLOWME_DATA={report.dest}")


def _print_progress(event: dl.FileEvent) -> None:
    width = len(str(event.count))
    where = f"[{event.index:>{width}}/{event.count}] {event.entry.split}/{event.entry.name}"
    if event.status == "present":
        click.echo(f"{where}: already present", err=True)
    elif event.status == "downloaded":
        click.echo(f"{where}: downloaded {_megabytes(event.nbytes)}", err=True)
    else:
        click.echo(f"{where}: {event.message}", err=True)


def _megabytes(nbytes: int) -> str:
    return f"{nbytes / 1e6:.1f} MB"
