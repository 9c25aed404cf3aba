"""A data set plugin: vehicle tracks from CSV files, cut into windows.

Layout: ``DATA/{train,val,test}/*.csv``, each file one recording with the header
``frame,vehicle,class,x,y``: integer frames at 10 Hz, a vehicle id, its ``VehicleClass`` (0 the
ego, whose future is predicted; 1 the lead it follows; 2 any other) and its position in feet.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from followme_core import Batch, DataError, DataNotFoundError, Dataset, FilterReport, OptionError, Scene, VehicleClass, Windows

OBS_LEN = 10
STRIDE = 10


def read_tracks(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``positions [T, N, 2]`` (feet, NaN where a vehicle is absent) and ``classes [N]`` of one CSV file,
    vehicles ordered ego, lead, others; DataError names the file and what is wrong."""
    try:
        rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise DataError(f"{path}: not a frame,vehicle,class,x,y table ({exc})") from None
    if rows.shape[1] != 5 or not np.isfinite(rows).all():
        raise DataError(f"{path}: expected 5 finite columns frame,vehicle,class,x,y")
    frames, vehicles = rows[:, 0].astype(int), rows[:, 1].astype(int)
    ids = np.unique(vehicles)
    classes = np.array([int(rows[vehicles == v, 2][0]) for v in ids])
    if not np.isin(classes, list(VehicleClass)).all() or (classes == VehicleClass.EGO).sum() != 1:
        raise DataError(f"{path}: needs exactly one vehicle of class 0 (the ego) and classes 0, 1 or 2")
    order = np.argsort(classes, kind="stable")  # ego first, then the lead, then the others
    column = {int(v): j for j, v in enumerate(ids[order])}
    positions = np.full((frames.max() - frames.min() + 1, len(ids), 2), np.nan)
    positions[frames - frames.min(), [column[v] for v in vehicles]] = rows[:, 3:]
    return positions, classes[order]


def cut_windows(name: str, positions: np.ndarray, classes: np.ndarray, pred_len: int) -> tuple[list[Scene], int]:
    """Scenes every ``STRIDE`` frames where the ego is seen throughout, and the number of start frames tried.

    A window keeps the vehicles seen in all its observed frames; it carries the lead's true future
    (``lead_future``) where a lead is seen throughout.
    """
    starts = range(0, len(positions) - OBS_LEN - pred_len + 1, STRIDE)
    scenes = []
    for start in starts:
        span = positions[start : start + OBS_LEN + pred_len]
        if np.isnan(span[:, 0]).any():
            continue
        seen = ~np.isnan(span[:OBS_LEN]).any(axis=(0, 2))
        lead = np.flatnonzero(classes == VehicleClass.LEAD)
        lead_future = span[OBS_LEN:, lead[0]] if len(lead) and not np.isnan(span[:, lead[0]]).any() else None
        scenes.append(Scene(span[:OBS_LEN, seen], classes[seen], span[OBS_LEN:, 0], name, start, lead_future=lead_future))
    return scenes, len(starts)


class CsvTracksDataset(Dataset):
    """Windows of CSV tracks: observe 1 s, predict 1 or 2 s; feet, 10 Hz.

    Args (the keywords followme passes every data set; ``scene`` only when the user gives one):
        data_dir: the folder holding ``train/``, ``val/``, ``test/`` (a string, or None when not given).
        cache_dir: unused (reading CSVs is fast enough).
        windows: unused: these tracks have no intersection filter, so every window is kept.
        skip_bad_files: skip an unreadable file with a note in the report instead of failing.
    """

    name = "csv-tracks"
    horizons = {"1s": 10, "2s": 20}
    frame_rate = 10.0
    length_unit = "ft"

    def __init__(
        self, data_dir: str | None = None, cache_dir: str | None = None, windows: str = "all", skip_bad_files: bool = False
    ) -> None:
        if data_dir is None:
            raise DataNotFoundError("data set 'csv-tracks' reads --data DIR (a folder of train/, val/, test/ CSV files)")
        self.root = Path(data_dir)
        self.skip_bad_files = skip_bad_files

    def files(self, split: str) -> list[Path]:
        if split not in self.splits:
            raise OptionError(f"split: {split!r} is not one of {', '.join(self.splits)}")
        files = sorted((self.root / split).glob("*.csv"))
        if not files:
            raise DataNotFoundError(f"{self.root / split}: no .csv tracks")
        return files

    def windows(self, split: str, horizon: str) -> Windows:
        pred_len = self.pred_len(horizon)  # OptionError for a horizon not in `horizons`
        report, scenes = FilterReport(), []
        for path, (positions, classes) in report.read_each(self.files(split), read_tracks, self.skip_bad_files):
            kept, tried = cut_windows(path.name, positions, classes, pred_len)
            scenes += kept
            report.candidates += tried
            report.removed["ego_not_seen"] = report.removed.get("ego_not_seen", 0) + tried - len(kept)
        if not scenes:
            raise DataError(f"{self.root / split}: no windows of {OBS_LEN} + {pred_len} frames")
        protocol = {"obs_len": OBS_LEN, "pred_len": pred_len, "stride": STRIDE, "filter": "all"}
        return Windows(Batch.from_scenes(scenes, pred_len), protocol, report)

    def info(self) -> dict[str, Any]:
        splits = {}
        for split in self.splits:
            files = self.files(split)
            frames = sum(len(read_tracks(f)[0]) for f in files)
            windows = {h: self.windows(split, h).report.to_dict() for h in self.horizons}
            splits[split] = {"files": len(files), "minutes": round(frames / self.frame_rate / 60, 1), "windows": windows}
        return {"dataset": self.name, "root": str(self.root), "window_mode": "all", "splits": splits}
