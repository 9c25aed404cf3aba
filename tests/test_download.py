"""``followme data download`` against a local HTTP server on 127.0.0.1; nothing reaches the internet."""

from __future__ import annotations

import hashlib
import http.server
import re
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from click.testing import CliRunner

import followme_core.paths
from followme_cli.data import data as data_group
from followme_plugins.datasets.followme import download as dl
from followme_core.errors import DataError
from followme_core.paths import file_sha256
from tests.helpers import SHARED_DATA

SHARED = SHARED_DATA / "followme"
# Two of the smallest real recordings (val split, about 0.2 MB each) keep the tests fast.
SMALL = ("PID16_NSF_CPS_NO40_RL_20210520194625.daq.csv.npy", "PID17_NSF_CPS_NO40_LR_20210521151914.daq.csv.npy")

needs_shared = pytest.mark.skipif(
    not all((SHARED / "processed").glob(f"*/{name}") for name in SMALL),
    reason=f"the FollowMe recordings are not in {SHARED}",
)


@dataclass
class Behaviour:
    """How the test server misbehaves. ``drops[name]`` = (bytes sent before closing, times to do it)."""

    corrupt: set[str] = field(default_factory=set)
    drops: dict[str, list[int]] = field(default_factory=dict)
    ignore_range: bool = False
    requests: list[tuple[str, str | None]] = field(default_factory=list)


