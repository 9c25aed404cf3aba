"""Fetch the FollowMe recordings from upstream, verified against the SHA-256 list shipped here.

Every file goes to ``<dest>/processed/<split>/<name>.part`` first, resumes from there with an
HTTP Range request after a dropped connection (or on the next run), and is renamed to its final
name only once its SHA-256 matches the shipped list; so a file under its final name is always
complete. Standard library only, so the base install can fetch data.
"""

from __future__ import annotations

import http.client
import os
import re
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

from followme_core.errors import DataError
from followme_core.paths import file_sha256, user_data_dir

DEFAULT_BASE_URL = "https://raw.githubusercontent.com/abduallahmohamed/FollowMe/main/processed/"
BASE_URL_ENV = "FOLLOWME_DOWNLOAD_URL"
MANIFEST_RESOURCE = "followme_data.sha256"
SPLITS = ("train", "val", "test")
CHUNK_BYTES = 1 << 16
USER_AGENT = "followme-data-download"

_MANIFEST_LINE = re.compile(r"^([0-9a-f]{64}) [ *](processed/([^/]+)/([^/]+))$")


class DownloadError(DataError):
    """A file could not be fetched: HTTP error, connection dropped too often, or not writable."""


class ChecksumError(DownloadError):
    """A fetched file's SHA-256 differs from the shipped list."""


class _Retryable(Exception):
    """A transient failure (dropped connection, 5xx): try again, resuming from the partial file."""

    def __init__(self, message: str, received: int = 0) -> None:
        super().__init__(message)
        self.received = received


@dataclass(frozen=True)
class ManifestEntry:
    """One line of the SHA-256 list: ``sha256`` (64 hex digits) and ``path`` = ``processed/<split>/<name>``."""

    sha256: str
    path: str
    split: str
    name: str


Status = Literal["present", "downloaded", "retrying"]


@dataclass(frozen=True)
class FileEvent:
    """Progress for one file: ``index`` counts from 1 to ``count``; ``nbytes`` fetched so far for it."""

    index: int
    count: int
    entry: ManifestEntry
    status: Status
    nbytes: int
    message: str = ""


ProgressCallback = Callable[[FileEvent], None]


@dataclass
class DownloadReport:
    """What a download did. ``bytes_fetched`` counts bytes received over the network."""

    dest: Path
    downloaded: list[ManifestEntry] = field(default_factory=list)
    present: list[ManifestEntry] = field(default_factory=list)
    bytes_fetched: int = 0

    @property
    def processed_dir(self) -> Path:
        return self.dest / "processed"


def default_destination() -> Path:
    """The user data folder where the ``followme`` dataset looks last: ``user_data_dir()/followme``."""
    return user_data_dir() / "followme"


def resolve_base_url(explicit: str | None = None) -> str:
    """``explicit``, else ``$FOLLOWME_DOWNLOAD_URL``, else the upstream ``processed/`` folder; ends with ``/``."""
    url = explicit or os.environ.get(BASE_URL_ENV) or DEFAULT_BASE_URL
    return url if url.endswith("/") else url + "/"


def read_manifest(path: Path | None = None) -> list[ManifestEntry]:
    """Parse a ``sha256sum``-style list (``<sha256>  processed/<split>/<name>``); default: the shipped one."""
    if path is None:
        source = f"followme_plugins/datasets/followme/{MANIFEST_RESOURCE}"
        text = resources.files("followme_plugins.datasets.followme").joinpath(MANIFEST_RESOURCE).read_text(encoding="utf-8")
    else:
        source = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise DataError(f"{source}: cannot read the SHA-256 list: {exc.strerror or exc}") from exc
    entries = [_parse_manifest_line(line, source, number) for number, line in enumerate(text.splitlines(), 1) if line.strip()]
    if not entries:
        raise DataError(f"{source}: the SHA-256 list is empty")
    return entries


def _parse_manifest_line(line: str, source: str, number: int) -> ManifestEntry:
    match = _MANIFEST_LINE.match(line.strip())
    # The name check keeps a hostile list from writing outside <dest>/processed.
    if match is None or match.group(3) in (".", "..") or match.group(4) in (".", ".."):
        raise DataError(f"{source}:{number}: expected '<sha256>  processed/<split>/<file>', got {line.strip()[:80]!r}")
    digest, rel, split, name = match.groups()
    return ManifestEntry(sha256=digest, path=rel, split=split, name=name)


