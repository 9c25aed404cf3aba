"""The track format: one CSV table per recording plus a JSON sidecar, read and written in chunks.

``NAME.csv`` has a header and one row per vehicle per frame::

    track_id,frame,x,y,lead_id
    7,120,-4912.96,-2304.02,3
    3,120,-4851.10,-2303.88,

``track_id`` and ``lead_id`` are non-negative integers (``lead_id`` empty when the vehicle
follows no one), ``frame`` an integer frame number (or ``time`` in seconds on the frame grid),
``x``/``y`` positions in the sidecar's unit. ``NAME.json`` says ``{"unit": "ft" | "m",
"frame_rate": 10.0}``. Within a track, frames strictly increase down the file; rows of
different tracks may interleave. docs/tracks.md is the full description.

Reading never holds more than one chunk of text. :func:`read_csv_chunks` reads CSV as CSV
(quotes, a byte-order mark, CRLF): a chunk whose lines have no quotes and the header's number of
fields is parsed with numpy's C reader (there splitting at commas is exact); any other chunk goes
through the csv module, which also says which line and column are wrong.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import operator
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from followme_core.errors import DataError

#: Columns of a track table, in the order they are written.
COLUMNS = ("track_id", "frame", "x", "y", "lead_id")
UNITS = ("ft", "m")
FT_PER_M = 1.0 / 0.3048
#: Rows parsed at a time; bounds the memory of every reader.
CHUNK_ROWS = 200_000
#: ``lead_id`` (and any missing optional integer) after parsing.
NO_LEAD = -1
#: Longest text a ``code`` column's fast reader takes (longer texts go through the csv module).
TEXT_CHARS = 64
#: A ``time`` within this many frames of the grid counts as on it.
GRID_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Column:
    """A CSV column to read: ``kind`` is ``float``, ``int``, ``optional_int`` (empty -> ``NO_LEAD``) or
    ``code`` (text, read as an integer code per distinct value)."""

    name: str
    kind: str = "float"


@dataclass(frozen=True)
class RecordingInfo:
    """A recording's sidecar: the length ``unit`` of x, y and the ``frame_rate`` in frames per second."""

    unit: str
    frame_rate: float

    def to_dict(self) -> dict[str, object]:
        return {"unit": self.unit, "frame_rate": self.frame_rate}


@dataclass
class TrackChunk:
    """Rows ``first_line ..`` of a track table: int64 ``track_id, frame, lead_id`` and float64 ``x, y``, all ``[R]``."""

    first_line: int
    track_id: np.ndarray
    frame: np.ndarray
    x: np.ndarray
    y: np.ndarray
    lead_id: np.ndarray

    def __len__(self) -> int:
        return len(self.track_id)


def sidecar_path(table: Path) -> Path:
    return table.with_suffix(".json")


def read_sidecar(table: Path) -> RecordingInfo:
    """The unit and frame rate of the recording ``table`` (``NAME.csv``) from ``NAME.json``."""
    path = sidecar_path(table)
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: missing; every track table needs a sidecar saying its unit and frame rate") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not JSON ({exc})") from None
    unit = meta.get("unit") if isinstance(meta, dict) else None
    rate = meta.get("frame_rate") if isinstance(meta, dict) else None
    if unit not in UNITS:
        raise DataError(f"{path}: unit must be one of {', '.join(UNITS)}, got {unit!r}")
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
        raise DataError(f"{path}: frame_rate must be a positive number of frames per second, got {rate!r}")
    return RecordingInfo(unit, float(rate))


def write_sidecar(table: Path, info: RecordingInfo, source: dict[str, object] | None = None) -> None:
    meta = {**info.to_dict(), **({"source": source} if source else {})}
    sidecar_path(table).write_text(json.dumps(meta, indent=2) + "\n")


#: Characters read from a file at a time; the reader cuts them into lines itself.
BLOCK_CHARS = 1 << 22
#: The longest line read (a file without line breaks, or a huge field, is refused at this length).
MAX_LINE_CHARS = 1 << 20
#: A quoted number with thousands separators, as spreadsheet programs write it ("1,309", "9,999.99").
THOUSANDS = re.compile(r"[+-]?\d{1,3}(?:,\d{3})+(?:\.\d*)?(?:[eE][+-]?\d+)?")


