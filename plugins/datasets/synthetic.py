"""Synthetic FollowMe-like scenes: a lead on a road grid, an IDM ego following it, optional traffic.

Recordings have the real data's layout: float64 ``[T, N, 5]`` at 10 Hz, x, y in feet (map
frame), then a one-hot class; row 0 the ego, row 1 the lead, rows 2.. other vehicles re-sorted
by distance to the ego in every frame. The simulator is in ``followme_plugins.datasets.simulator``;
here the lead's plan is steady (one cruise speed per condition, on the lane centre), like
FollowMe's; ``synthetic-plans`` varies it. Either data set re-simulates a window under an edited
lead plan (``simulate_window``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from followme_core import Batch, LeadPlan, hookimpl
from followme_core.data.windows import WindowProtocol, cut_lead_plans, windows_from_recordings
from followme_core.errors import OptionError
from followme_core.data.tracks import NO_LEAD, RecordingInfo, Tracks, write_recording
from followme_core.interfaces import Windows
from followme_core.lead_plan import plan_first_frame
from followme_core.scoring.analysis import lead_manoeuvres
from followme_plugins.datasets.base import LeadPlanDataset
from followme_plugins.datasets.simulator.drive import FAMILIES, Drive, Seed, simulate_drive
from followme_plugins.datasets.simulator.driving import CAR_FT, FRAME_RATE, FT_PER_S_PER_MPH
from followme_plugins.datasets.simulator.roads import BLOCK_FT, near_intersection

#: (lead speed in mph, other traffic) of recordings 0, 1, 2, ...: the first two differ in both, four cover all.
CONDITIONS: tuple[tuple[int, bool], ...] = ((30, False), (40, True), (40, False), (30, True))
_SPEEDS_MPH = sorted({speed for speed, _ in CONDITIONS})


def intersection_filter(name: str, recording: np.ndarray, starts: np.ndarray, obs_len: int = 10, block_ft: float = BLOCK_FT) -> np.ndarray:
    """Keep windows whose lead (at t) or ego (at t+obs_len) is near an intersection, like PROTOCOL.md's filter."""
    return near_intersection(recording[starts, 1, :2], block_ft) | near_intersection(recording[starts + obs_len, 0, :2], block_ft)


