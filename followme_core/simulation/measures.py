"""Route-level following measures of closed-loop rollouts, per candidate (``followme simulate --json``).

Each simulated driver gets one value per measure over the simulated frames (the warm start left
out), from its features (``features.trace_features``) and collisions (``collisions``); a candidate
reports the median and the range (min, max) over its drivers, and, for the flags (lane exit,
collision), how many drivers and what fraction. Lateral deviation is also given per turn of the
lead's path (``plan_edits.find_turns``): over the frames where the driver's progress along the
lead's path lies within the turn. The real driver of the recording is measured the same way
(``recorded_driver``), on the recorded candidate's frames, as the reference a designer compares
with. Feet, seconds; numpy only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from followme_core.errors import ShapeError
from followme_core.plan_edits import find_turns
from followme_core.simulation.collisions import collisions, replayed_others
from followme_core.simulation.features import project_onto_route, trace_features
from followme_core.simulation.rollout import Rollouts
from followme_core.whatif import LANE_WIDTH_FT

#: Per-driver measures, name -> description. Flags (0/1 per driver) are listed in ``FLAGS``.
MEASURES = {
    "time_gap_s": "median over frames of distance to the lead / own speed (floored at 5 ft/s)",
    "distance_gap_ft": "median over frames of the distance to the lead, centre to centre",
    "gap_along_path_ft": "median over frames of the lead's progress along its path minus the driver's",
    "lateral_deviation_ft": "mean over frames of |offset from the lead's path|",
    "closest_approach_ft": "smallest distance to the lead, centre to centre",
    "speed_ft_s": "mean speed",
    "accel_std_ft_s2": "standard deviation over frames of the longitudinal acceleration (central differences)",
    "jerk_std_ft_s3": "standard deviation over frames of the jerk (central differences)",
    "lane_exit_frames": "fraction of frames whose centre is more than half a lane from the lane's centre (the recorded lead path)",
    "lane_exit": "1 if the driver's centre ever leaves the lane (more than half a lane from the recorded lead path)",
    "collision_lead": "1 if the driver's 15 x 6 ft box ever overlaps the lead's",
    "collision_other": "1 if the driver's box ever overlaps a replayed other vehicle's",
}
FLAGS = ("lane_exit", "collision_lead", "collision_other")


@dataclass(frozen=True)
class CandidateMeasures:
    """One candidate's measures: ``per_driver`` name -> ``[D]`` values (``MEASURES``), ``turns`` one entry per
    turn of the lead's path with its place (``start_ft``, ``end_ft`` along the path, ``heading_change_deg``)
    and ``lateral_deviation_ft [D]`` (NaN for a driver that never got there)."""

    label: str
    edits: Mapping[str, float]
    per_driver: Mapping[str, np.ndarray]
    turns: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the summary over drivers of each measure, overall and per turn."""
        return {
            "label": self.label,
            "edits": dict(self.edits),
            "drivers": int(len(next(iter(self.per_driver.values())))),
            "overall": {name: summarise(name, values) for name, values in self.per_driver.items()},
            "turns": [
                {
                    **{k: v for k, v in turn.items() if k != "lateral_deviation_ft"},
                    "lateral_deviation_ft": summarise("", turn["lateral_deviation_ft"]),
                }
                for turn in self.turns
            ],
        }


def summarise(name: str, values: np.ndarray) -> dict[str, float | int]:
    """``{"count", "fraction"}`` of drivers for a flag, else ``{"median", "min", "max"}`` over the drivers that have a value."""
    values = np.asarray(values, float)
    if name in FLAGS:
        return {"count": int(values.sum()), "fraction": float(values.mean())}
    finite = values[np.isfinite(values)]
    if not finite.size:
        return {"median": float("nan"), "min": float("nan"), "max": float("nan")}
    return {"median": float(np.median(finite)), "min": float(finite.min()), "max": float(finite.max())}


