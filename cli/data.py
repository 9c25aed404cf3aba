"""``followme data``: inspect and fetch data sets."""

from __future__ import annotations

from pathlib import Path

import click

from followme_core import api
from followme_plugins.datasets.followme import download as dl
from followme_core.errors import FollowMeError

from .options import POSITIVE, dataset_options, echo_json, expected_errors, folder_option, format_table, json_option, open_data


@click.group()
def data() -> None:
    """Inspect and fetch data sets."""


@data.command("info")
@json_option
@dataset_options
@expected_errors
def info(as_json: bool, data: dict) -> None:
    """Files, minutes and windows (with what each filter removed) per split and horizon."""
    report = open_data(data).info()
    if as_json:
        echo_json(report)
        return
    click.echo(f"{report['dataset']} in {report['root']} ({report['window_mode']} windows)")
    if "split_by" in report:
        shares = "" if report["split_by"] == "folder" else " (train/val/test " + "/".join(f"{f:g}" for f in report["fractions"]) + ")"
        click.echo(f"split by {report['split_by']}{shares}; {report['unit']}, {report['frame_rate']:g} Hz")
    rows = []
    for split, facts in report["splits"].items():
        for horizon, counts in facts["windows"].items():
            removed = ", ".join(f"{n} by {name}" for name, n in counts["removed"].items()) or "none"
            rows.append([split, facts["files"], facts["minutes"], horizon, counts["candidates"], removed, counts["kept"]])
    click.echo(format_table(["split", "files", "minutes", "horizon", "candidates", "removed", "windows"], rows))
    for facts in report["splits"].values():
        for counts in facts["windows"].values():
            if "error" in counts:
                click.echo(f"followme: {counts['error']}", err=True)


@data.command("import")
@click.option(
    "--format",
    "source_format",
    type=click.Choice(["ngsim", "highd", "tracks"]),
    required=True,
    help="ngsim: trajectory CSV; highd: NN_tracks.csv + NN_recordingMeta.csv; tracks: track tables to check, convert, resample.",
)
@click.argument("src", type=click.Path(exists=True, path_type=Path))
@folder_option("--out", required=True, metavar="DIR", help="New folder for the track tables; written only once the whole import succeeded.")
@click.option("--frame-rate", type=POSITIVE, default=None, help="Resample every track to this many frames per second.")
@click.option("--unit", type=click.Choice(["ft", "m"]), default=None, help="Convert positions to this unit (default: keep the source's).")
@click.option(
    "--missing-leads",
    type=click.Choice(["drop", "error"]),
    default="drop",
    show_default=True,
    help="A lead id that is no vehicle of its recording (an excerpt's edge): drop it from those rows (counted), or refuse the file.",
)
@json_option
@expected_errors
def import_(
    source_format: str, src: Path, out: Path, frame_rate: float | None, unit: str | None, missing_leads: str, as_json: bool
) -> None:
    """Import NGSIM, highD or track tables from SRC (a file or folder) into the track format (docs/tracks.md)."""

    def progress(recording) -> None:
        rate = recording.rows_read / recording.seconds if recording.seconds else float("nan")
        click.echo(
            f"{recording.name}: {recording.rows_read} rows read, {recording.rows_written} written, {recording.tracks} tracks "
            f"({rate:,.0f} rows/s)",
            err=True,
        )

    report = api.import_tracks(source_format, src, out, frame_rate, unit, progress=progress, missing_leads=missing_leads)
    if report["thousands_separators"]:
        click.echo(f'followme: read {report["thousands_separators"]} numbers written with thousands separators ("1,309")', err=True)
    if report["leads_dropped"]:
        click.echo(
            f"followme: {report['leads_dropped']} rows name a lead that is no vehicle of their recording; written without a lead "
            "(--missing-leads error refuses them)",
            err=True,
        )
    if report["split_by"]:
        click.echo(
            f"followme: {len(report['recordings'])} recording(s) are too few to split by recording; "
            f"wrote split_by={report['split_by']} into {out}/followme-tracks.json",
            err=True,
        )
    if as_json:
        echo_json(report)
        return
    rows = [[r["name"], r["tracks"], r["rows_read"], r["rows_written"], r["leads_dropped"]] for r in report["recordings"]]
    click.echo(format_table(["recording", "tracks", "rows read", "rows written", "leads dropped"], rows))
    click.echo(
        f"{report['rows_read']} rows at {report['rows_per_second']} rows/s into {out} ({report['unit']}, {report['frame_rate']:g} Hz); "
        f"use it with --dataset tracks --data {out}"
    )


@data.command("download")
@folder_option(
    "--to",
    "dest",
    metavar="DIR",
    help="Destination folder; files land in DIR/processed/<split>/. Default: the user data folder, where followme looks.",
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
