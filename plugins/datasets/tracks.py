"""Driving data in the track format (docs/tracks.md): your own recordings, NGSIM, highD.

A window is an ego that follows the same lead through its observed frames (and, with
``lead_through_future``, through the predicted ones), laid out as FollowMe windows are: the ego
in row 0, its lead in row 1, then every other vehicle present in all observed frames whose mean
distance to the ego over them is below the radius, nearest first (``others_order="distance"``)
or by track id (``"track"``, the order a FollowMe recording written as tracks has), padded with
rows of class OTHER. Start frames follow the FollowMe rule within each stretch of consecutive
frames of the ego. Times (observation, stride, horizons) are seconds, converted with the data's
frame rate.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from followme_core import hookimpl
from followme_core.data.cache import cached_window_parts, concatenate_batches, windows_in_memory
from followme_core.errors import DataError, DataNotFoundError, NoWindowsError, OptionError
from followme_core.interfaces import FilterReport, Windows
from followme_core.paths import cache_dir, data_candidates
from followme_core.scene import Batch, VehicleClass
from followme_core.data.tracks import (
    FT_PER_M,
    NO_LEAD,
    Column,
    RecordingInfo,
    Tracks,
    column_index,
    read_csv_chunks,
    read_header,
    read_sidecar,
    read_tracks,
)
from followme_core.data.windows import WindowProtocol, start_frames
from followme_plugins.datasets.base import BaseDataset

#: Optional settings file in the data folder; its keys are the constructor's options.
SETTINGS_FILE = "followme-tracks.json"
SPLIT_BY = ("folder", "recording", "track")
ORDERS = ("distance", "track")
#: Windows gathered before they are handed on as one part (bounds the memory of building).
PART_WINDOWS = 20_000
LEAD_FILTER = "steady lead"


@dataclass(frozen=True)
class TrackWindowSettings:
    """What, beyond the WindowProtocol, decides a tracks data set's windows."""

    others_order: str = "distance"
    max_others: int | None = None
    lead_through_future: bool = False