@dataclass
class CsvCounts:
    """What a reader met beyond plain numbers, for the caller to report: numbers written with thousands separators."""

    thousands: int = 0


def read_header(path: Path) -> list[str]:
    """The column names on line 1 of ``path`` (BOM and surrounding spaces removed)."""
    with _open_text(path) as handle:
        return _header(path, handle)


def _open_text(path: Path):
    """``path`` as UTF-8 text (a BOM skipped; CRLF and CR read as line ends)."""
    try:
        return open(path, encoding="utf-8-sig")
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise DataError(f"{path}: a folder, expected a CSV file") from None


def _header(path: Path, handle) -> list[str]:
    try:
        line = handle.readline(MAX_LINE_CHARS + 1)
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: line 1: not UTF-8 text ({exc})") from None
    if len(line) > MAX_LINE_CHARS:
        raise DataError(f"{path}: line 1 is longer than {MAX_LINE_CHARS:,} characters; not a CSV table with one row a line")
    header = next(csv.reader([line]), None)
    if not header:
        raise DataError(f"{path}: line 1: empty file, expected a header row")
    return [name.strip() for name in header]


def column_index(header: Sequence[str], name: str) -> int | None:
    """Where column ``name`` is in ``header``: the exact name, else the one name equal to it ignoring case
    (NGSIM's web API writes ``vehicle_id`` for ``Vehicle_ID``); None where neither is."""
    if name in header:
        return list(header).index(name)
    folded = [i for i, h in enumerate(header) if h.casefold() == name.casefold()]
    return folded[0] if len(folded) == 1 else None


def require_columns(path: Path, header: Sequence[str], names: Sequence[str]) -> list[int]:
    """The index of each of ``names`` in ``header`` (case-insensitively where unambiguous); DataError names the missing."""
    indices = [column_index(header, name) for name in names]
    missing = [name for name, index in zip(names, indices) if index is None]
    if missing:
        raise DataError(f"{path}: line 1: missing column(s) {', '.join(missing)}; the header has {', '.join(header)}")
    return [int(i) for i in indices if i is not None]


def read_csv_chunks(
    path: Path,
    columns: Sequence[Column],
    chunk_rows: int = CHUNK_ROWS,
    codes: dict[str, int] | None = None,
    counts: CsvCounts | None = None,
    names: Sequence[str] | None = None,
) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """``(line number of the chunk's first row, name -> array)`` for each chunk of ``path``.

    ``names``: the file has no header and its fields are separated by whitespace, these being
    its columns (NGSIM's per-period ``.txt`` files); lines then count from 1 at the first row.

    The file is read as CSV (RFC 4180: quoted fields, a byte-order mark, CRLF line ends). A quoted
    number with thousands separators (``"1,309"``, ``"9,999.99"``) is read as that number and
    counted in ``counts.thousands``; any other comma in a number is refused. Floats are float64,
    integers int64; a ``code`` column's texts are numbered in ``codes`` (text -> code), which the
    caller keeps. Every value is checked: a missing column, a row with more or fewer fields than
    the header, text where a number belongs, a fraction in an integer column, NaN or inf each
    raise a DataError naming the file, line and column. Lines count from 1 (the header); blank
    lines are skipped.
    """
    codes = {} if codes is None else codes
    counts = CsvCounts() if counts is None else counts

    def code_of(text: str) -> float:
        return float(codes.setdefault(text.strip(), len(codes)))

    delimiter = None if names is not None else ","
    with _open_text(path) as handle:
        header = list(names) if names is not None else _header(path, handle)
        indices = require_columns(path, header, [c.name for c in columns])
        for line, lines in _line_chunks(path, handle, chunk_rows, 1 if names is not None else 2):
            values = _parse_fast(lines, len(header), indices, columns, code_of, delimiter)
            if values is None:
                values = _parse_slow(path, line, lines, header, columns, indices, code_of, counts, delimiter)
            yield line, _typed(path, line, values, columns)


