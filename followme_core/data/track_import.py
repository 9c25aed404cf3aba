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

import json
import os
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from followme_core.errors import DataError, OptionError
from followme_core.data.tracks import (
    CHUNK_ROWS,
    COLUMNS,
    FT_PER_M,
    GRID_TOLERANCE,
    NO_LEAD,
    UNITS,
    Column,
    CsvCounts,
    RecordingInfo,
    TrackChunk,
    TrackWriter,
    check_ids,
    column_index,
    read_csv_chunks,
    read_header,
    read_sidecar,
    read_track_chunks,
    write_sidecar,
)
from followme_core.locks import folder_lock
from followme_core.memory import check_memory

FORMATS = ("ngsim", "highd", "tracks")
NGSIM_FRAME_RATE = 10.0
#: The columns of NGSIM's per-period ``.txt`` files (whitespace-separated, no header), as its documentation lists them.
NGSIM_TXT_COLUMNS = (
    "Vehicle_ID Frame_ID Total_Frames Global_Time Local_X Local_Y Global_X Global_Y v_Length v_Width v_Class "
    "v_Vel v_Acc Lane_ID Preceding Following Space_Headway Time_Headway"
).split()
#: Two NGSIM periods of one location start at least this far apart (ms); closer times of frame 0 are a wrong Frame_ID or Global_Time.
MIN_PERIOD_GAP_MS = 60_000


@dataclass
class ImportedRecording:
    """What one recording's import read and wrote; ``leads_dropped``: rows whose lead never appears in the recording."""

    name: str
    source: str
    rows_read: int = 0
    rows_written: int = 0
    tracks: int = 0
    leads_dropped: int = 0
    seconds: float = 0.0

    def to_dict(self) -> dict[str, object]:
        return {**asdict(self), "seconds": round(self.seconds, 3)}


@dataclass
class ImportReport:
    out: Path
    format: str
    unit: str
    frame_rate: float
    recordings: list[ImportedRecording] = field(default_factory=list)
    #: Numbers written with thousands separators ("1,309"), read as numbers.
    thousands_separators: int = 0
    #: The split the import wrote into the folder's followme-tracks.json (None: the data set's default).
    split_by: str | None = None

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
            "rows_per_second": round(self.rows_read / seconds) if seconds and self.rows_read else None,
            "leads_dropped": sum(r.leads_dropped for r in self.recordings),
            "thousands_separators": self.thousands_separators,
            "split_by": self.split_by,
            "recordings": [r.to_dict() for r in self.recordings],
        }


@dataclass
class _Source:
    """One input table: how to read it as chunks of tracks, split into recordings by a code per row.

    ``chunks`` yields each chunk with its rows' recording codes (None: all one recording, code 0);
    ``names``, called once every chunk was read, names each code's recording (None: one named ``name``).
    ``counts`` hears what the CSV reader met (thousands separators).
    """

    path: Path
    info: RecordingInfo
    chunks: Callable[[], Iterator[tuple[TrackChunk, np.ndarray | None]]]
    names: Callable[[], dict[int, str]] | None
    name: str
    counts: CsvCounts = field(default_factory=CsvCounts)


#: A row while it waits to be sorted: the chunk's columns and the source line, 48 bytes.
STAGED_ROW = np.dtype([("track_id", "<i8"), ("frame", "<i8"), ("x", "<f8"), ("y", "<f8"), ("lead_id", "<i8"), ("line", "<i8")])
#: Bytes of memory a staged row costs while its recording is sorted (keys, order, the lead column).
SORT_BYTES_PER_ROW = 48
MISSING_LEADS = ("drop", "error")
#: Fewer recordings than this cannot be split by recording into train, val and test; the import then writes split_by=track.
MIN_RECORDINGS_TO_SPLIT = 3
SETTINGS_FILE = "followme-tracks.json"