class TracksDataset(BaseDataset):
    """Windows from a folder of track tables (``NAME.csv`` + ``NAME.json``, docs/tracks.md).

    Args:
        data_dir: the folder; ``train/ val/ test/`` subfolders of it are the splits where present.
        cache_dir, use_cache: where the memory-mapped window cache lives, and whether to use it.
        windows: only ``"all"`` (tracks have no intersection filter).
        skip_bad_files: skip a malformed recording with a warning instead of failing.
        split_by: ``"folder"`` (the subfolders), ``"recording"`` (whole recordings, ranked by a hash
            of their names) or ``"track"`` (a hash of recording and ego track id); default folder
            where the subfolders exist, else recording.
        fractions: train, val, test shares for recording and track splits.
        horizons_s: prediction horizons in seconds; names ``"3s"`` etc.
        observe_s, stride_s: seconds observed, and between start frames (FollowMe: 1 s and 1 s).
        radius_ft: the neighbour radius in feet (converted to the data's unit).
        max_others: keep at most this many other vehicles, the nearest (None: all within the radius).
        others_order: ``"distance"`` or ``"track"``.
        lead_through_future: the ego must follow the same lead through the predicted frames too.

    Options not given here are read from ``followme-tracks.json`` in the data folder, if present.
    """

    name = "tracks"
    window_modes = ("all",)

    def __init__(
        self,
        data_dir: str | Path | None = None,
        cache_dir: str | Path | None = None,
        windows: str = "all",
        skip_bad_files: bool = False,
        use_cache: bool = True,
        **options: Any,
    ) -> None:
        super().__init__(data_dir, cache_dir, windows, skip_bad_files, use_cache)
        self._options = options

    @cached_property
    def root(self) -> Path:
        tried = []
        for how, path in data_candidates("tracks", self._explicit_dir):
            if path.is_dir() and (any(path.glob("*.csv")) or all((path / s).is_dir() for s in self.splits)):
                return path
            tried.append(f"{path} ({how})")
        raise DataNotFoundError(
            f"track tables (NAME.csv + NAME.json) not found in {'; '.join(tried)}; "
            "make them with `followme data import` or point --data at a folder of them"
        )

    @cached_property
    def settings(self) -> dict[str, Any]:
        """The options in effect: the constructor's, then the data folder's settings file, then the defaults."""
        defaults = {
            "split_by": None,
            "fractions": (0.7, 0.15, 0.15),
            "horizons_s": (3.0, 5.0, 8.0),
            "observe_s": 1.0,
            "stride_s": 1.0,
            "radius_ft": 1000.0,
            **asdict(TrackWindowSettings()),
        }
        file = self.root / SETTINGS_FILE
        from_file = {}
        if file.exists():
            try:
                from_file = json.loads(file.read_text())
            except json.JSONDecodeError as exc:
                raise DataError(f"{file}: not JSON ({exc})") from None
        unknown = sorted(set(from_file) - set(defaults)) + sorted(set(self._options) - set(defaults))
        if unknown:
            raise OptionError(f"tracks: unknown option(s) {', '.join(unknown)}; known: {', '.join(defaults)}")
        settings = {**defaults, **from_file, **self._options}
        if settings["split_by"] is None:
            settings["split_by"] = "folder" if all((self.root / s).is_dir() for s in self.splits) else "recording"
        if settings["split_by"] not in SPLIT_BY:
            raise OptionError(f"split_by: {settings['split_by']!r} is not one of {', '.join(SPLIT_BY)}")
        if settings["others_order"] not in ORDERS:
            raise OptionError(f"others_order: {settings['others_order']!r} is not one of {', '.join(ORDERS)}")
        fractions = tuple(float(f) for f in settings["fractions"])
        if len(fractions) != 3 or min(fractions) < 0 or abs(sum(fractions) - 1) > 1e-9:
            raise OptionError(f"fractions: expected three non-negative shares (train, val, test) summing to 1, got {fractions}")
        settings["fractions"] = fractions
        settings["horizons_s"] = tuple(float(h) for h in settings["horizons_s"])
        return settings

    @cached_property
    def tables(self) -> dict[str, list[Path]]:
        """Split -> its track tables (for a track split every split reads all of them)."""
        by = self.settings["split_by"]
        if by == "folder":
            tables = {split: sorted((self.root / split).glob("*.csv")) for split in self.splits}
            for split, files in tables.items():
                if not files:
                    raise DataNotFoundError(f"{self.root / split}: no *.csv track tables")
            return tables
        files = sorted(self.root.glob("*.csv"))
        if by == "track":
            return {split: files for split in self.splits}
        if len(files) < len(self.splits):
            raise DataError(
                f"{self.root}: {len(files)} recording(s) cannot be split by recording into train, val and test; "
                "use split_by=track (followme-tracks.json) or train/ val/ test/ subfolders"
            )
        ranked = sorted(files, key=lambda f: hashlib.sha256(f.stem.encode()).hexdigest())
        _, val_share, test_share = self.settings["fractions"]
        n_val = max(1, round(len(files) * val_share)) if val_share else 0
        n_test = max(1, round(len(files) * test_share)) if test_share else 0
        if n_val + n_test >= len(files):
            raise DataError(f"{self.root}: {len(files)} recordings leave none for train with fractions {self.settings['fractions']}")
        return {"val": sorted(ranked[:n_val]), "test": sorted(ranked[n_val : n_val + n_test]), "train": sorted(ranked[n_val + n_test :])}

    @cached_property
    def recording_info(self) -> RecordingInfo:
        """The unit and frame rate every recording shares; DataError names two that differ."""
        seen: dict[tuple[str, float], Path] = {}
        for files in self.tables.values():
            for table in files:
                info = read_sidecar(table)
                seen.setdefault((info.unit, info.frame_rate), table)
        if len(seen) > 1:
            (a, pa), (b, pb) = list(seen.items())[:2]
            kind = "unit" if a[0] != b[0] else "frame rate"
            raise DataError(
                f"mixed {kind}: {pa} is {a[0]} at {a[1]:g} Hz, {pb} is {b[0]} at {b[1]:g} Hz; "
                "re-import with `followme data import --format tracks --unit ... --frame-rate ...`"
            )
        ((unit, rate),) = seen
        return RecordingInfo(unit, rate)

    @property
    def frame_rate(self) -> float:  # type: ignore[override]
        return self.recording_info.frame_rate

    @property
    def length_unit(self) -> str:  # type: ignore[override]
        return self.recording_info.unit

    @property
    def horizons(self) -> dict[str, int]:  # type: ignore[override]
        return {f"{h:g}s": self._frames(h, "horizon") for h in self.settings["horizons_s"]}

    def _frames(self, seconds: float, what: str) -> int:
        frames = round(seconds * self.frame_rate)
        if frames < 1:
            raise OptionError(f"{what}: {seconds:g} s is less than one frame at {self.frame_rate:g} Hz")
        return frames

    def protocol(self, horizon: str) -> WindowProtocol:
        radius = self.settings["radius_ft"] / (FT_PER_M if self.length_unit == "m" else 1.0)
        return WindowProtocol(
            pred_len=self.pred_len(horizon),
            obs_len=self._frames(self.settings["observe_s"], "observe_s"),
            stride=self._frames(self.settings["stride_s"], "stride_s"),
            neighbour_radius=radius,
            filter="all",
        )

    def _window_settings(self) -> TrackWindowSettings:
        s = self.settings
        return TrackWindowSettings(
            s["others_order"], None if s["max_others"] is None else int(s["max_others"]), bool(s["lead_through_future"])
        )

    def windows(self, split: str, horizon: str) -> Windows:
        try:
            return self._windows(split, horizon)
        except NoWindowsError as exc:
            raise NoWindowsError(f"{self.root}: {split} split at {horizon}: {exc}") from None

    def _windows(self, split: str, horizon: str) -> Windows:
        files = self._files(split)
        protocol = self.protocol(horizon)
        extra = self._window_settings()
        protocol_dict = {
            **protocol.to_dict(),
            **asdict(extra),
            "split_by": self.settings["split_by"],
            "unit": self.length_unit,
            "frame_rate": self.frame_rate,
        }
        keep = self._ego_filter(split)

        def parts(report: FilterReport) -> Iterator[Batch]:
            return dataset_parts(files, protocol, extra, keep, report, self.skip_bad_files)

        if not self.use_cache:
            return windows_in_memory(parts, protocol_dict)
        settings = {
            "dataset": self.name,
            "split": split,
            **protocol_dict,
            "fractions": self.settings["fractions"],
            "skip_bad_files": self.skip_bad_files,
        }
        return cached_window_parts(cache_dir(self._cache_dir), f"tracks-{split}-{horizon}", settings, files, parts, protocol_dict)

    def _files(self, split: str) -> list[Path]:
        if split not in self.splits:
            raise OptionError(f"split: {split!r} is not one of {', '.join(self.splits)}")
        return self.tables[split]

    def _ego_filter(self, split: str) -> EgoSplit | None:
        return EgoSplit(split, self.settings["fractions"], self.splits) if self.settings["split_by"] == "track" else None

    def _window_counts(self, split: str, horizon: str) -> dict[str, Any]:
        """The filter report of ``split`` at ``horizon``; a split without windows counts none and says why."""
        try:
            return self.windows(split, horizon).report.to_dict()
        except NoWindowsError as exc:
            return {**FilterReport().to_dict(), "error": str(exc)}

    def info(self) -> dict[str, Any]:
        splits: dict[str, Any] = {}
        for split in self.splits:
            files = self._files(split)
            minutes = None if self.settings["split_by"] == "track" else round(sum(_frame_span(f) for f in files) / self.frame_rate / 60, 1)
            windows = {h: self._window_counts(split, h) for h in self.horizons}
            splits[split] = {"files": len(files), "minutes": minutes, "windows": windows}
        return {
            "dataset": self.name,
            "root": str(self.root),
            "window_mode": self.window_mode,
            "unit": self.length_unit,
            "frame_rate": self.frame_rate,
            "split_by": self.settings["split_by"],
            "fractions": list(self.settings["fractions"]),
            "splits": splits,
        }


