"""Importers from published trajectory formats (NGSIM, highD) and from track tables into the track format.

Every importer streams: it reads ``CHUNK_ROWS`` rows at a time, converts and writes them, and
keeps only per-vehicle state (last frame, first line naming each lead), so a file larger than
memory imports. Output goes to a temporary folder beside ``--out`` that is renamed into place
only once every recording is written: a failed import leaves nothing in ``--out``.

- NGSIM trajectories (data.transportation.gov, public domain): ``Vehicle_ID``, ``Frame_ID``,
  ``Local_X``, ``Local_Y`` (feet), ``Preceding`` (the lead, 0 for none), at 10 Hz; the other
  columns are ignored. A ``Location`` column splits the file into one recording per location.
- highD (levelxdata.com, licensed per user): ``NN_tracks.csv`` with ``id``, ``frame``, ``x``,
  ``y`` (the bounding box's upper-left corner), ``width``, ``height`` (metres) and
  ``precedingId`` (0 for none), and ``NN_recordingMeta.csv`` with ``frameRate`` (25 Hz).
- tracks: tables already in the track format, checked, converted and resampled.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from followme_core.errors import DataError, OptionError
from followme_core.data.tracks import (
    CHUNK_ROWS,
    FT_PER_M,
    GRID_TOLERANCE,
    NO_LEAD,
    UNITS,
    Column,
    RecordingInfo,
    TrackChecker,
    TrackChunk,
    TrackWriter,
    read_csv_chunks,
    read_header,
    read_sidecar,
    read_track_chunks,
    write_sidecar,
)

FORMATS = ("ngsim", "highd", "tracks")
NGSIM_FRAME_RATE = 10.0


@dataclass
class ImportedRecording:
    """What one recording's import read and wrote."""

    name: str
    source: str
    rows_read: int = 0
    rows_written: int = 0
    tracks: int = 0
    seconds: float = 0.0

    def to_dict(self) -> dict[str, object]:
        return {
            "name": self.name,
            "source": self.source,
            "rows_read": self.rows_read,
            "rows_written": self.rows_written,
            "tracks": self.tracks,
            "seconds": round(self.seconds, 3),
        }


@dataclass
class ImportReport:
    out: Path
    format: str
    unit: str
    frame_rate: float
    recordings: list[ImportedRecording] = field(default_factory=list)

    @property
    def rows_read(self) -> int:
        return sum(r.rows_read for r in self.recordings)

    def to_dict(self) -> dict[str, object]:
        seconds = sum(r.seconds for r in self.recordings)
        return {
            "out": str(self.out),
            "format": self.format,
            "unit": self.unit,
            "frame_rate": self.frame_rate,
            "rows_read": self.rows_read,
            "rows_per_second": round(self.rows_read / seconds) if seconds else None,
            "recordings": [r.to_dict() for r in self.recordings],
        }


@dataclass
class _Source:
    """One input table: how to read it as chunks of tracks, split into recordings by ``recording_of``."""

    path: Path
    info: RecordingInfo
    chunks: Callable[[], Iterator[tuple[TrackChunk, np.ndarray | None]]]
    #: Recording name for each code of the chunks' second element (None: one recording named ``name``).
    names: Callable[[], dict[int, str]] | None
    name: str