def _line_chunks(path: Path, handle, chunk_rows: int, first_line: int = 2) -> Iterator[tuple[int, list[str]]]:
    """``(line number of the first, lines)``: runs of at most ``chunk_rows`` consecutive non-blank lines from
    ``handle``'s position, whose line number is ``first_line``.

    Reads ``BLOCK_CHARS`` at a time, so memory stays bounded whatever the file; a line longer than
    ``MAX_LINE_CHARS`` (a file without line breaks) is refused before more is read.
    """
    line, rest = first_line, ""
    pending: list[str] = []
    pending_line = first_line
    while True:
        try:
            block = handle.read(BLOCK_CHARS)
        except UnicodeDecodeError as exc:
            raise DataError(f"{path}: near line {line}: not UTF-8 text ({exc})") from None
        text = rest + block
        cut = text.rfind("\n") if block else len(text)
        if cut < 0:
            if len(text) > MAX_LINE_CHARS:
                raise DataError(f"{path}: line {line} is longer than {MAX_LINE_CHARS:,} characters; not a CSV table with one row a line")
            rest = text
            continue
        lines, rest = (text[:cut].split("\n") if block or text else []), text[cut + 1 :]
        if lines and max(map(len, lines)) > MAX_LINE_CHARS:
            long = next(i for i, s in enumerate(lines) if len(s) > MAX_LINE_CHARS)
            raise DataError(f"{path}: line {line + long} is longer than {MAX_LINE_CHARS:,} characters; not a CSV table with one row a line")
        # A blank line ends a run, so each run's rows are consecutive lines and line numbers stay exact.
        start = 0
        while start < len(lines):
            try:
                stop = lines.index("", start)
            except ValueError:
                stop = len(lines)
            run = lines[start:stop]
            while run:
                if not pending:
                    pending_line = line + start
                take = run[: chunk_rows - len(pending)]
                pending.extend(take)
                run = run[len(take) :]
                start += len(take)
                if len(pending) == chunk_rows:
                    yield pending_line, pending
                    pending = []
            if stop < len(lines):
                if pending:
                    yield pending_line, pending
                    pending = []
                start = stop + 1
        line += len(lines)
        if not block:
            if pending:
                yield pending_line, pending
            return


def _optional_int(text: str) -> float:
    return float(text) if text.strip() else float(NO_LEAD)


def _parse_fast(
    lines: list[str],
    fields: int,
    indices: list[int],
    columns: Sequence[Column],
    code_of: Callable[[str], float],
    delimiter: str | None = ",",
) -> np.ndarray | None:
    """The chunk as ``[R, C]`` float64 via numpy's C reader, or None where it cannot read it exactly.

    Only for lines without quotes that have the header's number of fields: there splitting at
    commas (``delimiter``; None: whitespace) is the whole of CSV. Anything else goes to the csv
    module (``_parse_slow``).
    """
    # Per-line field counts with C-level loops (map), as a Python loop over the lines would cost more than parsing them.
    if delimiter is None:
        if set(map(len, map(str.split, lines))) != {fields}:
            return None
    elif any(map(operator.contains, lines, itertools.repeat('"'))) or set(map(str.count, lines, itertools.repeat(delimiter))) != {
        fields - 1
    }:
        return None
    converters = {i: _optional_int for i, c in zip(indices, columns) if c.kind == "optional_int"} or None
    text = [j for j, c in enumerate(columns) if c.kind == "code"]
    try:
        if not text:
            return np.loadtxt(lines, delimiter=delimiter, usecols=indices, converters=converters, ndmin=2, dtype=np.float64, comments=None)
        fields_dtype = np.dtype([(f"f{j}", f"U{TEXT_CHARS}" if c.kind == "code" else "f8") for j, c in enumerate(columns)])
        table = np.loadtxt(lines, delimiter=delimiter, usecols=indices, converters=converters, ndmin=1, dtype=fields_dtype, comments=None)
    except ValueError:
        return None
    if len(table) != len(lines):
        return None
    values = np.empty((len(table), len(columns)))
    for j in range(len(columns)):
        column = table[f"f{j}"]
        if j not in text:
            values[:, j] = column
        elif (np.char.str_len(column) >= TEXT_CHARS).any():
            return None
        else:
            values[:, j] = _codes(column, code_of)
    return values