@dataclass(frozen=True)
class EgoSplit:
    """Keeps the egos whose hash of (recording name, track id) falls in ``split``'s share."""

    split: str
    fractions: tuple[float, float, float]
    splits: Sequence[str]

    def __call__(self, recording: str, egos: np.ndarray) -> np.ndarray:
        edges = np.cumsum((0.0, *self.fractions))
        index = list(self.splits).index(self.split)
        draws = np.array([int.from_bytes(hashlib.sha256(f"{recording}:{e}".encode()).digest()[:8], "big") / 2**64 for e in egos.tolist()])
        return (draws >= edges[index]) & (draws < edges[index + 1])


def _frame_span(table: Path) -> int:
    """Frames from a table's first to its last (its ``frame`` column only is read)."""
    column = Column("frame", "int") if column_index(read_header(table), "frame") is not None else Column("time")
    lows, highs = [], []
    for _, values in read_csv_chunks(table, [column]):
        lows.append(values[column.name].min())
        highs.append(values[column.name].max())
    if not lows:
        return 0
    span = max(highs) - min(lows)
    return int(round(span * read_sidecar(table).frame_rate if column.name == "time" else span)) + 1


def dataset_parts(
    files: Sequence[Path],
    protocol: WindowProtocol,
    extra: TrackWindowSettings,
    keep_egos: EgoSplit | None,
    report: FilterReport,
    skip_bad_files: bool = False,
) -> Iterator[Batch]:
    """The windows of every table in ``files``, in Batches of about ``PART_WINDOWS``; ``report`` counts them."""
    pending: list[Batch] = []
    size = 0
    report.removed.setdefault(LEAD_FILTER, 0)
    for table, tracks in report.read_each(files, read_tracks, skip_bad_files):
        for part in recording_windows(table.stem, tracks, protocol, extra, keep_egos, report):
            pending.append(part)
            size += len(part)
            if size >= PART_WINDOWS:
                yield concatenate_batches(pending)
                pending, size = [], 0
    if pending:
        yield concatenate_batches(pending)


