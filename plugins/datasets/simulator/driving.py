"""How the synthetic lead and ego drive: speed limits along a path, the lead's speed profile, the ego's IDM; feet, seconds."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from followme_plugins.datasets.simulator.roads import Path2D
from followme_plugins.datasets.simulator.steering import SteeringTrack, lookahead_ft, pursue

if TYPE_CHECKING:
    from followme_plugins.datasets.simulator.plans import LeadProgram

FRAME_RATE = 10.0
FT_PER_S_PER_MPH = 5280.0 / 3600.0
CAR_FT = 15.0


def speed_limit(path: Path2D, cruise: float, lateral_accel: float, brake: float, accel: float) -> np.ndarray:
    """The fastest speed ``[S]`` in ft/s at each path sample for a driver cruising at ``cruise`` ft/s.

    Turns are taken at ``lateral_accel`` ft/s^2, entered braking at ``brake`` ft/s^2 and left
    accelerating at ``accel`` ft/s^2.
    """
    turn_speed = np.minimum(np.sqrt(lateral_accel * path.radius), cruise)
    on_turn = np.isfinite(path.radius)
    edges = np.flatnonzero(np.diff(on_turn.astype(int)))
    starts, ends = path.s[edges[0::2] + 1], path.s[edges[1::2]]
    v_turn = turn_speed[edges[0::2] + 1]
    before = np.clip(starts[:, None] - path.s, 0, None)
    after = np.clip(path.s - ends[:, None], 0, None)
    approach = np.where(path.s <= starts[:, None], np.sqrt(v_turn[:, None] ** 2 + 2 * brake * before), np.inf)
    leave = np.where(path.s >= ends[:, None], np.sqrt(v_turn[:, None] ** 2 + 2 * accel * after), np.inf)
    inside = np.where((path.s > starts[:, None]) & (path.s < ends[:, None]), v_turn[:, None], np.inf)
    return np.minimum(turn_speed, np.concatenate([approach, leave, inside]).min(axis=0, initial=cruise))


def drive_profile(
    path: Path2D, limit: np.ndarray, start_s: float, times: np.ndarray, stops: tuple[tuple[float, float], ...] = ()
) -> tuple[np.ndarray, np.ndarray]:
    """Arc length (ft) and speed (ft/s) at ``times`` (s) of a vehicle at ``limit`` speed from ``start_s``,
    standing still for ``seconds`` at each ``(arc, seconds)`` of ``stops`` (where ``limit`` reaches 0)."""
    mid_speed = np.maximum((limit[1:] + limit[:-1]) / 2, 1e-3)
    time_at = np.concatenate([[0.0], np.cumsum(np.diff(path.s) / mid_speed)])
    arcs = path.s
    for arc, seconds in sorted(stops, reverse=True):
        # A second sample at the stop's place, reached ``seconds`` later, makes the vehicle stand there.
        at = int(np.searchsorted(arcs, arc))
        arcs, time_at = np.insert(arcs, at, arcs[at]), np.insert(time_at, at, time_at[at])
        time_at[at + 1 :] += seconds
    time_at -= np.interp(start_s, arcs, time_at)
    s = np.interp(times, time_at, arcs)
    speed = np.interp(s, path.s, limit)
    for arc, _seconds in stops:
        at = int(np.searchsorted(arcs, arc))
        speed = np.where((times >= time_at[at]) & (times <= time_at[at + 1]), 0.0, speed)
    return s, speed


def limit_changes(s: np.ndarray, limit: np.ndarray, accel: float, brake: float) -> np.ndarray:
    """``limit`` ``[S]`` (ft/s at arcs ``s``) lowered so that speeding up takes ``accel`` and slowing ``brake`` ft/s^2 at most."""
    v = limit.copy()
    ds = np.diff(s)
    for i in range(len(v) - 1):
        v[i + 1] = min(v[i + 1], math.sqrt(v[i] ** 2 + 2 * accel * ds[i]))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * brake * ds[i]))
    return v


#: The ego's speed at the start of a drive is at most this fraction of its desired speed.
START_SPEED_RATIO = 0.95
#: The shortest look-ahead (ft) of a driver's steering: about a car length, when crawling.
MIN_LOOKAHEAD_FT = 15.0


@dataclass(frozen=True)
class Driver:
    """A driver of the ``idm-pursuit`` family: its IDM and lane-keeping settings; feet and seconds.

    ``preview_s`` and ``lane_keeping`` steer it (``simulator.steering``): it looks ``preview_s`` seconds
    of its speed ahead, and drives ``1 - lane_keeping`` of the lead's offset in the lane.
    """

    desired_speed: float
    headway_s: float
    min_gap_ft: float
    accel: float
    brake: float
    lateral_accel: float
    reaction_s: float
    lane_offset_ft: float
    accel_noise: float
    preview_s: float
    lane_keeping: float

    @classmethod
    def draw(cls, rng: np.random.Generator, cruise: float, steering: np.random.Generator) -> Driver:
        """A driver for a lead cruising at ``cruise`` ft/s; its steering drawn from ``steering``, so that
        adding it left every other draw of ``rng`` (route, noise, traffic) as it was."""
        return cls(
            desired_speed=cruise * rng.uniform(1.15, 1.35),
            headway_s=rng.uniform(2.5, 4.0),
            min_gap_ft=20.0,
            accel=rng.uniform(2.5, 4.0),
            brake=rng.uniform(4.0, 6.0),
            lateral_accel=rng.uniform(7.0, 11.0),
            reaction_s=rng.uniform(0.3, 1.0),
            lane_offset_ft=rng.normal(0.0, 1.2),
            accel_noise=rng.uniform(0.1, 0.4),
            # Drivers preview about a second of road when steering (0.5-1.5 s here); how far a driver follows
            # a lead's line rather than its own lane is not measured anywhere in this project's data.
            preview_s=steering.uniform(0.5, 1.5),
            lane_keeping=steering.uniform(0.2, 0.8),
        )

    def equilibrium_gap(self, speed: float) -> float:
        """IDM's steady bumper-to-bumper gap in feet behind a leader at ``speed`` ft/s (below ``desired_speed``)."""
        return (self.min_gap_ft + speed * self.headway_s) / math.sqrt(1 - (speed / self.desired_speed) ** 4)

    def follow(
        self,
        path: Path2D,
        lead_s: np.ndarray,
        lead_v: np.ndarray,
        noise: np.ndarray,
        start: int = 0,
        prefix: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Its arc length and speed ``[T]`` behind the lead (``follow``)."""
        return follow(path, self, lead_s, lead_v, noise, start, prefix)

    def steer(
        self, path: Path2D, program: LeadProgram, ego_s: np.ndarray, ego_v: np.ndarray, resume: tuple[SteeringTrack, int] | None = None
    ) -> SteeringTrack:
        """The line it drives from arc ``ego_s[0]`` (or from ``resume``, see ``pursue``) to ``ego_s[-1]`` at speeds
        ``ego_v``: pure pursuit of ``1 - lane_keeping`` of the lead's offsets in ``program``."""
        lookahead = lookahead_ft(path, self.preview_s, MIN_LOOKAHEAD_FT, ego_s, ego_v)
        line = (1.0 - self.lane_keeping) * program.offset
        return pursue(path, line, lookahead, max(float(ego_s[0]), 0.0), float(ego_s[-1]), resume)


def follow(
    path: Path2D,
    driver: Driver,
    lead_s: np.ndarray,
    lead_v: np.ndarray,
    noise: np.ndarray,
    start: int = 0,
    prefix: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The ego's arc length and speed ``[T]`` (ft, ft/s): IDM behind the lead, reacting to what it saw ``reaction_s`` ago.

    Its free-road speed follows the path's speed limit for the driver, so it slows for turns itself;
    ``noise`` ``[T]`` ft/s^2 is added to its acceleration. With ``prefix`` (an earlier run's arc and speed),
    frames up to ``start`` are kept and the rest re-run from there: the same inputs give the same floats.
    """
    dt = 1 / FRAME_RATE
    free = speed_limit(path, driver.desired_speed, driver.lateral_accel, driver.brake, driver.accel)
    lag = int(round(driver.reaction_s * FRAME_RATE))
    root_ab = 2 * math.sqrt(driver.accel * driver.brake)
    if prefix is None:
        s, v = np.empty(len(lead_s)), np.empty(len(lead_s))
        # It starts at the lead's speed, but below its own desired speed: at or above it IDM has no steady gap.
        v[0] = min(float(lead_v[0]), START_SPEED_RATIO * driver.desired_speed)
        s[0] = float(lead_s[0]) - CAR_FT - driver.equilibrium_gap(v[0])
    else:
        s, v = prefix[0].copy(), prefix[1].copy()
    for t in range(start, len(lead_s) - 1):
        seen = max(t - lag, 0)
        speed, gap = v[seen], float(lead_s[seen]) - s[seen] - CAR_FT
        wanted = driver.min_gap_ft + speed * driver.headway_s + speed * (speed - float(lead_v[seen])) / root_ab
        v0 = float(np.interp(s[seen], path.s, free))
        a = driver.accel * (1 - (speed / v0) ** 4 - (max(wanted, 0.0) / max(gap, 1.0)) ** 2) + noise[t]
        v[t + 1] = max(v[t] + a * dt, 0.0)
        s[t + 1] = s[t] + (v[t] + v[t + 1]) / 2 * dt
    return s, v


def lateral_wander(rng: np.random.Generator, times: np.ndarray, offset_ft: float) -> np.ndarray:
    """The ego's distance in feet right of the lane centre at ``times`` (s): a bias plus slow sway."""
    periods = rng.uniform(6.0, 30.0, size=3)
    amplitudes = rng.uniform(0.2, 0.8, size=3)
    phases = rng.uniform(0, 2 * math.pi, size=3)
    return offset_ft + (amplitudes * np.sin(2 * math.pi * times[:, None] / periods + phases)).sum(axis=1)