def select_entries(
    entries: Sequence[ManifestEntry], splits: Iterable[str] | None = None, only: Iterable[str] | None = None
) -> list[ManifestEntry]:
    """Entries in the given ``splits`` and, if ``only`` is given, with those names (``name`` or ``split/name``)."""
    chosen = list(entries)
    if splits is not None:
        wanted_splits = set(splits)
        unknown = wanted_splits - {entry.split for entry in entries}
        if unknown:
            raise DataError(f"split {', '.join(sorted(unknown))} is not in the SHA-256 list")
        chosen = [entry for entry in chosen if entry.split in wanted_splits]
    if only is not None:
        wanted = set(only)
        known = {entry.name for entry in entries} | {f"{entry.split}/{entry.name}" for entry in entries}
        missing = wanted - known
        if missing:
            raise DataError(f"{', '.join(sorted(missing))}: not in the SHA-256 list")
        chosen = [entry for entry in chosen if entry.name in wanted or f"{entry.split}/{entry.name}" in wanted]
    return chosen


def download_followme(
    dest: Path | None = None,
    base_url: str | None = None,
    progress: ProgressCallback | None = None,
    *,
    manifest: Path | None = None,
    splits: Iterable[str] | None = None,
    only: Iterable[str] | None = None,
    retries: int = 3,
    retry_delay: float = 1.0,
    timeout: float = 30.0,
) -> DownloadReport:
    """Fetch the listed recordings to ``dest/processed/<split>/<name>``, skipping those already verified.

    Args:
        dest: destination folder (default: ``default_destination()``).
        base_url: folder URL holding ``<split>/<name>`` (default: ``resolve_base_url()``).
        progress: called once per file, and before each retry.
        manifest: a SHA-256 list to use instead of the shipped one.
        splits, only: fetch a subset (see ``select_entries``).
        retries: retries per file after a dropped connection or a server error.
        retry_delay: seconds before the first retry; doubles each time.
        timeout: seconds a connect or a read may stall.

    Raises:
        ChecksumError: a file's SHA-256 does not match (its partial download is removed).
        DownloadError: HTTP error, too many dropped connections, or the destination is not writable.
    """
    dest = Path(dest) if dest is not None else default_destination()
    url_root = resolve_base_url(base_url)
    entries = select_entries(read_manifest(manifest), splits, only)
    report = DownloadReport(dest=dest)
    for index, entry in enumerate(entries, 1):

        def notify(status: Status, nbytes: int, message: str = "", entry: ManifestEntry = entry, index: int = index) -> None:
            if progress is not None:
                progress(FileEvent(index, len(entries), entry, status, nbytes, message))

        target = dest / entry.path
        if target.is_file() and file_sha256(target) == entry.sha256:
            report.present.append(entry)
            notify("present", 0)
            continue
        fetched = _fetch_verified(entry, url_root + _url_path(entry), target, _Retry(retries, retry_delay), timeout, notify)
        report.downloaded.append(entry)
        report.bytes_fetched += fetched
        notify("downloaded", fetched)
    return report


@dataclass(frozen=True)
class _Retry:
    """At most ``count`` retries per file, waiting ``delay`` seconds, doubled after each."""

    count: int
    delay: float


def _url_path(entry: ManifestEntry) -> str:
    return f"{urllib.parse.quote(entry.split)}/{urllib.parse.quote(entry.name)}"


def _fetch_verified(
    entry: ManifestEntry, url: str, target: Path, retry: _Retry, timeout: float, notify: Callable[[Status, int, str], None]
) -> int:
    """Fetch ``url`` into ``target.part`` (resuming), verify it, rename it to ``target``; returns bytes received."""
    part = target.with_name(target.name + ".part")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DownloadError(f"{target.parent}: cannot create the folder: {exc.strerror or exc}") from exc
    received = 0
    # A .part that already verifies (a run stopped just before the rename) needs no request.
    if not (part.is_file() and file_sha256(part) == entry.sha256):
        received = _fetch_with_retries(entry, url, part, retry, timeout, notify)
        actual = file_sha256(part)
        if actual != entry.sha256:
            part.unlink(missing_ok=True)
            raise ChecksumError(
                f"{entry.path}: SHA-256 mismatch, expected {entry.sha256[:16]}..., got {actual[:16]}... "
                f"(corrupt download from {url}; removed the partial file)"
            )
    os.replace(part, target)
    return received