def _codes(texts: np.ndarray, code_of: Callable[[str], float]) -> np.ndarray:
    """The code of each text; one comparison pass per distinct value, since a coded column has few."""
    out = np.empty(len(texts))
    remaining = np.arange(len(texts))
    while remaining.size:
        same = texts[remaining] == texts[remaining[0]]
        out[remaining[same]] = code_of(str(texts[remaining[0]]))
        remaining = remaining[~same]
    return out


def _parse_slow(
    path: Path,
    first_line: int,
    lines: list[str],
    header: list[str],
    columns: Sequence[Column],
    indices: list[int],
    code_of: Callable[[str], float],
    counts: CsvCounts,
    delimiter: str | None = ",",
) -> np.ndarray:
    """The chunk read with the csv module (quotes, thousands separators; ``delimiter`` None: fields
    separated by whitespace, no quoting), raising DataError at the first bad cell."""
    rows = []
    reader = csv.reader(lines, strict=True, delimiter=delimiter or ",")
    for offset, line_text in enumerate(lines):
        line = first_line + offset
        if delimiter is None:
            fields = line_text.split()
        elif line_text.count('"') % 2:
            raise DataError(f"{path}: line {line}: a quoted field does not end on its line (line breaks inside fields are not read)")
        else:
            try:
                fields = next(reader)
            except csv.Error as exc:
                raise DataError(f"{path}: line {line}: not CSV ({exc})") from None
        if len(fields) != len(header):
            hint = " (a comma inside a number? quote the number or write it without separators)" if len(fields) > len(header) else ""
            raise DataError(f"{path}: line {line}: {len(fields)} fields, the header has {len(header)}{hint}")
        row = []
        for column, index in zip(columns, indices):
            text = fields[index].strip()
            if column.kind == "optional_int" and not text:
                row.append(float(NO_LEAD))
                continue
            if column.kind == "code":
                row.append(code_of(text))
                continue
            row.append(_number(path, line, column, text, counts))
        rows.append(row)
    return np.array(rows, np.float64).reshape(len(rows), len(columns))


def _number(path: Path, line: int, column: Column, text: str, counts: CsvCounts) -> float:
    try:
        return float(text)
    except ValueError:
        pass
    if THOUSANDS.fullmatch(text):
        counts.thousands += 1
        return float(text.replace(",", ""))
    hint = " (a decimal comma? write a point)" if "," in text else ""
    raise DataError(f"{path}: line {line}, column {column.name}: {text!r} is not a number{hint}") from None


def _typed(path: Path, first_line: int, values: np.ndarray, columns: Sequence[Column]) -> dict[str, np.ndarray]:
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise DataError(f"{path}: line {first_line + row}, column {columns[col].name}: {values[row, col]} (NaN or inf)")
    out = {}
    for j, column in enumerate(columns):
        value = values[:, j]
        if column.kind != "float":
            fraction = np.flatnonzero(value != np.round(value))
            if fraction.size:
                raise DataError(f"{path}: line {first_line + fraction[0]}, column {column.name}: {value[fraction[0]]} is not an integer")
            value = value.astype(np.int64)
        out[column.name] = value
    return out


def check_ids(path: Path, chunk: TrackChunk, track_column: str = "track_id", lead_column: str = "lead_id") -> None:
    """DataError at the first negative track or lead id, or a vehicle that follows itself."""
    track, leads = chunk.track_id, chunk.lead_id
    negative = np.flatnonzero(track < 0)
    if negative.size:
        raise DataError(
            f"{path}: line {chunk.first_line + negative[0]}, column {track_column}: "
            f"{track[negative[0]]} is negative; track ids are non-negative integers"
        )
    bad = np.flatnonzero((leads < 0) & (leads != NO_LEAD))
    if bad.size:
        raise DataError(f"{path}: line {chunk.first_line + bad[0]}, column {lead_column}: {leads[bad[0]]} is negative")
    itself = np.flatnonzero(leads == track)
    if itself.size:
        raise DataError(
            f"{path}: line {chunk.first_line + itself[0]}, column {lead_column}: vehicle {track[itself[0]]} is its own lead; "
            "write no lead (empty, or 0 in NGSIM and highD) instead"
        )