def import_tracks(
    source_format: str,
    src: str | Path,
    out: str | Path,
    frame_rate: float | None = None,
    unit: str | None = None,
    progress: Callable[[ImportedRecording], None] | None = None,
    chunk_rows: int = CHUNK_ROWS,
    missing_leads: str = "drop",
) -> dict[str, Any]:
    """``followme data import``: NGSIM, highD or track tables from ``src`` (a file or folder in
    ``source_format``) into the track format (docs/tracks.md) in the folder ``out``; returns the
    import's report (``ImportReport.to_dict``). ``progress`` hears of each recording written.

    Rows may come in any order: each recording's rows are sorted by track and frame (a frame given
    twice for one track is refused). ``frame_rate`` resamples every track to that rate (linear
    interpolation between consecutive frames, never across a gap); ``unit`` converts positions to
    ``ft`` or ``m``. A lead id that never appears as a track of its recording (an excerpt's edge)
    is dropped from those rows and counted (``missing_leads="drop"``) or refused (``"error"``).
    Where the recordings are too few to split by recording, ``followme-tracks.json`` in ``out``
    says ``split_by: track``. ``out`` must not exist or be empty; it appears only when every
    recording has been written.
    """
    if source_format not in FORMATS:
        raise OptionError(f"format: {source_format!r} is not one of {', '.join(FORMATS)}")
    if unit is not None and unit not in UNITS:
        raise OptionError(f"unit: {unit!r} is not one of {', '.join(UNITS)}")
    if frame_rate is not None and not frame_rate > 0:
        raise OptionError(f"frame rate: must be positive, got {frame_rate}")
    if missing_leads not in MISSING_LEADS:
        raise OptionError(f"missing leads: {missing_leads!r} is not one of {', '.join(MISSING_LEADS)}")
    src, out = Path(src), Path(out)
    if not src.exists():
        raise DataError(f"{src}: no such file or folder")
    with folder_lock(out, "data import"):
        return _import_into(source_format, src, out, frame_rate, unit, progress, chunk_rows, missing_leads)


