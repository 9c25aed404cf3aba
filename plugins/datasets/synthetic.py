"""Synthetic FollowMe-like scenes: a lead on a road grid, an IDM ego following it, optional traffic.

Recordings have the real data's layout: float64 ``[T, N, 5]`` at 10 Hz, x, y in feet (map
frame), then a one-hot class; row 0 the ego, row 1 the lead, rows 2.. other vehicles re-sorted
by distance to the ego in every frame. The simulator is in ``followme_plugins.datasets.simulator``;
here the lead's plan is steady (one cruise speed per condition, on the lane centre), like
FollowMe's; ``synthetic-plans`` varies it. Either data set re-simulates a window under an edited
lead plan (``simulate_window``).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from followme_core import LeadPlan, hookimpl
from followme_core.data.windows import WindowProtocol, cut_lead_plans, windows_from_recordings
from followme_core.errors import OptionError
from followme_core.interfaces import Dataset, Windows
from followme_core.lead_plan import ROUTE, SPACE_TIME, plan_first_frame
from followme_plugins.datasets.simulator.drive import Drive, simulate_drive
from followme_plugins.datasets.simulator.driving import FRAME_RATE
from followme_plugins.datasets.simulator.roads import BLOCK_FT, near_intersection

#: (lead speed in mph, other traffic) of recordings 0, 1, 2, ...: the first two differ in both, four cover all.
CONDITIONS: tuple[tuple[int, bool], ...] = ((30, False), (40, True), (40, False), (30, True))


def intersection_filter(name: str, recording: np.ndarray, starts: np.ndarray, obs_len: int = 10, block_ft: float = BLOCK_FT) -> np.ndarray:
    """Keep windows whose lead (at t) or ego (at t+obs_len) is near an intersection, like PROTOCOL.md's filter."""
    return near_intersection(recording[starts, 1, :2], block_ft) | near_intersection(recording[starts + obs_len, 0, :2], block_ft)