class TrackChecker:
    """Checks a track table as it streams past: frames increase within a track, every lead appears.

    ``check`` takes one chunk at a time; ``finish`` reports a lead id that no row ever had as its
    ``track_id``. Memory is two dicts of the size of the number of vehicles.
    """

    def __init__(self, path: Path, track_column: str = "track_id", frame_column: str = "frame", lead_column: str = "lead_id") -> None:
        self.path = path
        self.names = (track_column, frame_column, lead_column)
        self.last_frame: dict[int, int] = {}
        self.lead_line: dict[int, int] = {}

    def check(self, chunk: TrackChunk) -> None:
        check_ids(self.path, chunk, self.names[0], self.names[2])
        track, frame = chunk.track_id, chunk.frame
        order = np.argsort(track, kind="stable")
        ids, frames = track[order], frame[order]
        same = ids[1:] == ids[:-1]
        back = np.flatnonzero(same & (frames[1:] <= frames[:-1]))
        if back.size:
            first_bad = int(np.argmin(order[1:][back]))
            self._out_of_order(chunk, int(order[1:][back][first_bad]), int(frames[back][first_bad]))
        first = np.concatenate([[True], ~same])
        for row, tid, f in zip(order[first].tolist(), ids[first].tolist(), frames[first].tolist()):
            last = self.last_frame.get(tid)
            if last is not None and f <= last:
                self._out_of_order(chunk, row, last)
        last_rows = np.concatenate([~same, [True]])
        self.last_frame.update(zip(ids[last_rows].tolist(), frames[last_rows].tolist()))
        leads = chunk.lead_id
        has_lead = np.flatnonzero(leads != NO_LEAD)
        if has_lead.size:
            unique, first_row = np.unique(leads[has_lead], return_index=True)
            for lead, row in zip(unique.tolist(), has_lead[first_row].tolist()):
                self.lead_line.setdefault(lead, chunk.first_line + row)

    def _out_of_order(self, chunk: TrackChunk, row: int, previous: int) -> None:
        tid, f = int(chunk.track_id[row]), int(chunk.frame[row])
        raise DataError(
            f"{self.path}: line {chunk.first_line + row}, column {self.names[1]}: frame {f} of track {tid} "
            f"is not after its previous frame {previous}; frames out of order or repeated "
            "(`followme data import --format tracks` sorts a table by track and frame)"
        )

    def finish(self) -> None:
        missing = [(line, lead) for lead, line in self.lead_line.items() if lead not in self.last_frame]
        if missing:
            line, lead = min(missing)
            raise DataError(
                f"{self.path}: line {line}, column {self.names[2]}: lead id {lead} never appears as a {self.names[0]}"
                f"{f' ({len(missing)} such ids)' if len(missing) > 1 else ''}"
            )


def read_track_chunks(
    table: Path, frame_rate: float, chunk_rows: int = CHUNK_ROWS, sorted_tracks: bool = True, counts: CsvCounts | None = None
) -> Iterator[TrackChunk]:
    """The checked chunks of a track table (``frame`` or ``time`` column); a ``time`` becomes a frame number.

    ``sorted_tracks``: frames must increase within each track down the file and every lead must
    appear as a track (the data set's reader); False checks ids only (the importer sorts and checks).
    """
    header = read_header(table)
    if column_index(header, "frame") is not None:
        time_column = Column("frame", "int")
    elif column_index(header, "time") is not None:
        time_column = Column("time")
    else:
        raise DataError(f"{table}: line 1: missing column frame (or time); the header has {', '.join(header)}")
    columns = [Column("track_id", "int"), time_column, Column("x"), Column("y"), Column("lead_id", "optional_int")]
    checker = TrackChecker(table, frame_column=time_column.name)
    for line, values in read_csv_chunks(table, columns, chunk_rows, counts=counts):
        frame = values[time_column.name]
        if time_column.name == "time":
            frame = _time_to_frame(table, line, frame, frame_rate)
        chunk = TrackChunk(line, values["track_id"], frame, values["x"], values["y"], values["lead_id"])
        if sorted_tracks:
            checker.check(chunk)
        else:
            check_ids(table, chunk)
        yield chunk
    if sorted_tracks:
        checker.finish()


