"""The synthetic lead's plan: where along its lane it drives (a lateral offset profile) and how fast (a speed
limit profile with stops), steady like FollowMe's virtual lead or varied; feet, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from followme_plugins.datasets.simulator.driving import drive_profile, limit_changes, speed_limit
from followme_plugins.datasets.simulator.roads import Path2D

#: The lead's own driving style: turn lateral acceleration, braking and acceleration (ft/s^2).
LEAD_LATERAL_ACCEL = 8.5
LEAD_BRAKE = 4.5
LEAD_ACCEL = 3.5
#: Length (ft) over which a varied plan moves to a new lateral offset.
OFFSET_RAMP_FT = 120.0
#: A varied lead stays within this many feet of its lane centre.
MAX_OFFSET_FT = 5.0
#: A varied lead cruises at these fractions (lowest, highest) of the condition's cruise speed.
CRUISE_FACTORS = (0.6, 1.3)
#: A varied lead takes a turn this many feet (least, most) wider or tighter than its lane.
TURN_OFFSET_FT = (2.0, 5.0)


@dataclass(frozen=True)
class LeadProgram:
    """The plan of one recording's lead along its lane path.

    Attributes:
        limit: ``[S]`` ft/s, the lead's speed at each path sample (0 where it stops).
        offset: ``[S]`` feet right of the lane centre at each path sample.
        stops: ``(arc ft, seconds)`` where it stands still.
    """

    limit: np.ndarray
    offset: np.ndarray
    stops: tuple[tuple[float, float], ...] = ()

    def drive(self, path: Path2D, start_s: float, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The lead's arc (ft) and speed (ft/s) at ``times``."""
        return drive_profile(path, self.limit, start_s, times, self.stops)

    def offset_at(self, path: Path2D, s: np.ndarray) -> np.ndarray:
        """Feet right of the lane centre at arcs ``s``."""
        return np.interp(s, path.s, self.offset)


def steady_program(path: Path2D, cruise: float) -> LeadProgram:
    """FollowMe's lead: one cruise speed (ft/s), slowing for turns only, on the lane centre."""
    return LeadProgram(speed_limit(path, cruise, LEAD_LATERAL_ACCEL, LEAD_BRAKE, LEAD_ACCEL), np.zeros(len(path.s)))


def varied_program(rng: np.random.Generator, path: Path2D, cruise: float) -> LeadProgram:
    """A lead whose plan varies along the route: cruise speed changes (0.6-1.3 x ``cruise`` every 600-1500 ft),
    stops of 2-6 s before a third of the intersections (and rarely mid-block), lateral offsets of 1.5-4 ft
    for stretches of the lane, and turns taken 2-5 ft wider or tighter."""
    s = path.s
    limit = speed_limit(path, 1.3 * cruise, LEAD_LATERAL_ACCEL, LEAD_BRAKE, LEAD_ACCEL)
    edges = np.cumsum(rng.uniform(600.0, 1500.0, size=int(s[-1] // 600) + 2))
    factors = rng.uniform(*CRUISE_FACTORS, size=edges.size + 1)
    limit = np.minimum(limit, cruise * factors[np.searchsorted(edges, s)])
    stops = [(float(node - rng.uniform(20.0, 60.0)), float(rng.uniform(2.0, 6.0))) for node in path.node_s if rng.uniform() < 0.33]
    stops += [(float(arc), float(rng.uniform(2.0, 5.0))) for arc in rng.uniform(300.0, s[-1], size=rng.poisson(s[-1] / 8000))]
    stops = sorted((arc, seconds) for arc, seconds in stops if 200.0 < arc < s[-1] - 200.0)
    for arc, _ in stops:
        limit[np.searchsorted(s, arc)] = 0.0
    limit = limit_changes(s, limit, LEAD_ACCEL, LEAD_BRAKE)
    offset = np.zeros(len(s))
    start = rng.uniform(0.0, 600.0)
    while start < s[-1]:
        length = rng.uniform(300.0, 800.0)
        offset += rng.choice([-1.0, 1.0]) * rng.uniform(1.5, 4.0) * _plateau(s, start, start + length)
        start += length + rng.uniform(300.0, 1200.0)
    on_turn = np.isfinite(path.radius)
    edges_turn = np.flatnonzero(np.diff(on_turn.astype(int)))
    for begin, end in zip(s[edges_turn[0::2] + 1], s[edges_turn[1::2]]):
        offset += rng.choice([-1.0, 1.0]) * rng.uniform(*TURN_OFFSET_FT) * _plateau(s, begin - 20.0, end + 20.0)
    return LeadProgram(limit, np.clip(offset, -MAX_OFFSET_FT, MAX_OFFSET_FT), tuple(stops))


def _plateau(s: np.ndarray, begin: float, end: float) -> np.ndarray:
    """1 between arcs ``begin`` and ``end``, 0 outside, with smooth ramps of ``OFFSET_RAMP_FT`` feet."""
    rise = np.clip((s - begin + OFFSET_RAMP_FT) / OFFSET_RAMP_FT, 0.0, 1.0)
    fall = np.clip((end + OFFSET_RAMP_FT - s) / OFFSET_RAMP_FT, 0.0, 1.0)
    ramp = np.minimum(rise, fall)
    return ramp * ramp * (3 - 2 * ramp)