def _import_into(
    source_format: str,
    src: Path,
    out: Path,
    frame_rate: float | None,
    unit: str | None,
    progress: Callable[[ImportedRecording], None] | None,
    chunk_rows: int,
    missing_leads: str,
) -> dict[str, Any]:
    """``import_tracks`` while holding the lock on ``out``."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise OptionError(f"{out}: already exists and is not an empty folder; choose another --out")
    # Staging folders of imports into ``out`` that were killed; none is running, as this process holds out's lock.
    for stale in out.parent.glob(f".{out.name}.importing-*"):
        shutil.rmtree(stale, ignore_errors=True)
    pattern, what, source_of = {
        "ngsim": (("*.csv", "*.txt"), "*.csv or *.txt NGSIM trajectory files", _ngsim_source),
        "highd": (("*_tracks.csv",), "NN_tracks.csv highD files", _highd_source),
        "tracks": (("*.csv",), "*.csv track tables", _track_source),
    }[source_format]
    sources = [source_of(path, chunk_rows) for path in _input_files(src, pattern, what)]
    units = {s.info.unit for s in sources}
    rates = {s.info.frame_rate for s in sources}
    if unit is None and len(units) > 1:
        raise DataError(f"mixed units: {_which(sources, lambda s: s.info.unit)}; pass --unit ft or --unit m to convert them")
    if frame_rate is None and len(rates) > 1:
        raise DataError(f"mixed frame rates: {_which(sources, lambda s: f'{s.info.frame_rate:g} Hz')}; pass --frame-rate to resample")
    target = RecordingInfo(unit or units.pop(), float(frame_rate or rates.pop()))
    report = ImportReport(out, source_format, target.unit, target.frame_rate)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = out.parent / f".{out.name}.importing-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir()
    try:
        for source in sources:
            for imported in _convert(source, staging, target, chunk_rows, missing_leads):
                report.recordings.append(imported)
                if progress is not None:
                    progress(imported)
            report.thousands_separators += source.counts.thousands
        names = [r.name for r in report.recordings]
        if len(set(names)) != len(names):
            raise DataError(f"{src}: two inputs give the same recording name; rename one of them ({sorted(names)})")
        if len(names) < MIN_RECORDINGS_TO_SPLIT:
            report.split_by = "track"
            (staging / SETTINGS_FILE).write_text(json.dumps({"split_by": "track"}, indent=2) + "\n")
        if out.exists():
            out.rmdir()
        os.replace(staging, out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return report.to_dict()


def _which(sources: list[_Source], label: Callable[[_Source], str]) -> str:
    return ", ".join(f"{s.path} says {label(s)}" for s in sources)


def _convert(source: _Source, staging: Path, target: RecordingInfo, chunk_rows: int, missing_leads: str) -> Iterator[ImportedRecording]:
    """Write ``source``'s recordings into ``staging``, sorted by track and frame, in ``target``'s unit and frame rate.

    First every row is staged, by recording, in a binary file (``STAGED_ROW``); then each
    recording is sorted (its keys in memory, the rows memory-mapped) and written in chunks.
    """
    started = time.perf_counter()
    staged: dict[int, tuple[Path, Any]] = {}
    try:
        for chunk, codes in source.chunks():
            for code, rows in _by_recording(codes, len(chunk)):
                part = chunk if rows is None else _select(chunk, rows)
                if code not in staged:
                    path = staging / f".rows-{len(staged)}"
                    staged[code] = (path, open(path, "wb"))
                block = np.empty(len(part), STAGED_ROW)
                for name in COLUMNS:
                    block[name] = getattr(part, name)
                block["line"] = part.first_line + (np.arange(len(part)) if rows is None else rows)
                block.tofile(staged[code][1])
    finally:
        for _, handle in staged.values():
            handle.close()
    if not staged:
        raise DataError(f"{source.path}: no rows after the header")
    names = source.names() if source.names is not None else {0: source.name}
    for code, (path, _) in staged.items():
        imported = ImportedRecording(names[code], str(source.path))
        _write_sorted(source.path, path, staging / f"{imported.name}.csv", source.info, target, chunk_rows, missing_leads, imported)
        path.unlink()
        imported.seconds = time.perf_counter() - started
        started = time.perf_counter()
        yield imported


def _write_sorted(
    src: Path,
    rows_path: Path,
    table: Path,
    info: RecordingInfo,
    target: RecordingInfo,
    chunk_rows: int,
    missing_leads: str,
    imported: ImportedRecording,
) -> None:
    """Sort one recording's staged rows by track and frame, check and convert them, and write ``table`` and its sidecar."""
    rows = np.memmap(rows_path, STAGED_ROW, "r") if rows_path.stat().st_size else np.zeros(0, STAGED_ROW)
    check_memory(
        f"{src}: sorting recording {imported.name} ({len(rows):,} rows)",
        len(rows) * SORT_BYTES_PER_ROW,
        "split the file into parts of fewer vehicles or periods and import them into separate folders",
    )
    track, frame = np.array(rows["track_id"]), np.array(rows["frame"])
    order = np.lexsort((frame, track))
    track, frame = track[order], frame[order]
    repeated = np.flatnonzero((track[1:] == track[:-1]) & (frame[1:] == frame[:-1]))
    if repeated.size:
        first, second = sorted((int(rows["line"][order[repeated[0]]]), int(rows["line"][order[repeated[0] + 1]])))
        raise DataError(
            f"{src}: lines {first} and {second}: track {track[repeated[0]]} has frame {frame[repeated[0]]} twice; "
            "each vehicle needs one row per frame"
        )
    track_ids = np.unique(track)
    del frame
    lead = np.array(rows["lead_id"])[order]
    missing = np.flatnonzero((lead != NO_LEAD) & ~np.isin(lead, track_ids))
    if missing.size:
        if missing_leads == "error":
            at = missing[np.argmin(rows["line"][order[missing]])]
            raise DataError(
                f"{src}: line {int(rows['line'][order[at]])}: lead id {lead[at]} never appears as a vehicle of recording "
                f"{imported.name} ({np.unique(lead[missing]).size} such ids); --missing-leads drop keeps those rows without a lead"
            )
        lead[missing] = NO_LEAD
    imported.rows_read, imported.tracks, imported.leads_dropped = len(rows), len(track_ids), int(missing.size)
    scale = 1.0 if info.unit == target.unit else (FT_PER_M if target.unit == "ft" else 1 / FT_PER_M)
    resampler = Resampler(info.frame_rate, target.frame_rate) if abs(info.frame_rate - target.frame_rate) > 1e-12 else None
    with TrackWriter(table) as writer:
        for a in range(0, len(rows), chunk_rows):
            part_rows = rows[order[a : a + chunk_rows]]
            part = TrackChunk(0, part_rows["track_id"], part_rows["frame"], part_rows["x"], part_rows["y"], lead[a : a + chunk_rows])
            if resampler is not None:
                part = resampler.resample(part)
            writer.write(part.track_id, part.frame, part.x * scale, part.y * scale, part.lead_id)
    imported.rows_written = writer.rows
    del rows
    write_sidecar(table, target, {"path": str(src), "unit": info.unit, "frame_rate": info.frame_rate})