def recording_windows(
    name: str, tracks: Tracks, protocol: WindowProtocol, extra: TrackWindowSettings, keep_egos: EgoSplit | None, report: FilterReport
) -> Iterator[Batch]:
    """The windows of one recording, one Batch per stretch of consecutive frames of each ego.

    Window sources are ``"NAME:EGO_TRACK_ID"``; start frames are the data's frame numbers.
    """
    if not len(tracks):
        return
    index = RecordingIndex.build(tracks)
    by_track = np.lexsort((tracks.frame, tracks.track_id))
    ids, starts = np.unique(tracks.track_id[by_track], return_index=True)
    bounds = np.append(starts, len(by_track))
    has_lead = np.array([(tracks.lead_id[by_track[a:b]] != NO_LEAD).any() for a, b in zip(bounds[:-1], bounds[1:])], bool)
    egos = np.flatnonzero(has_lead)
    if keep_egos is not None:
        egos = egos[keep_egos(name, ids[egos])]
    for k in egos.tolist():
        rows = by_track[bounds[k] : bounds[k + 1]]
        frames = tracks.frame[rows]
        breaks = np.flatnonzero(np.diff(frames) != 1) + 1
        for run in np.split(np.arange(len(rows)), breaks):
            rel = start_frames(len(run), protocol)
            if not rel.size:
                continue
            report.candidates += rel.size
            part = _run_windows(int(ids[k]), rows[run], rel, tracks, index, protocol, extra, report)
            if part is not None:
                yield Batch(
                    *part[:4], future=part[4], sources=(f"{name}:{ids[k]}",) * len(part[5]), start_frames=part[5], lead_future=part[6]
                )


#: Recordings with at most this many (frame, track) cells are indexed as one dense grid.
DENSE_CELLS = 4_000_000