def _time_to_frame(table: Path, first_line: int, time: np.ndarray, frame_rate: float) -> np.ndarray:
    frames = time * frame_rate
    nearest = np.round(frames)
    off = np.flatnonzero(np.abs(frames - nearest) > GRID_TOLERANCE * np.maximum(1.0, np.abs(frames)))
    if off.size:
        raise DataError(f"{table}: line {first_line + off[0]}, column time: {time[off[0]]} s is not on the {frame_rate:g} Hz frame grid")
    return nearest.astype(np.int64)


@dataclass
class Tracks:
    """A whole recording in memory, rows in file order: int64 ``track_id, frame, lead_id`` and float64 ``x, y``, all ``[R]``."""

    track_id: np.ndarray
    frame: np.ndarray
    x: np.ndarray
    y: np.ndarray
    lead_id: np.ndarray

    @classmethod
    def concatenate(cls, chunks: Sequence[TrackChunk]) -> Tracks:
        if not chunks:
            empty = np.zeros(0, np.int64)
            return cls(empty, empty, empty.astype(float), empty.astype(float), empty)
        return cls(*(np.concatenate([getattr(c, name) for c in chunks]) for name in COLUMNS))

    def __len__(self) -> int:
        return len(self.track_id)


def read_tracks(table: Path, info: RecordingInfo | None = None) -> Tracks:
    """The checked recording ``table`` (``NAME.csv``, its sidecar beside it) in memory."""
    info = info or read_sidecar(table)
    return Tracks.concatenate(list(read_track_chunks(table, info.frame_rate)))


class TrackWriter:
    """Writes a track table chunk by chunk; floats are written with Python's shortest round-trip repr."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.rows = 0
        self._handle = open(path, "w", newline="")
        self._handle.write(",".join(COLUMNS) + "\n")

    def write(self, track_id: np.ndarray, frame: np.ndarray, x: np.ndarray, y: np.ndarray, lead_id: np.ndarray) -> None:
        """Append rows; ``lead_id`` ``NO_LEAD`` is written empty."""
        if not len(track_id):
            return
        lead_id = np.asarray(lead_id)
        leads = list(map(str, lead_id.tolist()))
        for row in np.flatnonzero(lead_id == NO_LEAD).tolist():
            leads[row] = ""
        fields = zip(
            map(str, np.asarray(track_id).tolist()),
            map(str, np.asarray(frame).tolist()),
            map(repr, np.asarray(x, np.float64).tolist()),
            map(repr, np.asarray(y, np.float64).tolist()),
            leads,
        )
        self._handle.write("\n".join(map(",".join, fields)) + "\n")
        self.rows += len(track_id)

    def close(self) -> None:
        self._handle.close()

    def __enter__(self) -> TrackWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_recording(table: Path, tracks: Tracks, info: RecordingInfo) -> None:
    """Write ``tracks`` as ``table`` (``NAME.csv``) and its sidecar."""
    with TrackWriter(table) as writer:
        writer.write(tracks.track_id, tracks.frame, tracks.x, tracks.y, tracks.lead_id)
    write_sidecar(table, info)


def recording_from_array(recording: np.ndarray) -> Tracks:
    """A ``[T, N, 5]`` recording (row 0 the ego, row 1 its lead) as tracks: row k is track k at frames 0..T-1.

    Row 0 follows track 1 in every frame; no other row has a lead. Rows in frame order.
    """
    frames, rows = recording.shape[:2]
    track = np.tile(np.arange(rows), frames)
    lead = np.full(track.shape, NO_LEAD)
    lead[track == 0] = 1
    xy = recording[..., :2].reshape(-1, 2)
    return Tracks(track, np.repeat(np.arange(frames), rows), xy[:, 0].copy(), xy[:, 1].copy(), lead)