class SyntheticDataset(LeadPlanDataset):
    """Seeded synthetic recordings generated in memory; observe 1 s, predict the ego 3, 5 or 8 s; feet.

    Recording i of a split alternates lead speed (30 / 40 mph) and traffic as ``CONDITIONS``;
    the splits draw from disjoint seeds. Windows carry the lead's plan and true future.

    Args:
        seed: the base seed; the same seed gives identical recordings.
        num_recordings: recordings in train, val and test.
        duration_s: seconds per recording.
        traffic: give the traffic conditions other cars (False: ego and lead only everywhere).
        block_ft: spacing of the road grid's intersections in feet.
        family: the drivers' law, one of ``simulator.drive.FAMILIES`` (default the class's: "idm-pursuit", or
            "gipps-stanley" for ``synthetic-plans-gipps``); the same seed gives the same roads, plans and noise in both.
        data_options: ``BaseDataset``'s: ``windows``, ``"intersections"`` (near a grid intersection) or ``"all"``
            (every start frame); ``skip_bad_files``, passed to the window builder, like the real data's; ``data_dir``,
            ``cache_dir`` and ``use_cache`` are accepted so the CLI opens every data set with the same options, and
            unused, since generating the windows is faster than reading a cache.
    """

    name = "synthetic"
    #: The lead's plans: "steady" here, "varied" in synthetic-plans.
    plans: ClassVar[str] = "steady"
    #: The drivers' law (``simulator.drive.FAMILIES``) unless the ``family`` option names another.
    default_family: ClassVar[str] = "idm-pursuit"
    #: Steady plans, like FollowMe's: the lane centre, the route's turns, one cruise speed per condition.
    plan_variation = {
        "shift_lateral": (0.0, 0.0),
        "speed_scale": (_SPEEDS_MPH[0] / _SPEEDS_MPH[-1], _SPEEDS_MPH[-1] / _SPEEDS_MPH[0]),
        "turn_radius_scale": (1.0, 1.0),
    }
    frame_rate = FRAME_RATE

    def __init__(
        self,
        seed: int = 0,
        num_recordings: Sequence[int] = (6, 2, 3),
        duration_s: float = 90.0,
        traffic: bool = True,
        block_ft: float = BLOCK_FT,
        family: str | None = None,
        **data_options: Any,
    ) -> None:
        super().__init__(**data_options)
        family = family or self.default_family
        if family not in FAMILIES:
            raise OptionError(f"family: {family!r} is not one of {', '.join(FAMILIES)}")
        self.family = family
        if len(num_recordings) != len(self.splits) or min(num_recordings) < 1:
            raise OptionError(
                f"num_recordings: expected {len(self.splits)} positive counts (train, val, test), got {tuple(num_recordings)}"
            )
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

    def _conditions(self, split: str, index: int) -> tuple[str, int, bool]:
        """Recording ``index`` of ``split``: its name, lead speed (mph) and whether it has traffic."""
        speed, traffic = CONDITIONS[index % len(CONDITIONS)]
        traffic = traffic and self.traffic
        return f"SYN{self.seed}_{split}{index:02d}_{'YES' if traffic else 'NO'}{speed}.npy", speed, traffic

    def _simulate(self, split: str, index: int) -> tuple[str, Drive]:
        name, speed, traffic = self._conditions(split, index)
        seed = (self.seed, self.splits.index(split), index)
        return name, simulate_drive(seed, self.duration_s, speed, traffic, self.block_ft, plans=self.plans, family=self.family)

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

    def windows(self, split: str, horizon: str) -> Windows:
        protocol = self.protocol(horizon)
        window_filter = (
            partial(intersection_filter, obs_len=protocol.obs_len, block_ft=self.block_ft) if self.window_mode == "intersections" else None
        )
        windows = windows_from_recordings(self.recordings(split), protocol, window_filter, self.skip_bad_files)
        batch = replace(windows.batch, lead_plan=self._with_lanes(split, windows.batch))
        conditions = {
            name: (speed, traffic) for name, speed, traffic in (self._conditions(split, i) for i in range(self.num_recordings[split]))
        }
        metadata = {
            "manoeuvre": lead_manoeuvres(batch),
            "traffic": np.array(["YES" if conditions[name][1] else "NO" for name in batch.sources]),
            "lead speed": np.array([f"{conditions[name][0]} mph" for name in batch.sources]),
        }
        return replace(windows, batch=batch.with_metadata(metadata))

    def _with_lanes(self, split: str, batch: Batch) -> LeadPlan:
        """``batch.lead_plan`` with the lane the lead drives in under each plan frame (``LeadPlan.lane``), from the drives."""
        plan = batch.lead_plan
        frames = batch.start_frames[:, None] + batch.obs_len - 1 + np.arange(plan.first_frame, batch.pred_len + 1)
        lane = np.zeros(plan.positions.shape)
        drives = self.drives(split)
        for source in dict.fromkeys(batch.sources):
            rows = np.flatnonzero(np.asarray(batch.sources) == source)
            lane[rows] = drives[source].lane_xy(np.maximum(frames[rows], 0))
        return replace(plan, lane=lane)

    def info(self) -> dict[str, Any]:
        splits: dict[str, Any] = {}
        for split in self.splits:
            recordings = self.recordings(split)
            frames = sum(len(recording) for _, recording in recordings)
            windows = {h: self.windows(split, h).report.to_dict() for h in self.horizons}
            splits[split] = {"files": len(recordings), "minutes": round(frames / self.frame_rate / 60, 1), "windows": windows}
        return {
            "dataset": self.name,
            "root": f"memory (seed {self.seed})",
            "family": self.family,
            "window_mode": self.window_mode,
            "splits": splits,
        }


@hookimpl
def register_datasets(register):
    register("synthetic", SyntheticDataset, description="Seeded synthetic lead-following scenes on a road grid, no download (feet, 10 Hz)")


