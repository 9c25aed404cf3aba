"""ETH and UCY pedestrians, leave-one-scene-out, windowed as Social-GAN / Social-STGCNN do; metres.

Upstream: https://github.com/abduallahmohamed/Social-STGCNN (folder ``datasets/``), MIT licence.
Each text line is ``frame_id  pedestrian_id  x  y`` (metres, world frame), a frame every 0.4 s.

The protocol (../shared/data/eth_ucy/PROTOCOL.md): per file, windows are 20 consecutive
entries of the sorted unique frame ids (8 observed, 12 predicted), stride 1; a pedestrian
belongs to a window if it appears in all 20 frames; a window needs at least 2 of them.

The published numbers take the best of 20 samples per pedestrian, so a window becomes one
Batch row per pedestrian ("pedestrian-window"): that pedestrian in row 0 (class EGO) and the
window's others after it in the file's id order (class OTHER). The framework's best-of-K
ADE/FDE on row 0 is then the protocol's per-pedestrian metric. The pedestrian-windows of one
window share its source and start frame (the window's index in the file's frame list), so they
share the window's sampling key.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from followme_core import hookimpl
from followme_core.errors import DataError, DataNotFoundError, OptionError
from followme_core.interfaces import FilterReport, Windows
from followme_core.paths import data_candidates
from followme_core.scene import Batch, VehicleClass
from followme_plugins.datasets.base import BaseDataset

UPSTREAM = "https://github.com/abduallahmohamed/Social-STGCNN"
ENV_VAR = "FOLLOWME_ETH_UCY_DATA"
SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
OBS_LEN = 8
PRED_LEN = 12
MIN_PEDESTRIANS = 2
DECIMALS = 4
#: The filter's name in reports: windows dropped for having fewer than MIN_PEDESTRIANS pedestrians throughout.
TOO_FEW = "fewer than 2 pedestrians"


def read_tracks(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A file's positions ``[F, P, 2]`` (metres, rounded to 4 decimals; 0 where absent) and presence ``[F, P]``.

    F are the file's sorted unique frame ids, P its pedestrians in ascending id order.
    """
    try:
        rows = np.loadtxt(path, ndmin=2)
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: not a frame/pedestrian/x/y text file ({exc})") from None
    if rows.shape[1] != 4 or not np.isfinite(rows).all():
        raise DataError(f"{path}: expected 4 finite columns (frame, pedestrian, x, y), got shape {rows.shape}")
    frames, frame_index = np.unique(rows[:, 0], return_inverse=True)
    pedestrians, pedestrian_index = np.unique(rows[:, 1], return_inverse=True)
    positions = np.zeros((len(frames), len(pedestrians), 2))
    presence = np.zeros((len(frames), len(pedestrians)), bool)
    positions[frame_index, pedestrian_index] = np.around(rows[:, 2:], DECIMALS)
    presence[frame_index, pedestrian_index] = True
    return positions, presence


