"""The FollowMe driving-simulator recordings, windowed as the paper's protocol defines, each
window labelled with its recording's traffic and lead speed and the lead's manoeuvre
(``Batch.metadata``). ``download`` fetches the recordings.

Upstream: https://github.com/abduallahmohamed/FollowMe (folder ``processed/``), MIT licence.
"""

from __future__ import annotations

import re
from dataclasses import replace
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from followme_core import Batch, hookimpl
from followme_core.data.cache import cached_windows
from followme_core.errors import DataError, DataNotFoundError, OptionError
from followme_core.interfaces import Windows
from followme_core.paths import cache_dir, data_candidates
from followme_core.data.recordings import load_recording
from followme_core.data.windows import build_windows
from followme_core.scoring.analysis import lead_manoeuvres
from followme_plugins.datasets.base import LeadPlanDataset

UPSTREAM = "https://github.com/abduallahmohamed/FollowMe"
FILE_PATTERN = "*.daq.csv.npy"
_NAME = re.compile(r"PID(?P<pid>\d+)_NSF_CPS_(?P<traffic>YES|NO)(?P<speed>\d+)_(?P<route>LR|RL)_")


def recording_conditions(name: str) -> dict[str, Any]:
    """Participant, traffic (YES/NO), lead speed (mph) and route (LR/RL) from a recording's name."""
    match = _NAME.search(name)
    if match is None:
        raise DataError(f"{name}: file name does not say the route (_LR_ or _RL_), traffic and speed")
    return {"participant": int(match["pid"]), "traffic": match["traffic"], "speed_mph": int(match["speed"]), "route": match["route"]}


def window_metadata(batch: Batch) -> dict[str, np.ndarray]:
    """``[B]`` labels per window: ``manoeuvre`` ("left turn", "right turn" or "straight", from the
    lead's heading change over the observed and predicted frames), ``traffic`` (YES/NO) and
    ``lead speed`` ("30 mph") from its recording's name."""
    conditions = {name: recording_conditions(name) for name in set(batch.sources)}
    return {
        "manoeuvre": lead_manoeuvres(batch),
        "traffic": np.array([conditions[name]["traffic"] for name in batch.sources]),
        "lead speed": np.array([f"{conditions[name]['speed_mph']} mph" for name in batch.sources]),
    }


def intersection_filter(name: str, recording: np.ndarray, starts: np.ndarray, obs_len: int = 10) -> np.ndarray:
    """PROTOCOL.md's filter: keep windows whose lead (at t) and ego (at t+obs_len) are at an intersection."""
    lx, ly = recording[starts, 1, 0], recording[starts, 1, 1]
    ex, ey = recording[starts + obs_len, 0, 0], recording[starts + obs_len, 0, 1]
    if recording_conditions(name)["route"] == "LR":
        return (
            ((ly > -4374.36) & (ey > -4205.00))
            | ((ly > -1074.42) & (ex < -2395.39))
            | ((lx < -5525.84) & (ex < -5695.27))
            | ((lx < -8825.73) & (ey > -904.95))
            | ((ly > 2225.55) & (ey > 2395.23))
        )
    return (
        ((ly > -4374.36) & (ey > -4205.00))
        | ((ly > -1074.42) & (ex > -8825.60))
        | ((lx > -5695.27) & (ex > -5525.84))
        | ((lx > -996.06) & (ey > -904.95))
        | ((ly > 2225.55) & (ey > 2395.23))
    )


def find_processed_dir(explicit: str | Path | None = None) -> Path:
    """The folder holding ``train/ val/ test/``; DataNotFoundError says where to get it."""
    tried = []
    for how, path in data_candidates("followme", explicit):
        for candidate in (path / "processed", path):
            if all((candidate / split).is_dir() for split in FollowMeDataset.splits):
                return candidate
        tried.append(f"{path} ({how})")
    raise DataNotFoundError(
        f"FollowMe recordings not found in {'; '.join(tried)}. Fetch them with `followme data download` "
        f"(from {UPSTREAM}, folder processed/) or point --data / FOLLOWME_DATA at a copy; "
        "`--dataset synthetic` runs without any download."
    )


class FollowMeDataset(LeadPlanDataset):
    """FollowMe windows: observe 10 frames (1 s at 10 Hz), predict the ego 3, 5 or 8 s ahead; feet.

    Args:
        data_dir: a folder holding ``processed/{train,val,test}`` (or those folders directly).
        cache_dir: where built windows are cached (default: the user cache folder).
        windows: ``"intersections"`` (the paper's protocol) or ``"all"`` (every start frame).
        skip_bad_files: skip a malformed recording with a warning instead of failing.
        use_cache: read and write the window cache.
    """

    name = "followme"
    #: The study's design: every lead drives its route's one path on its lane centre, at 30 or 40 mph; so
    #: the plans differ only in speed, by 30/40 to 40/30, never by a shift or a turn's radius.
    plan_variation = {"shift_lateral": (0.0, 0.0), "speed_scale": (30 / 40, 40 / 30), "turn_radius_scale": (1.0, 1.0)}

    @property
    def root(self) -> Path:
        return find_processed_dir(self._explicit_dir)

    def files(self, split: str) -> list[Path]:
        if split not in self.splits:
            raise OptionError(f"split: {split!r} is not one of {', '.join(self.splits)}")
        files = sorted((self.root / split).glob(FILE_PATTERN))
        if not files:
            raise DataNotFoundError(f"{self.root / split}: no {FILE_PATTERN} recordings")
        return files

    def recordings(self, split: str) -> Iterator[tuple[str, np.ndarray]]:
        for path in self.files(split):
            yield path.name, load_recording(path)

    def windows(self, split: str, horizon: str) -> Windows:
        protocol = self.protocol(horizon)
        files = self.files(split)
        window_filter = intersection_filter if self.window_mode == "intersections" else None

        def build() -> Windows:
            return build_windows(files, protocol, window_filter, self.skip_bad_files)

        if self.use_cache:
            settings = {"dataset": self.name, "split": split, **protocol.to_dict(), "skip_bad_files": self.skip_bad_files}
            windows = cached_windows(cache_dir(self._cache_dir), f"followme-{split}-{horizon}-{self.window_mode}", settings, files, build)
        else:
            windows = build()
        return replace(windows, batch=windows.batch.with_metadata(window_metadata(windows.batch)))

    def plan_group(self, source: str) -> str:
        """Lead speed and route: every driver of a condition had the same lead plan (../shared/data/README.md)."""
        conditions = recording_conditions(source)
        return f"{conditions['speed_mph']} mph {conditions['route']}"

    def info(self) -> dict[str, Any]:
        splits: dict[str, Any] = {}
        for split in self.splits:
            files = self.files(split)
            frames = sum(int(np.load(f, mmap_mode="r", allow_pickle=False).shape[0]) for f in files)
            windows = {h: self.windows(split, h).report.to_dict() for h in self.horizons}
            splits[split] = {"files": len(files), "minutes": round(frames / self.frame_rate / 60, 1), "windows": windows}
        return {"dataset": self.name, "root": str(self.root), "window_mode": self.window_mode, "splits": splits}


@hookimpl
def register_datasets(register):
    register("followme", FollowMeDataset, description="FollowMe simulator recordings, the paper's intersection windows (feet, 10 Hz)")
