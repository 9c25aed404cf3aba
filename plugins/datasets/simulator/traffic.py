"""Other traffic of the synthetic scenes: crossing and oncoming cars that never meet the lead or ego, parked cars; feet."""

from __future__ import annotations

import numpy as np

from followme_plugins.datasets.simulator.roads import CURB_FT, LANE_FT, Path2D, rotate

PARKED_CLEAR_FT = 250.0


def other_traffic(rng: np.random.Generator, path: Path2D, times: np.ndarray, lead_s: np.ndarray, ego_s: np.ndarray) -> np.ndarray:
    """Positions ``[T, M, 2]`` in feet of crossing and oncoming cars and of cars parked at the curbs.

    Moving cars drive straight through an intersection of the route at a constant speed, in the
    right lane, passing it at least 4 s before the lead or after the ego, so they never meet them;
    they do not react to anyone. Parked cars stand mid-block, away from intersections.
    """
    passed = int(np.searchsorted(path.node_s, lead_s[-1]))
    lead_time = np.interp(path.node_s[:passed], lead_s, times)
    ego_time = np.interp(path.node_s[:passed], ego_s, times)
    directions, anchors, cross_times = [], [], []
    for k in range(passed):
        across = rotate(path.approach[k], 1)
        # A car heading where the lead leaves would drive along its lane, so only the other ways.
        ways = [u for u in (across, -across, -path.approach[k]) if not np.allclose(u, path.exit[k])]
        for _ in range(rng.integers(1, 4)):
            way = ways[rng.integers(len(ways))]
            before = rng.uniform() < 0.5
            when = lead_time[k] - 4 - rng.uniform(0, 15) if before else ego_time[k] + 4 + rng.uniform(0, 15)
            directions.append(way * rng.uniform(35.0, 55.0))
            anchors.append(path.node_xy[k] + LANE_FT * np.array([way[1], -way[0]]))
            cross_times.append(when)
    velocity, anchor = np.reshape(directions, (-1, 2)), np.reshape(anchors, (-1, 2))
    moving = anchor + velocity * (times[:, None, None] - np.array(cross_times)[None, :, None])
    return np.concatenate([moving, _parked(rng, path, lead_s[-1])[None].repeat(len(times), 0)], axis=1)


def _parked(rng: np.random.Generator, path: Path2D, end_s: float) -> np.ndarray:
    """``[M, 2]`` positions in feet of up to 7 cars at either curb along the route, ``PARKED_CLEAR_FT`` from intersections."""
    candidates = rng.uniform(0, end_s, size=40)
    clear = np.abs(candidates[:, None] - path.node_s).min(axis=1) > PARKED_CLEAR_FT
    spots = candidates[clear][: rng.integers(3, 8)]
    side = rng.choice([-1.0, 1.0], size=spots.size)
    return path.at(spots, side * CURB_FT - LANE_FT)