class _Handler(http.server.BaseHTTPRequestHandler):
    server: _Server

    def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
        behaviour = self.server.behaviour
        range_header = self.headers.get("Range")
        behaviour.requests.append((self.path, range_header))
        path = (self.server.root / self.path.lstrip("/")).resolve()
        if not path.is_relative_to(self.server.root) or not path.is_file():
            self.send_error(404)
            return
        body = path.read_bytes()
        if path.name in behaviour.corrupt:
            body = bytes(b ^ 0xFF for b in body[:64]) + body[64:]
        start = 0
        match = re.fullmatch(r"bytes=(\d+)-", range_header or "")
        if match and not behaviour.ignore_range:
            start = int(match.group(1))
            if start >= len(body):
                self.send_error(416)
                return
            self.send_response(206)
            self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
        else:
            self.send_response(200)
        self.send_header("Content-Length", str(len(body) - start))
        self.end_headers()
        drop = behaviour.drops.get(path.name)
        if drop and drop[1] > 0:
            drop[1] -= 1
            self.wfile.write(body[start : start + drop[0]])
            self.close_connection = True
            return
        self.wfile.write(body[start:])

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 (http.server's signature)
        pass


class _Server(http.server.ThreadingHTTPServer):
    def __init__(self, root: Path) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        self.root = root.resolve()
        self.behaviour = Behaviour()

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/processed/"


def _serve(root: Path) -> Iterator[_Server]:
    server = _Server(root)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()
        thread.join()


@pytest.fixture
def shared_server() -> Iterator[_Server]:
    """Serves the read-only shared copy of the recordings."""
    if not SHARED.is_dir():
        pytest.skip(f"the FollowMe recordings are not in {SHARED}")
    yield from _serve(SHARED)


@pytest.fixture
def fake_upstream(tmp_path: Path) -> tuple[Path, Path]:
    """(served root, manifest) of three small fake files over all three splits."""
    root = tmp_path / "upstream"
    lines = []
    for split, name, size in (("train", "a.daq.csv.npy", 5000), ("val", "b.daq.csv.npy", 300), ("test", "c.daq.csv.npy", 70000)):
        path = root / "processed" / split / name
        path.parent.mkdir(parents=True)
        payload = hashlib.sha256(name.encode()).digest() * (size // 32 + 1)
        path.write_bytes(payload[:size])
        lines.append(f"{hashlib.sha256(payload[:size]).hexdigest()}  processed/{split}/{name}")
    manifest = tmp_path / "fake.sha256"
    manifest.write_text("\n".join(lines) + "\n")
    return root, manifest


@pytest.fixture
def fake_server(fake_upstream: tuple[Path, Path]) -> Iterator[_Server]:
    yield from _serve(fake_upstream[0])


def _fetch(server: _Server, dest: Path, **kwargs: object) -> dl.DownloadReport:
    kwargs.setdefault("only", SMALL)
    return dl.download_followme(dest, server.base_url, retry_delay=0, timeout=5, **kwargs)  # type: ignore[arg-type]


def _entry(name: str) -> dl.ManifestEntry:
    return next(entry for entry in dl.read_manifest() if entry.name == name)


def _leftovers(dest: Path) -> list[Path]:
    return sorted(dest.rglob("*.part"))


def test_shipped_manifest_lists_every_split() -> None:
    entries = dl.read_manifest()
    counts = {split: sum(entry.split == split for entry in entries) for split in dl.SPLITS}
    assert counts == {"train": 26, "val": 9, "test": 15}
    assert all(entry.path == f"processed/{entry.split}/{entry.name}" for entry in entries)


@pytest.mark.parametrize(
    "line",
    ["not a hash  processed/test/x.npy", f"{'0' * 64}  elsewhere/test/x.npy", f"{'0' * 64}  processed/../x.npy"],
)
def test_malformed_manifest_names_file_and_line(tmp_path: Path, line: str) -> None:
    manifest = tmp_path / "bad.sha256"
    manifest.write_text(f"{'0' * 64}  processed/test/ok.npy\n{line}\n")
    with pytest.raises(DataError, match=r"bad\.sha256:2: expected"):
        dl.read_manifest(manifest)


def test_unknown_subset_is_an_error() -> None:
    with pytest.raises(DataError, match="nope.npy: not in the SHA-256 list"):
        dl.select_entries(dl.read_manifest(), only=["nope.npy"])


def test_base_url_from_option_env_or_default(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(dl.BASE_URL_ENV, raising=False)
    assert dl.resolve_base_url() == dl.DEFAULT_BASE_URL
    monkeypatch.setenv(dl.BASE_URL_ENV, "http://mirror/processed")
    assert dl.resolve_base_url() == "http://mirror/processed/"
    assert dl.resolve_base_url("http://other/") == "http://other/"


def test_default_destination_is_where_the_dataset_looks(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    candidates = dict(followme_core.paths.data_candidates("followme"))
    assert dl.default_destination() == candidates["user data folder"]


@needs_shared
def test_download_verifies_and_then_skips(shared_server: _Server, tmp_path: Path) -> None:
    events: list[dl.FileEvent] = []
    report = _fetch(shared_server, tmp_path, progress=events.append)
    assert [entry.name for entry in report.downloaded] == sorted(SMALL)
    for name in SMALL:
        entry = _entry(name)
        assert file_sha256(tmp_path / entry.path) == entry.sha256
    assert report.bytes_fetched == sum((tmp_path / _entry(name).path).stat().st_size for name in SMALL)
    assert [(e.index, e.count, e.status) for e in events] == [(1, 2, "downloaded"), (2, 2, "downloaded")]
    assert _leftovers(tmp_path) == []

    shared_server.behaviour.requests.clear()
    again = _fetch(shared_server, tmp_path)
    assert (len(again.present), len(again.downloaded), again.bytes_fetched) == (2, 0, 0)
    assert shared_server.behaviour.requests == []


@needs_shared
def test_corrupt_file_is_a_one_line_error_and_leaves_nothing(shared_server: _Server, tmp_path: Path) -> None:
    shared_server.behaviour.corrupt.add(SMALL[1])
    with pytest.raises(dl.ChecksumError) as caught:
        _fetch(shared_server, tmp_path)
    message = str(caught.value)
    assert "\n" not in message and f"{_entry(SMALL[1]).path}: SHA-256 mismatch" in message
    assert not (tmp_path / _entry(SMALL[1]).path).exists()
    assert _leftovers(tmp_path) == []
    assert (tmp_path / _entry(SMALL[0]).path).is_file()


@needs_shared
def test_dropped_connection_resumes_with_range(shared_server: _Server, tmp_path: Path) -> None:
    shared_server.behaviour.drops[SMALL[0]] = [50_000, 2]
    events: list[dl.FileEvent] = []
    report = _fetch(shared_server, tmp_path, only=SMALL[:1], progress=events.append)
    entry = _entry(SMALL[0])
    assert file_sha256(tmp_path / entry.path) == entry.sha256
    assert [range_ for _, range_ in shared_server.behaviour.requests] == [None, "bytes=50000-", "bytes=100000-"]
    assert report.bytes_fetched == (tmp_path / entry.path).stat().st_size
    assert [e.status for e in events] == ["retrying", "retrying", "downloaded"]
    assert "connection dropped after 50000 of" in events[0].message


@needs_shared
def test_too_many_drops_gives_up_and_keeps_the_partial_for_later(shared_server: _Server, tmp_path: Path) -> None:
    shared_server.behaviour.drops[SMALL[0]] = [10_000, 2]
    with pytest.raises(
        dl.DownloadError,
        match=rf"{re.escape(_entry(SMALL[0]).path)}: connection dropped after 10000 of .*gave up after 2 tries; run again to resume",
    ):
        _fetch(shared_server, tmp_path, only=SMALL[:1], retries=1)
    entry = _entry(SMALL[0])
    assert not (tmp_path / entry.path).exists()
    assert _leftovers(tmp_path)[0].stat().st_size == 20_000

    report = _fetch(shared_server, tmp_path, only=SMALL[:1])
    assert shared_server.behaviour.requests[-1] == (f"/{_entry(SMALL[0]).path}", "bytes=20000-")
    assert file_sha256(tmp_path / entry.path) == entry.sha256
    assert report.bytes_fetched == (tmp_path / entry.path).stat().st_size - 20_000


@needs_shared
def test_server_ignoring_range_restarts_from_zero(shared_server: _Server, tmp_path: Path) -> None:
    entry = _entry(SMALL[0])
    source = (SHARED / entry.path).read_bytes()
    part = tmp_path / (entry.path + ".part")
    part.parent.mkdir(parents=True)
    part.write_bytes(source[:30_000])
    shared_server.behaviour.ignore_range = True
    report = _fetch(shared_server, tmp_path, only=SMALL[:1])
    assert shared_server.behaviour.requests == [(f"/{_entry(SMALL[0]).path}", "bytes=30000-")]
    assert (tmp_path / entry.path).read_bytes() == source
    assert report.bytes_fetched == len(source)


@needs_shared
def test_a_partial_longer_than_the_file_starts_over(shared_server: _Server, tmp_path: Path) -> None:
    entry = _entry(SMALL[0])
    part = tmp_path / (entry.path + ".part")
    part.parent.mkdir(parents=True)
    part.write_bytes(b"x" * 300_000)
    _fetch(shared_server, tmp_path, only=SMALL[:1])
    assert [range_ for _, range_ in shared_server.behaviour.requests] == ["bytes=300000-", None]
    assert file_sha256(tmp_path / entry.path) == entry.sha256


def test_missing_file_is_an_http_error_naming_it(fake_server: _Server, fake_upstream: tuple[Path, Path], tmp_path: Path) -> None:
    (fake_upstream[0] / "processed" / "val" / "b.daq.csv.npy").unlink()
    with pytest.raises(dl.DownloadError, match=r"processed/val/b\.daq\.csv\.npy: HTTP 404"):
        _fetch(fake_server, tmp_path / "dest", manifest=fake_upstream[1], only=None)
    assert len(fake_server.behaviour.requests) == 2


def test_full_manifest_lands_where_the_dataset_finds_it(fake_server: _Server, fake_upstream: tuple[Path, Path], tmp_path: Path) -> None:
    from followme_plugins.datasets.followme import find_processed_dir

    dest = tmp_path / "dest"
    stale = dest / "processed" / "test" / "c.daq.csv.npy"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"an older, wrong copy")
    report = _fetch(fake_server, dest, manifest=fake_upstream[1], only=None)
    assert [entry.split for entry in report.downloaded] == ["train", "val", "test"]
    for entry in dl.read_manifest(fake_upstream[1]):
        assert (dest / entry.path).read_bytes() == (fake_upstream[0] / entry.path).read_bytes()
    assert find_processed_dir(dest) == dest / "processed"
    assert _leftovers(dest) == []


@needs_shared
def test_cli_downloads_a_split_and_summarises_on_stdout(shared_server: _Server, tmp_path: Path) -> None:
    # The val split of the shipped list: 9 files, about 4 MB; the base URL comes from the env var.
    result = CliRunner().invoke(
        data_group, ["download", "--to", str(tmp_path), "--split", "val"], env={dl.BASE_URL_ENV: shared_server.base_url}
    )
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith("9 downloaded (") and "0 already present" in result.stdout
    assert f"--data {tmp_path}" in result.stdout
    assert result.stderr.count(": downloaded") == 9 and "[9/9] val/" in result.stderr
    assert len(list((tmp_path / "processed" / "val").glob("*.daq.csv.npy"))) == 9


@needs_shared
def test_cli_error_is_one_line_without_traceback(shared_server: _Server, tmp_path: Path) -> None:
    shared_server.behaviour.corrupt.add(SMALL[0])
    result = CliRunner().invoke(data_group, ["download", "--to", str(tmp_path), "--split", "val", "--base-url", shared_server.base_url])
    assert result.exit_code == 1
    error_lines = [line for line in result.stderr.splitlines() if line.startswith("Error:")]
    assert len(error_lines) == 1 and f"{_entry(SMALL[0]).path}: SHA-256 mismatch" in error_lines[0]
    assert "Traceback" not in result.output