def import_tracks(
    format: str,
    src: str | Path,
    out: str | Path,
    frame_rate: float | None = None,
    unit: str | None = None,
    chunk_rows: int = CHUNK_ROWS,
    progress: Callable[[ImportedRecording], None] | None = None,
) -> ImportReport:
    """Import ``src`` (a file or folder in ``format``) into the track-format folder ``out``.

    ``frame_rate`` resamples every track to that rate (linear interpolation between consecutive
    frames, never across a gap); ``unit`` converts positions to ``ft`` or ``m``. ``out`` must not
    exist or be empty; it appears only when every recording has been written.
    """
    if format not in FORMATS:
        raise OptionError(f"format: {format!r} is not one of {', '.join(FORMATS)}")
    if unit is not None and unit not in UNITS:
        raise OptionError(f"unit: {unit!r} is not one of {', '.join(UNITS)}")
    if frame_rate is not None and not frame_rate > 0:
        raise OptionError(f"frame rate: must be positive, got {frame_rate}")
    src, out = Path(src), Path(out)
    if not src.exists():
        raise DataError(f"{src}: no such file or folder")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise OptionError(f"{out}: already exists and is not an empty folder; choose another --out")
    pattern, what, source_of = {
        "ngsim": ("*.csv", "*.csv NGSIM trajectory files", _ngsim_source),
        "highd": ("*_tracks.csv", "NN_tracks.csv highD files", _highd_source),
        "tracks": ("*.csv", "*.csv track tables", _track_source),
    }[format]
    sources = [source_of(path, chunk_rows) for path in _input_files(src, pattern, what)]
    units = {s.info.unit for s in sources}
    rates = {s.info.frame_rate for s in sources}
    if unit is None and len(units) > 1:
        raise DataError(f"mixed units: {_which(sources, lambda s: s.info.unit)}; pass --unit ft or --unit m to convert them")
    if frame_rate is None and len(rates) > 1:
        raise DataError(f"mixed frame rates: {_which(sources, lambda s: f'{s.info.frame_rate:g} Hz')}; pass --frame-rate to resample")
    target = RecordingInfo(unit or units.pop(), float(frame_rate or rates.pop()))
    report = ImportReport(out, format, target.unit, target.frame_rate)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = out.parent / f".{out.name}.importing-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir()
    try:
        for source in sources:
            for imported in _convert(source, staging, target):
                report.recordings.append(imported)
                if progress is not None:
                    progress(imported)
        names = [r.name for r in report.recordings]
        if len(set(names)) != len(names):
            raise DataError(f"{src}: two inputs give the same recording name; rename one of them ({sorted(names)})")
        if out.exists():
            out.rmdir()
        os.replace(staging, out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return report


def _which(sources: list[_Source], label: Callable[[_Source], str]) -> str:
    return ", ".join(f"{s.path} says {label(s)}" for s in sources)


def _convert(source: _Source, staging: Path, target: RecordingInfo) -> Iterator[ImportedRecording]:
    """Write ``source``'s recordings into ``staging``, converting its unit and frame rate to ``target``'s."""
    started = time.perf_counter()
    scale = 1.0 if source.info.unit == target.unit else (FT_PER_M if target.unit == "ft" else 1 / FT_PER_M)
    resample = abs(source.info.frame_rate - target.frame_rate) > 1e-12
    state: dict[int, tuple[ImportedRecording, TrackWriter, Resampler | None, set[int]]] = {}
    try:
        for chunk, codes in source.chunks():
            for code, rows in _by_recording(codes, len(chunk)):
                if code not in state:
                    name = source.name if source.names is None else source.names()[code]
                    table = staging / f"{name}.csv"
                    resampler = Resampler(source.info.frame_rate, target.frame_rate) if resample else None
                    state[code] = (ImportedRecording(name, str(source.path)), TrackWriter(table), resampler, set())
                imported, writer, resampler, tracks = state[code]
                part = chunk if rows is None else _select(chunk, rows)
                imported.rows_read += len(part)
                tracks.update(np.unique(part.track_id).tolist())
                if resampler is not None:
                    part = resampler.resample(part)
                writer.write(part.track_id, part.frame, part.x * scale, part.y * scale, part.lead_id)
    finally:
        for _, writer, _, _ in state.values():
            writer.close()
    seconds = time.perf_counter() - started
    total = sum(imported.rows_read for imported, *_ in state.values()) or 1
    for imported, writer, _, tracks in state.values():
        write_sidecar(writer.path, target, {"path": str(source.path), "unit": source.info.unit, "frame_rate": source.info.frame_rate})
        imported.rows_written, imported.tracks = writer.rows, len(tracks)
        imported.seconds = seconds * imported.rows_read / total
        yield imported


def _by_recording(codes: np.ndarray | None, size: int) -> Iterator[tuple[int, np.ndarray | None]]:
    if codes is None or (codes == codes[0]).all():
        yield (0 if codes is None else int(codes[0])), None
        return
    for code in np.unique(codes).tolist():
        yield code, np.flatnonzero(codes == code)


def _select(chunk: TrackChunk, rows: np.ndarray) -> TrackChunk:
    return TrackChunk(chunk.first_line, chunk.track_id[rows], chunk.frame[rows], chunk.x[rows], chunk.y[rows], chunk.lead_id[rows])


class Resampler:
    """Resamples tracks streamed in chunks from ``source`` to ``target`` frames per second.

    Target frame j lies at time j / target. Between two consecutive source frames of a track its
    position is interpolated linearly and its lead is the earlier frame's (the later one's where j
    falls exactly on it); across a gap in a track nothing is invented. Keeps each track's last row.
    """

    def __init__(self, source: float, target: float) -> None:
        self.ratio = target / source
        self.last: dict[int, tuple[int, float, float, int]] = {}

    def resample(self, chunk: TrackChunk) -> TrackChunk:
        order = np.argsort(chunk.track_id, kind="stable")
        track, frame = chunk.track_id[order], chunk.frame[order]
        x, y, lead = chunk.x[order], chunk.y[order], chunk.lead_id[order]
        same = np.concatenate([[False], track[1:] == track[:-1]])
        prev_frame = np.concatenate([[0], frame[:-1]])
        prev_x, prev_y, prev_lead = (np.concatenate([[0], a[:-1]]) for a in (x, y, lead))
        for i in np.flatnonzero(~same).tolist():
            held = self.last.get(int(track[i]))
            if held is not None:
                prev_frame[i], prev_x[i], prev_y[i], prev_lead[i] = held
                same[i] = True
        last = np.concatenate([track[1:] != track[:-1], [True]])
        self.last.update(zip(track[last].tolist(), zip(frame[last].tolist(), x[last].tolist(), y[last].tolist(), lead[last].tolist())))
        joined = same & (frame - prev_frame == 1)
        u, u_prev = frame * self.ratio, prev_frame * self.ratio
        last_j = np.floor(u + GRID_TOLERANCE).astype(np.int64)
        first_j = np.where(joined, np.floor(u_prev + GRID_TOLERANCE).astype(np.int64) + 1, np.ceil(u - GRID_TOLERANCE).astype(np.int64))
        counts = np.maximum(last_j - first_j + 1, 0)
        src = np.repeat(np.arange(len(track)), counts)
        j = np.repeat(first_j, counts) + np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        span = np.where(joined, u - u_prev, 1.0)[src]
        alpha = np.where(joined[src], (j - u_prev[src]) / span, 1.0)
        exact = np.abs(j - u[src]) <= GRID_TOLERANCE
        out_x = prev_x[src] + alpha * (x[src] - prev_x[src])
        out_y = prev_y[src] + alpha * (y[src] - prev_y[src])
        out_x[exact], out_y[exact] = x[src][exact], y[src][exact]
        out_lead = np.where(exact, lead[src], prev_lead[src])
        return TrackChunk(chunk.first_line, track[src], j, out_x, out_y, out_lead)


def _input_files(src: Path, pattern: str, what: str) -> list[Path]:
    """The files of folder ``src`` that match ``pattern``, or ``src`` itself; DataError (no ``what``) for a folder of none."""
    files = sorted(src.glob(pattern)) if src.is_dir() else [src]
    if not files:
        raise DataError(f"{src}: no {what}")
    return files


def _ngsim_source(path: Path, chunk_rows: int) -> _Source:
    header = read_header(path)
    columns = [Column("Vehicle_ID", "int"), Column("Frame_ID", "int"), Column("Local_X"), Column("Local_Y"), Column("Preceding", "int")]
    locations: dict[str, int] = {}
    by_location = "Location" in header

    def chunks() -> Iterator[tuple[TrackChunk, np.ndarray | None]]:
        checkers: dict[int, TrackChecker] = {}
        read = columns + ([Column("Location", "code")] if by_location else [])
        for line, values in read_csv_chunks(path, read, chunk_rows, locations):
            lead = values["Preceding"]
            chunk = TrackChunk(
                line, values["Vehicle_ID"], values["Frame_ID"], values["Local_X"], values["Local_Y"], np.where(lead == 0, NO_LEAD, lead)
            )
            codes = values["Location"] if by_location else None
            for code, rows in _by_recording(codes, len(chunk)):
                checker = checkers.setdefault(code, TrackChecker(path, "Vehicle_ID", "Frame_ID", "Preceding"))
                checker.check(chunk if rows is None else _select(chunk, rows))
            yield chunk, codes
        for checker in checkers.values():
            checker.finish()

    names = (lambda: {code: f"{path.stem}-{_safe(name)}" for name, code in locations.items()}) if by_location else None
    return _Source(path, RecordingInfo("ft", NGSIM_FRAME_RATE), chunks, names, path.stem)


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name) or "unnamed"