#: Lane width of the synthetic highway, feet.
HIGHWAY_LANE_FT = 12.0


def highway_tracks(seed: Seed, duration_s: float = 120.0, lanes: int = 3, vehicles_per_lane: int = 8) -> Tracks:
    """One seeded synthetic highway recording as tracks (feet, 10 Hz): platoons on a straight multi-lane road.

    The first vehicle of each lane cruises at 55-70 mph with slow speed waves; every other one
    follows the vehicle ahead in its lane (its ``lead_id``) with a per-driver IDM, and sways a
    little within its lane. Nobody changes lanes. x runs along the road, y across it.
    """
    rng = np.random.default_rng(seed)
    frames = int(round(duration_s * FRAME_RATE))
    dt = 1 / FRAME_RATE
    n = lanes * vehicles_per_lane
    lane = np.repeat(np.arange(lanes), vehicles_per_lane)
    rank = np.tile(np.arange(vehicles_per_lane), lanes)
    cruise = np.repeat(rng.uniform(55, 70, lanes) * FT_PER_S_PER_MPH, vehicles_per_lane)
    desired = cruise * rng.uniform(1.05, 1.25, n)
    headway, accel, brake = rng.uniform(1.0, 2.0, n), rng.uniform(2.5, 4.0, n), rng.uniform(4.0, 6.0, n)
    ahead = np.where(rank > 0, np.arange(n) - 1, -1)
    speed = cruise.copy()
    s = -rank * (CAR_FT + 20.0 + cruise * headway) + rng.uniform(-20, 20, n)
    wave_period, wave_phase = rng.uniform(20, 60, lanes), rng.uniform(0, 2 * math.pi, lanes)
    x = np.empty((frames, n))
    for t in range(frames):
        x[t] = s
        wave = 1 + 0.15 * np.sin(2 * math.pi * t * dt / wave_period + wave_phase)
        target = np.repeat(cruise[::vehicles_per_lane] * wave, vehicles_per_lane)
        free = accel * (1 - (speed / desired) ** 4)
        gap = np.where(ahead >= 0, s[ahead] - s - CAR_FT, np.inf)
        closing = speed - np.where(ahead >= 0, speed[ahead], speed)
        wanted = 20.0 + speed * headway + speed * closing / (2 * np.sqrt(accel * brake))
        acc = np.where(ahead >= 0, free - accel * (np.maximum(wanted, 0) / np.maximum(gap, 1.0)) ** 2, (target - speed) / 2.0)
        new_speed = np.maximum(speed + (acc + 0.2 * rng.standard_normal(n)) * dt, 0.0)
        s = s + (speed + new_speed) / 2 * dt
        speed = new_speed
    times = np.arange(frames)[:, None] * dt
    sway = 0.5 * np.sin(2 * math.pi * times / rng.uniform(8, 20, n) + rng.uniform(0, 2 * math.pi, n))
    y = (lane + 0.5) * HIGHWAY_LANE_FT + sway
    track = np.tile(np.arange(n), frames)
    lead = np.tile(np.where(ahead >= 0, ahead, NO_LEAD), frames)
    return Tracks(track, np.repeat(np.arange(frames), n), x.ravel(), y.ravel(), lead)


def write_highway_tracks(out: str | Path, seed: int = 0, recordings: Sequence[int] = (6, 2, 2), **scene: Any) -> Path:
    """Write synthetic highway recordings in the track format: ``out/{train,val,test}/highway-SEED-SPLIT-NN.csv`` + sidecars.

    ``scene`` goes to ``highway_tracks`` (duration_s, lanes, vehicles_per_lane). Returns ``out``.
    """
    out = Path(out)
    for index, (split, count) in enumerate(zip(("train", "val", "test"), recordings)):
        (out / split).mkdir(parents=True, exist_ok=True)
        for k in range(count):
            table = out / split / f"highway-{seed}-{split}-{k:02d}.csv"
            write_recording(table, highway_tracks((seed, index, k), **scene), RecordingInfo("ft", FRAME_RATE))
    return out