def driver_measures(
    ego: np.ndarray,
    lead: np.ndarray,
    lane: np.ndarray,
    others: np.ndarray | None,
    warm_frames: int,
    frame_rate: float,
    lane_width_ft: float = LANE_WIDTH_FT,
) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    """``MEASURES`` ``[D]`` of traces ``ego [D, T, 2]`` (feet) behind ``lead [T, 2]`` in the lane whose centre is the
    path ``lane [F, 2]``, with replayed ``others [T, M, 2]`` (or None), over frames ``warm_frames`` on; and
    the per-turn lateral deviation of the lead's turns."""
    if ego.ndim != 3 or lead.shape != ego.shape[1:]:
        raise ShapeError(f"driver measures: expected ego [D, T, 2] and lead [T, 2], got {ego.shape} and {lead.shape}")
    replayed = None if others is None else replayed_others(others, frame_rate)
    features = trace_features(ego, lead, others, None if replayed is None else replayed[1], frame_rate)
    with_lead, with_other = collisions(ego, lead, others, frame_rate, replayed)
    _, from_lane = project_onto_route(ego, lane)
    sim = slice(warm_frames, None)
    distance = np.hypot(ego[..., 0] - lead[:, 0], ego[..., 1] - lead[:, 1])[:, sim]
    lateral = features["lateral_offset_ft"][:, sim]
    outside = np.abs(from_lane[:, sim]) > lane_width_ft / 2
    per_driver = {
        "time_gap_s": np.median(features["time_gap_s"][:, sim], axis=1),
        "distance_gap_ft": np.median(distance, axis=1),
        "gap_along_path_ft": np.median(features["gap_along_path_ft"][:, sim], axis=1),
        "lateral_deviation_ft": np.abs(lateral).mean(axis=1),
        "closest_approach_ft": distance.min(axis=1),
        "speed_ft_s": features["speed_ft_s"][:, sim].mean(axis=1),
        "accel_std_ft_s2": features["accel_ft_s2"][:, sim].std(axis=1),
        "jerk_std_ft_s3": features["jerk_ft_s3"][:, sim].std(axis=1),
        "lane_exit_frames": outside.mean(axis=1),
        "lane_exit": outside.any(axis=1).astype(float),
        "collision_lead": with_lead[:, sim].any(axis=1).astype(float),
        "collision_other": with_other[:, sim].any(axis=1).astype(float),
    }
    progress = features["progress_ft"][:, sim]
    turns = []
    for turn in find_turns(lead):
        inside = (progress >= turn.start) & (progress <= turn.end)
        with np.errstate(invalid="ignore"):
            deviation = np.where(inside, np.abs(lateral), 0.0).sum(axis=1) / inside.sum(axis=1)
        turns.append(
            {
                "start_ft": turn.start,
                "end_ft": turn.end,
                "heading_change_deg": turn.heading_change_degrees,
                "lateral_deviation_ft": deviation,
            }
        )
    return per_driver, turns


def rollout_measures(rollouts: Rollouts, recording: np.ndarray, lane_width_ft: float = LANE_WIDTH_FT) -> list[CandidateMeasures]:
    """``CandidateMeasures`` of each candidate of ``rollouts``, made on ``recording [T_rec, N, 5]`` (its others are
    replayed, and its lead's recorded path is the lane's centre for every candidate: an edit moves the route,
    not the road)."""
    others = _others(rollouts, recording)
    lane = recording[:, 1, :2]
    out = []
    for c in range(rollouts.candidates):
        per_driver, turns = driver_measures(
            rollouts.ego[c], rollouts.lead[c], lane, others, rollouts.warm_frames, rollouts.frame_rate, lane_width_ft
        )
        out.append(CandidateMeasures(rollouts.labels[c], rollouts.edits[c], per_driver, turns))
    return out


def recorded_driver_measures(rollouts: Rollouts, recording: np.ndarray, lane_width_ft: float = LANE_WIDTH_FT) -> CandidateMeasures:
    """The real driver's ``CandidateMeasures`` (one driver) over the same frames, behind the recorded lead."""
    lead = recording[rollouts.frames, 1, :2]
    per_driver, turns = driver_measures(
        recording[None, rollouts.frames, 0, :2],
        lead,
        recording[:, 1, :2],
        _others(rollouts, recording),
        rollouts.warm_frames,
        rollouts.frame_rate,
        lane_width_ft,
    )
    return CandidateMeasures("recorded driver", {}, per_driver, turns)


def _others(rollouts: Rollouts, recording: np.ndarray) -> np.ndarray | None:
    return recording[rollouts.frames, 2:, :2] if recording.shape[1] > 2 else None


@dataclass(frozen=True)
class Simulation:
    """What ``api.simulate`` returns: the ``rollouts``, each candidate's measures and the real driver's."""

    rollouts: Rollouts
    candidates: list[CandidateMeasures]
    recorded_driver: CandidateMeasures
    #: ``[F, 2]`` the lead's recorded path over the whole recording (the route), feet.
    route: np.ndarray
    lane_width_ft: float = LANE_WIDTH_FT
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (``followme simulate --json``; NaN stays NaN here, the CLI prints it as null)."""
        r = self.rollouts
        return {
            "recording": r.recording,
            "frames": {"first": int(r.frames[0]), "last": int(r.frames[-1]), "warm": r.warm_frames},
            "frame_rate": r.frame_rate,
            "drivers": r.drivers,
            "replan_s": r.replan_frames / r.frame_rate,
            "seed": self.seed,
            "model": r.model,
            "lane_width_ft": self.lane_width_ft,
            "units": {"length": "ft", "time": "s"},
            "measures": dict(MEASURES),
            "recorded_driver": self.recorded_driver.to_dict(),
            "candidates": [c.to_dict() for c in self.candidates],
        }