class SyntheticDataset(Dataset):
    """Seeded synthetic recordings generated in memory; observe 1 s, predict the ego 3, 5 or 8 s; feet.

    Recording i of a split alternates lead speed (30 / 40 mph) and traffic as ``CONDITIONS``;
    the splits draw from disjoint seeds. Windows carry the lead's plan and true future.

    Args:
        data_dir, cache_dir, use_cache: accepted so the CLI opens every data set with the same
            options; unused, since generating the windows is faster than reading a cache.
        windows: ``"intersections"`` (near a grid intersection) or ``"all"`` (every start frame).
        skip_bad_files: passed to the window builder, like the real data's.
        seed: the base seed; the same seed gives identical recordings.
        num_recordings: recordings in train, val and test.
        duration_s: seconds per recording.
        traffic: give the traffic conditions other cars (False: ego and lead only everywhere).
        block_ft: spacing of the road grid's intersections in feet.
    """

    name = "synthetic"
    #: The lead's plans: "steady" here, "varied" in synthetic-plans.
    plans: ClassVar[str] = "steady"
    horizons = {"3s": 30, "5s": 50, "8s": 80}
    plan_forms = (SPACE_TIME, ROUTE)
    frame_rate = FRAME_RATE

    def __init__(self, data_dir: str | Path | None = None, cache_dir: str | Path | None = None, windows: str = "intersections",
                 skip_bad_files: bool = False, use_cache: bool = True, seed: int = 0, num_recordings: Sequence[int] = (6, 2, 3),
                 duration_s: float = 90.0, traffic: bool = True, block_ft: float = BLOCK_FT) -> None:
        if windows not in ("intersections", "all"):
            raise OptionError(f"windows: {windows!r} is not one of intersections, all")
        if len(num_recordings) != len(self.splits) or min(num_recordings) < 1:
            raise OptionError(f"num_recordings: expected {len(self.splits)} positive counts (train, val, test), got {tuple(num_recordings)}")
        self.window_mode = windows
        self.skip_bad_files = skip_bad_files
        self.seed = seed
        self.num_recordings = dict(zip(self.splits, num_recordings))
        self.duration_s = duration_s
        self.traffic = traffic
        self.block_ft = block_ft
        self._drives: dict[str, dict[str, Drive]] = {}
        self._recordings: dict[str, list[tuple[str, np.ndarray]]] = {}

    def recordings(self, split: str) -> list[tuple[str, np.ndarray]]:
        """``(name, recording [T, N, 5])`` of every recording in ``split``, generated once."""
        if split not in self._recordings:
            self._recordings[split] = [(name, drive.recording()) for name, drive in self.drives(split).items()]
        return self._recordings[split]

    def drives(self, split: str) -> dict[str, Drive]:
        """Recording name -> the simulated drive behind it, for every recording of ``split``."""
        if split not in self.splits:
            raise OptionError(f"split: {split!r} is not one of {', '.join(self.splits)}")
        if split not in self._drives:
            self._drives[split] = dict(self._simulate(split, i) for i in range(self.num_recordings[split]))
        return self._drives[split]

    def _simulate(self, split: str, index: int) -> tuple[str, Drive]:
        speed, traffic = CONDITIONS[index % len(CONDITIONS)]
        traffic = traffic and self.traffic
        seed = (self.seed, self.splits.index(split), index)
        name = f"SYN{self.seed}_{split}{index:02d}_{'YES' if traffic else 'NO'}{speed}.npy"
        return name, simulate_drive(seed, self.duration_s, speed, traffic, self.block_ft, plans=self.plans)

    def simulate_window(self, source: str, start_frame: int, pred_len: int, lead_plan: LeadPlan | None = None) -> np.ndarray:
        """The ego's true future ``[pred_len, 2]`` (feet) of the window ``(source, start_frame)`` (a Batch's
        ``sources[i]``, ``start_frames[i]``) when the lead drives ``lead_plan`` (one window, reaching frame
        ``pred_len``) instead of its recorded plan: same driver, same seed, same past. Without
        ``lead_plan``, the recorded plan, which reproduces the window's ``future`` exactly.
        """
        split = next((s for s in self.splits if f"_{s}" in source), None)
        drive = self.drives(split).get(source) if split is not None else None
        if drive is None:
            raise OptionError(f"simulate_window: {source!r} is not a recording of data set {self.name!r} (seed {self.seed})")
        protocol = WindowProtocol(pred_len=pred_len, lead_plan_from=plan_first_frame(self.frame_rate), frame_rate=self.frame_rate)
        if lead_plan is None:
            positions, valid, _ = cut_lead_plans(drive.recording(), protocol, np.array([start_frame]))
            lead_plan = LeadPlan(positions, valid, protocol.lead_plan_from, self.frame_rate)
        if lead_plan.pred_len != pred_len:
            raise OptionError(f"simulate_window: the plan reaches frame {lead_plan.pred_len}, the horizon is {pred_len} frames")
        return drive.resimulate(start_frame + protocol.obs_len - 1, lead_plan)

    def protocol(self, horizon: str) -> WindowProtocol:
        return WindowProtocol(pred_len=self.pred_len(horizon), filter=self.window_mode, lead_plan_from=plan_first_frame(self.frame_rate), frame_rate=self.frame_rate)

    def windows(self, split: str, horizon: str) -> Windows:
        protocol = self.protocol(horizon)
        window_filter = partial(intersection_filter, obs_len=protocol.obs_len, block_ft=self.block_ft) if self.window_mode == "intersections" else None
        return windows_from_recordings(self.recordings(split), protocol, window_filter, self.skip_bad_files)

    def info(self) -> dict[str, Any]:
        splits: dict[str, Any] = {}
        for split in self.splits:
            recordings = self.recordings(split)
            frames = sum(len(recording) for _, recording in recordings)
            windows = {h: self.windows(split, h).report.to_dict() for h in self.horizons}
            splits[split] = {"files": len(recordings), "minutes": round(frames / self.frame_rate / 60, 1), "windows": windows}
        return {"dataset": self.name, "root": f"memory (seed {self.seed})", "window_mode": self.window_mode, "splits": splits}


@hookimpl
def register_datasets(register):
    register("synthetic", SyntheticDataset, description="Seeded synthetic lead-following scenes on a road grid, no download (feet, 10 Hz)")