def scene_windows(positions: np.ndarray, presence: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The protocol's windows of one file as pedestrian-windows.

    Returns:
        window start index into the frame list ``[R]``, ``obs [R, 8, N, 2]`` (metres, zero padding),
        ``mask [R, N]`` and the row-0 ``future [R, 12, 2]`` (metres): row 0 is the pedestrian-window's
        own pedestrian, the others of its window follow; R pedestrian-windows, N the largest window's
        pedestrian count.
    """
    length = OBS_LEN + PRED_LEN
    starts = np.arange(max(len(positions) - length + 1, 0))
    seen = np.concatenate([np.zeros((1, presence.shape[1]), int), np.cumsum(presence, axis=0)])
    members = (seen[starts + length] - seen[starts]) == length  # [W, P]
    kept = members.sum(1) >= MIN_PEDESTRIANS
    starts, members = starts[kept], members[kept]
    width = int(members.sum(1).max()) if len(starts) else 1
    # Per window, its pedestrians' columns in id order, then other columns (masked below).
    order = np.argsort(~members, axis=1, kind="stable")[:, :width]  # [W, N]
    counts = members.sum(1)
    window_of = np.repeat(np.arange(len(starts)), counts)  # [R]
    own = np.arange(len(window_of)) - np.repeat(np.cumsum(counts) - counts, counts)  # [R] its slot in the window
    # Row layout of pedestrian-window (w, k): slot k first, then slots 0..k-1, k+1..; padding last.
    slots = np.arange(width)[None, :]
    layout = np.where(slots == 0, own[:, None], np.where(slots <= own[:, None], slots - 1, slots))  # [R, N]
    columns = np.take_along_axis(order[window_of], layout, axis=1)
    real = layout < counts[window_of][:, None]
    frames = starts[window_of][:, None] + np.arange(length)  # [R, 20]
    tracks = positions[frames[:, :, None], columns[:, None, :]]  # [R, 20, N, 2]
    tracks = np.where(real[:, None, :, None], tracks, 0.0)
    return starts[window_of], tracks[:, :OBS_LEN], real, tracks[:, OBS_LEN:, 0]


class EthUcyDataset(BaseDataset):
    """ETH/UCY pedestrian-windows of one leave-one-out split: observe 3.2 s, predict 4.8 s; metres, 2.5 Hz.

    Args:
        scene: the held-out scene, one of eth, hotel, univ, zara1, zara2 (train/val are the other four).
        data_dir: the folder holding ``<scene>/{train,val,test}/*.txt``; default ``$FOLLOWME_ETH_UCY_DATA``,
            then ``../shared/data/eth_ucy`` beside the checkout, then the user data folder.
        cache_dir, use_cache: accepted for the CLI; unused, parsing the text files is faster than a cache.
        windows: accepted for the CLI; the standard protocol has no window filter, so both values give the same windows.
        skip_bad_files: skip an unreadable file with a warning instead of failing.
        (All but ``scene`` are ``BaseDataset``'s.)
    """

    name = "eth_ucy"
    window_modes = ("all", "intersections")
    length_unit = "m"
    horizons = {"4.8s": PRED_LEN}
    frame_rate = 2.5

    def __init__(self, scene: str = "zara1", **data_options: Any) -> None:
        super().__init__(**data_options)
        if scene not in SCENES:
            raise OptionError(f"scene: {scene!r} is not one of {', '.join(SCENES)}")
        self.scene = scene

    @property
    def root(self) -> Path:
        tried = []
        for how, path in data_candidates("eth_ucy", self._explicit_dir, env_var=ENV_VAR):
            if all((path / self.scene / split).is_dir() for split in self.splits):
                return path
            tried.append(f"{path} ({how})")
        raise DataNotFoundError(
            f"ETH/UCY splits for scene {self.scene!r} not found in {'; '.join(tried)}. Copy the `datasets/` folder of "
            f"{UPSTREAM} there, or point --data / ${ENV_VAR} at it."
        )

    def files(self, split: str) -> list[Path]:
        if split not in self.splits:
            raise OptionError(f"split: {split!r} is not one of {', '.join(self.splits)}")
        folder = self.root / self.scene / split
        files = sorted(folder.glob("*.txt"))
        if not files:
            raise DataNotFoundError(f"{folder}: no *.txt files")
        return files

    def protocol(self) -> dict[str, Any]:
        return {
            "scene": self.scene,
            "obs_len": OBS_LEN,
            "pred_len": PRED_LEN,
            "stride": 1,
            "min_pedestrians": MIN_PEDESTRIANS,
            "rows": "pedestrian-windows",
            "unit": "m",
        }

    def windows(self, split: str, horizon: str) -> Windows:
        self.pred_len(horizon)
        report = FilterReport()
        parts = []
        for path, (positions, presence) in report.read_each(self.files(split), read_tracks, self.skip_bad_files):
            starts, obs, mask, future = scene_windows(positions, presence)
            candidates = max(len(positions) - OBS_LEN - PRED_LEN + 1, 0)
            report.candidates += candidates
            report.removed[TOO_FEW] = report.removed.get(TOO_FEW, 0) + candidates - len(np.unique(starts))
            if len(starts):
                parts.append((path.name, starts, obs, mask, future))
        if not parts:
            raise DataError(f"{self.root / self.scene / split}: no windows with {MIN_PEDESTRIANS}+ pedestrians")
        width = max(p[2].shape[2] for p in parts)
        obs = np.concatenate([np.pad(p[2], ((0, 0), (0, 0), (0, width - p[2].shape[2]), (0, 0))) for p in parts])
        mask = np.concatenate([np.pad(p[3], ((0, 0), (0, width - p[3].shape[1]))) for p in parts])
        classes = np.full(mask.shape, VehicleClass.OTHER, np.int8)
        classes[:, 0] = VehicleClass.EGO
        sources = tuple(p[0] for p in parts for _ in p[1])
        batch = Batch(obs, classes, mask, PRED_LEN, np.concatenate([p[4] for p in parts]), sources, np.concatenate([p[1] for p in parts]))
        return Windows(batch, self.protocol(), report)

    def info(self) -> dict[str, Any]:
        """Per split: files, minutes, windows (``kept``) with what the filter removed, and pedestrian-windows."""
        splits = {}
        for split in self.splits:
            files = self.files(split)
            frames = sum(len(np.unique(np.loadtxt(f, ndmin=2, usecols=0))) for f in files)
            windows = self.windows(split, "4.8s")
            splits[split] = {
                "files": len(files),
                "minutes": round(frames / self.frame_rate / 60, 1),
                "windows": {"4.8s": windows.report.to_dict()},
                "pedestrian_windows": len(windows.batch),
            }
        return {"dataset": self.name, "scene": self.scene, "root": str(self.root), "window_mode": "all", "unit": "m", "splits": splits}


@hookimpl
def register_datasets(register):
    register("eth_ucy", EthUcyDataset, description="ETH/UCY pedestrians, leave-one-scene-out (option scene; metres, 2.5 Hz)")