def _fetch_with_retries(
    entry: ManifestEntry, url: str, part: Path, retry: _Retry, timeout: float, notify: Callable[[Status, int, str], None]
) -> int:
    """Request until the body arrives whole, resuming each time from what ``part`` holds; returns bytes received."""
    received = 0
    retries_done = 0
    while True:
        try:
            return received + _fetch_into(url, part, entry, timeout)
        except _Retryable as exc:
            received += exc.received
            if retries_done >= retry.count:
                resume = f"; run again to resume from {part.name}" if part.is_file() and part.stat().st_size else ""
                raise DownloadError(f"{entry.path}: {exc} (gave up after {retries_done + 1} tries{resume})") from exc
            time.sleep(retry.delay * 2**retries_done)
            retries_done += 1
            notify("retrying", received, f"{exc}; retry {retries_done}/{retry.count}")


def _fetch_into(url: str, part: Path, entry: ManifestEntry, timeout: float) -> int:
    """One request: append to ``part`` from its current size, or rewrite it if the server ignores Range.

    Returns the bytes received. Raises _Retryable for transient failures, DownloadError otherwise.
    """
    offset = part.stat().st_size if part.is_file() else 0
    request = urllib.request.Request(url, headers={"User-Agent": USER_AGENT})
    if offset:
        request.add_header("Range", f"bytes={offset}-")
    counter = _Counter()
    try:
        with urllib.request.urlopen(request, timeout=timeout) as response:
            start = _response_start(response, offset)
            expected = response.headers.get("Content-Length")
            _copy_body(response, part, start, counter)
    except urllib.error.HTTPError as exc:
        if exc.code == 416:
            # The partial file is no prefix the server recognises (e.g. longer than the file): start from zero.
            part.unlink(missing_ok=True)
            raise _Retryable("server refused to resume (HTTP 416)", counter.n) from exc
        if exc.code >= 500 or exc.code == 429:
            raise _Retryable(f"HTTP {exc.code} {exc.reason}", counter.n) from exc
        raise DownloadError(f"{entry.path}: HTTP {exc.code} {exc.reason} from {url}") from exc
    except (urllib.error.URLError, http.client.HTTPException, OSError) as exc:
        reason = exc.reason if isinstance(exc, urllib.error.URLError) else exc
        raise _Retryable(f"connection failed ({type(reason).__name__}: {reason})", counter.n) from exc
    if expected is not None and expected.isdigit() and counter.n < int(expected):
        # http.client returns a short body silently when the server closes early.
        raise _Retryable(f"connection dropped after {counter.n} of {expected} bytes", counter.n)
    return counter.n


@dataclass
class _Counter:
    """Bytes received so far in one request, readable after a failure cut it short."""

    n: int = 0


def _response_start(response: http.client.HTTPResponse, offset: int) -> int:
    """The byte offset the body starts at: ``offset`` for a matching 206, else 0 (a full body)."""
    if response.status != 206:
        return 0
    content_range = response.headers.get("Content-Range", "")
    match = re.match(r"bytes (\d+)-", content_range)
    if match is None or int(match.group(1)) != offset:
        raise _Retryable(f"server resumed at the wrong offset ({content_range!r}, wanted {offset})")
    return offset


def _copy_body(response: http.client.HTTPResponse, part: Path, start: int, counter: _Counter) -> None:
    """Write the body into ``part`` from byte ``start``, dropping what followed; counts bytes in ``counter``.

    Network errors propagate; a failed write is a DownloadError naming the file.
    """
    try:
        handle = open(part, "r+b" if start else "wb")
    except OSError as exc:
        raise DownloadError(f"{part}: cannot write: {exc.strerror or exc}") from exc
    with handle:
        handle.truncate(start)
        handle.seek(start)
        while chunk := response.read(CHUNK_BYTES):
            try:
                handle.write(chunk)
            except OSError as exc:
                raise DownloadError(f"{part}: cannot write: {exc.strerror or exc}") from exc
            counter.n += len(chunk)
        handle.flush()
        os.fsync(handle.fileno())