def _highd_source(path: Path, chunk_rows: int) -> _Source:
    if not path.name.endswith("_tracks.csv"):
        raise DataError(f"{path}: a highD tracks file is named NN_tracks.csv")
    prefix = path.name[: -len("_tracks.csv")]
    meta_path = path.with_name(f"{prefix}_recordingMeta.csv")
    if not meta_path.exists():
        raise DataError(f"{meta_path}: missing; highD's frame rate comes from NN_recordingMeta.csv beside {path.name}")
    rate = next(read_csv_chunks(meta_path, [Column("frameRate")]), (2, {"frameRate": np.zeros(0)}))[1]["frameRate"]
    if rate.size == 0 or rate[0] <= 0:
        raise DataError(f"{meta_path}: line 2, column frameRate: needs one positive frame rate")
    columns = [
        Column("id", "int"),
        Column("frame", "int"),
        Column("x"),
        Column("y"),
        Column("width"),
        Column("height"),
        Column("precedingId", "int"),
    ]

    def chunks() -> Iterator[tuple[TrackChunk, None]]:
        checker = TrackChecker(path, "id", "frame", "precedingId")
        for line, values in read_csv_chunks(path, columns, chunk_rows):
            lead = values["precedingId"]
            chunk = TrackChunk(
                line,
                values["id"],
                values["frame"],
                values["x"] + values["width"] / 2,
                values["y"] + values["height"] / 2,
                np.where(lead == 0, NO_LEAD, lead),
            )
            checker.check(chunk)
            yield chunk, None
        checker.finish()

    return _Source(path, RecordingInfo("m", float(rate[0])), chunks, None, f"highd-{prefix}")


def _track_source(path: Path, chunk_rows: int) -> _Source:
    info = read_sidecar(path)

    def chunks() -> Iterator[tuple[TrackChunk, None]]:
        for chunk in read_track_chunks(path, info.frame_rate, chunk_rows):
            yield chunk, None

    return _Source(path, info, chunks, None, path.stem)