@dataclass
class RecordingIndex:
    """Where each vehicle is in each frame of a recording, for cutting many egos' windows from it.

    A small recording (frames x tracks <= ``DENSE_CELLS``) is one grid ``[F, V, 2]`` (NaN where a
    track is absent); a large one (NGSIM's thousands of vehicles) keeps its rows sorted by frame
    and builds each ego's neighbourhood from the rows of its frames.
    """

    first: int
    track_ids: np.ndarray
    grid: np.ndarray | None
    frame_of: np.ndarray
    track_of: np.ndarray
    xy_of: np.ndarray
    offsets: np.ndarray

    @classmethod
    def build(cls, tracks: Tracks) -> RecordingIndex:
        by_frame = np.lexsort((tracks.track_id, tracks.frame))
        frame_of, track_of = tracks.frame[by_frame], tracks.track_id[by_frame]
        xy_of = np.stack([tracks.x, tracks.y], axis=-1)[by_frame]
        first, span = int(frame_of[0]), int(frame_of[-1] - frame_of[0]) + 1
        track_ids = np.unique(track_of)
        grid = None
        if span * len(track_ids) <= DENSE_CELLS:
            grid = np.full((span, len(track_ids), 2), np.nan)
            grid[frame_of - first, np.searchsorted(track_ids, track_of)] = xy_of
        offsets = np.searchsorted(frame_of, np.arange(first, first + span + 1))
        return cls(first, track_ids, grid, frame_of, track_of, xy_of, offsets)

    def near(self, ego: int, f0: int, ego_xy: np.ndarray, leads: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Track ids ``[n]`` (sorted) of the leads and of every vehicle other than ``ego`` within ``radius`` of it in some
        frame of ``f0 .. f0 + len(ego_xy) - 1``, and their positions ``[len(ego_xy), n, 2]`` there (NaN where absent)."""
        if self.grid is not None:
            window = self.grid[f0 - self.first : f0 - self.first + len(ego_xy)]
            with np.errstate(invalid="ignore"):
                close = (np.linalg.norm(window - ego_xy[:, None], axis=-1) < radius).any(axis=0)
            close |= np.isin(self.track_ids, leads)
            close[self.track_ids == ego] = False
            return self.track_ids[close], window[:, close]
        lo, hi = self.offsets[f0 - self.first], self.offsets[f0 - self.first + len(ego_xy)]
        near_track, near_frame, near_xy = self.track_of[lo:hi], self.frame_of[lo:hi] - f0, self.xy_of[lo:hi]
        distance = np.linalg.norm(near_xy - ego_xy[near_frame], axis=-1)
        columns = np.union1d(near_track[distance < radius], leads)
        columns = columns[columns != ego]
        place = np.searchsorted(columns, near_track)
        known = place < len(columns)
        known[known] = columns[place[known]] == near_track[known]
        dense = np.full((len(ego_xy), len(columns), 2), np.nan)
        dense[near_frame[known], place[known]] = near_xy[known]
        return columns, dense


def _run_windows(
    ego: int,
    rows: np.ndarray,
    rel: np.ndarray,
    tracks: Tracks,
    index: RecordingIndex,
    protocol: WindowProtocol,
    extra: TrackWindowSettings,
    report: FilterReport,
):
    """obs, classes, mask, pred_len, future, start frames and (with ``lead_through_future``) the lead's
    future of one ego's windows at run offsets ``rel``, or None when none has a steady lead."""
    obs_len, pred_len = protocol.obs_len, protocol.pred_len
    ego_xy = np.stack([tracks.x[rows], tracks.y[rows]], axis=-1)  # [L, 2]
    leads = tracks.lead_id[rows]
    need = obs_len + (pred_len if extra.lead_through_future else 0)
    lead_windows = np.lib.stride_tricks.sliding_window_view(leads, need)[rel]
    steady = (lead_windows == lead_windows[:, :1]).all(axis=1) & (lead_windows[:, 0] != NO_LEAD)
    columns, dense = index.near(ego, int(tracks.frame[rows[0]]), ego_xy, lead_windows[steady, 0], protocol.neighbour_radius)
    frames = rel[:, None] + np.arange(obs_len)  # [W, T_obs]
    lead_column = np.searchsorted(columns, lead_windows[:, 0])
    lead_column = np.minimum(lead_column, max(len(columns) - 1, 0))
    window = np.arange(len(rel))
    if len(columns):
        lead_frames = rel[:, None] + np.arange(need)
        lead_xy = dense[lead_frames, lead_column[:, None]]  # [W, need, 2]
        steady &= (columns[lead_column] == lead_windows[:, 0]) & ~np.isnan(lead_xy).any(axis=(1, 2))
    else:
        steady[:] = False
    report.removed[LEAD_FILTER] = report.removed.get(LEAD_FILTER, 0) + int((~steady).sum())
    if not steady.any():
        return None
    rel, frames, lead_column, window = rel[steady], frames[steady], lead_column[steady], window[: int(steady.sum())]
    ego_obs = ego_xy[frames]  # [W, T_obs, 2]
    others = dense[frames]  # [W, T_obs, n, 2]
    mean_distance = np.linalg.norm(others - ego_obs[:, :, None], axis=-1).mean(axis=1)  # [W, n]; NaN where absent
    keep = mean_distance < protocol.neighbour_radius
    keep[window, lead_column] = False
    key = np.where(keep, mean_distance, np.inf) if extra.others_order == "distance" else (~keep).astype(float)
    order = np.argsort(key, axis=1, kind="stable")
    count = int(keep.sum(axis=1).max()) if keep.size else 0
    if extra.max_others is not None:
        count = min(count, extra.max_others)
    order = order[:, :count]
    kept = np.take_along_axis(keep, order, axis=1)
    width = 2 + count
    obs = np.zeros((len(rel), obs_len, width, 2))
    obs[:, :, 0] = ego_obs
    obs[:, :, 1] = others[window, :, lead_column]
    obs[:, :, 2:] = np.where(kept[:, None, :, None], np.take_along_axis(others, order[:, None, :, None], axis=2), 0.0)
    mask = np.concatenate([np.ones((len(rel), 2), bool), kept], axis=1)
    classes = np.full(mask.shape, VehicleClass.OTHER, np.int8)
    classes[:, 0], classes[:, 1] = VehicleClass.EGO, VehicleClass.LEAD
    future_frames = rel[:, None] + obs_len + np.arange(pred_len)
    lead_future = dense[future_frames, lead_column[:, None]] if extra.lead_through_future else None
    return obs, classes, mask, pred_len, ego_xy[future_frames], tracks.frame[rows[rel]], lead_future


@hookimpl
def register_datasets(register):
    register("tracks", TracksDataset, description="Your own driving data in the track format: CSV tables per recording (docs/tracks.md)")