def _by_recording(codes: np.ndarray | None, size: int) -> Iterator[tuple[int, np.ndarray | None]]:
    if codes is None or not size or (codes == codes[0]).all():
        yield (0 if codes is None or not size else int(codes[0])), None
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


def _input_files(src: Path, patterns: tuple[str, ...], what: str) -> list[Path]:
    """The files of folder ``src`` that match one of ``patterns``, or ``src`` itself; DataError (no ``what``) for a folder of none."""
    files = sorted({path for pattern in patterns for path in src.glob(pattern)}) if src.is_dir() else [src]
    if not files:
        raise DataError(f"{src}: no {what}")
    return files


def _ngsim_source(path: Path, chunk_rows: int) -> _Source:
    """NGSIM's trajectory CSV, one recording per location and period.

    The combined export holds several 15-minute periods per location whose Vehicle_IDs start
    again; ``Global_Time - 100 * Frame_ID`` (ms: the time of frame 0) is constant within a period
    and tells them apart. Recordings are named ``STEM-LOCATION`` and, where a location has more
    than one period, ``STEM-LOCATION-YYYYMMDDTHHMMSSZ`` (frame 0's UTC time).
    """
    txt_columns = NGSIM_TXT_COLUMNS if _headerless_txt(path) else None
    header = list(txt_columns) if txt_columns is not None else read_header(path)
    columns = [Column("Vehicle_ID", "int"), Column("Frame_ID", "int"), Column("Local_X"), Column("Local_Y"), Column("Preceding", "int")]
    by_location = column_index(header, "Location") is not None
    by_period = column_index(header, "Global_Time") is not None
    read = columns + ([Column("Location", "code")] if by_location else []) + ([Column("Global_Time", "int")] if by_period else [])
    locations: dict[str, int] = {}
    #: (location code, time of frame 0 in ms) -> recording code
    recordings: dict[tuple[int, int], int] = {}
    first_line: dict[int, int] = {}
    counts = CsvCounts()

    def chunks() -> Iterator[tuple[TrackChunk, np.ndarray | None]]:
        for line, values in read_csv_chunks(path, read, chunk_rows, locations, counts, txt_columns):
            lead = values["Preceding"]
            chunk = TrackChunk(
                line, values["Vehicle_ID"], values["Frame_ID"], values["Local_X"], values["Local_Y"], np.where(lead == 0, NO_LEAD, lead)
            )
            check_ids(path, chunk, "Vehicle_ID", "Preceding")
            location = values["Location"] if by_location else np.zeros(len(chunk), np.int64)
            period = values["Global_Time"] - 100 * values["Frame_ID"] if by_period else np.zeros(len(chunk), np.int64)
            # Pairs numbered through two 1-D uniques (np.unique with axis=0 sorts rows, several times slower).
            locations_here, location_index = np.unique(location, return_inverse=True)
            periods_here, period_index = np.unique(period, return_inverse=True)
            pairs, codes = np.unique(location_index.reshape(-1) * len(periods_here) + period_index.reshape(-1), return_inverse=True)
            codes = codes.reshape(-1)
            keys = zip(locations_here[pairs // len(periods_here)].tolist(), periods_here[pairs % len(periods_here)].tolist())
            lookup = np.array([recordings.setdefault(key, len(recordings)) for key in keys], np.int64)
            for j, code in enumerate(lookup.tolist()):
                first_line.setdefault(code, line + int(np.argmax(codes == j)))
            yield chunk, lookup[codes]

    def names() -> dict[int, str]:
        location_names = {code: _safe(name) for name, code in locations.items()}
        periods: dict[int, list[int]] = {}
        for location, start in sorted(recordings):
            starts = periods.setdefault(location, [])
            if starts and start - starts[-1] < MIN_PERIOD_GAP_MS:
                later = first_line[recordings[location, start]]
                earlier = first_line[recordings[location, starts[-1]]]
                raise DataError(
                    f"{path}: line {later}: Global_Time - 100 * Frame_ID is {start - starts[-1]} ms off that of line {earlier} "
                    f"(constant within a period, periods start at least {MIN_PERIOD_GAP_MS // 60_000} min apart); "
                    "a Frame_ID or Global_Time is wrong"
                )
            starts.append(start)
        named = {}
        for (location, start), code in recordings.items():
            parts = (
                [path.stem]
                + ([location_names[location]] if by_location else [])
                + ([_period_name(start)] if len(periods[location]) > 1 else [])
            )
            named[code] = "-".join(parts)
        return named

    return _Source(path, RecordingInfo("ft", NGSIM_FRAME_RATE), chunks, names, path.stem, counts)


def _headerless_txt(path: Path) -> bool:
    """Whether ``path`` is one of NGSIM's per-period ``.txt`` files: no header, fields separated by whitespace."""
    if path.suffix.lower() != ".txt":
        return False
    first = read_header(path)[0].split()
    if len(first) != len(NGSIM_TXT_COLUMNS):
        raise DataError(
            f"{path}: line 1: {len(first)} fields; NGSIM's .txt trajectory files have {len(NGSIM_TXT_COLUMNS)} separated by spaces "
            f"({' '.join(NGSIM_TXT_COLUMNS)})"
        )
    return True


def _period_name(frame0_ms: int) -> str:
    """``YYYYMMDDTHHMMSSZ`` (with milliseconds where not whole seconds): the UTC time of a period's frame 0."""
    moment = datetime.fromtimestamp(frame0_ms // 1000, timezone.utc)
    ms = frame0_ms % 1000
    return moment.strftime("%Y%m%dT%H%M%S") + (f"{ms:03d}" if ms else "") + "Z"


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

    counts = CsvCounts()

    def chunks() -> Iterator[tuple[TrackChunk, None]]:
        for line, values in read_csv_chunks(path, columns, chunk_rows, counts=counts):
            lead = values["precedingId"]
            chunk = TrackChunk(
                line,
                values["id"],
                values["frame"],
                values["x"] + values["width"] / 2,
                values["y"] + values["height"] / 2,
                np.where(lead == 0, NO_LEAD, lead),
            )
            check_ids(path, chunk, "id", "precedingId")
            yield chunk, None

    return _Source(path, RecordingInfo("m", float(rate[0])), chunks, None, f"highd-{prefix}", counts)


def _track_source(path: Path, chunk_rows: int) -> _Source:
    info = read_sidecar(path)

    counts = CsvCounts()

    def chunks() -> Iterator[tuple[TrackChunk, None]]:
        for chunk in read_track_chunks(path, info.frame_rate, chunk_rows, sorted_tracks=False, counts=counts):
            yield chunk, None

    return _Source(path, info, chunks, None, path.stem, counts)
