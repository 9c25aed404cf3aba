"""Synthetic FollowMe-like scenes: a lead on a road grid, an IDM ego following it, optional traffic.

Recordings have the real data's layout: float64 ``[T, N, 5]`` at 10 Hz, x, y in feet (map
frame), then a one-hot class; row 0 the ego, row 1 the lead, rows 2.. other vehicles re-sorted
by distance to the ego in every frame. Roads form a square grid with an intersection every
``block_ft`` feet in x and y; vehicles keep to the right, ``LANE_FT`` from the centre line.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from followme_core import hookimpl
from followme_core.errors import OptionError
from followme_core.interfaces import Dataset, Windows
from followme_core.data.windows import WindowProtocol, windows_from_recordings

FRAME_RATE = 10.0
FT_PER_S_PER_MPH = 5280.0 / 3600.0
BLOCK_FT = 2000.0
LANE_FT = 6.0
CURB_FT = 17.0
CAR_FT = 15.0
#: Centre-line radii of right and left turns; in the right lane they become 74 ft and 116 ft.
RIGHT_RADIUS_FT = 80.0
LEFT_RADIUS_FT = 110.0
STEP_FT = 1.0
INTERSECTION_RADIUS_FT = 400.0
PARKED_CLEAR_FT = 250.0
#: (lead speed in mph, other traffic) of recordings 0, 1, 2, ...: the first two differ in both, four cover all.
CONDITIONS: tuple[tuple[int, bool], ...] = ((30, False), (40, True), (40, False), (30, True))

Seed = int | Sequence[int]


@dataclass(frozen=True)
class Path2D:
    """A lane path sampled every ~``STEP_FT`` feet of arc length.

    Attributes:
        s: arc length ``[S]`` in feet along the lane.
        xy: lane positions ``[S, 2]`` in feet.
        heading: direction of travel ``[S]`` in radians, unwrapped.
        radius: turn radius of the lane ``[S]`` in feet, ``inf`` on straights.
        node_s: arc length ``[K]`` at which the path passes each intersection.
        node_xy: the intersections' centres ``[K, 2]`` in feet.
        approach: unit direction of travel ``[K, 2]`` entering each intersection.
        exit: unit direction of travel ``[K, 2]`` leaving each intersection.
    """

    s: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    radius: np.ndarray
    node_s: np.ndarray
    node_xy: np.ndarray
    approach: np.ndarray
    exit: np.ndarray

    def at(self, s: np.ndarray, lateral: np.ndarray | float = 0.0) -> np.ndarray:
        """Positions ``[..., 2]`` in feet at arc lengths ``s``, ``lateral`` feet right of the lane."""
        heading = np.interp(s, self.s, self.heading)
        x = np.interp(s, self.s, self.xy[:, 0]) + lateral * np.sin(heading)
        y = np.interp(s, self.s, self.xy[:, 1]) - lateral * np.cos(heading)
        return np.stack([x, y], axis=-1)


def _rotate(direction: np.ndarray, turn: int) -> np.ndarray:
    """``direction`` turned 90 degrees left (+1), right (-1), or kept (0)."""
    return np.array([-turn * direction[1], turn * direction[0]]) if turn else direction


def _next_turn(rng: np.random.Generator, node: np.ndarray, step: np.ndarray, visited: set[tuple[int, int]], last: int | None) -> int:
    """Left (+1), right (-1) or straight (0) at ``node``, arriving along ``step`` (feet).

    Never two straights in a row; a turn towards an intersection not yet ``visited`` where one exists.
    """
    choices = [-1, 1] if last == 0 else [-1, 0, 1]
    fresh = [t for t in choices if _key(node + _rotate(step, t)) not in visited]
    return int(rng.choice(fresh or choices))


def _key(node: np.ndarray) -> tuple[int, int]:
    return int(round(node[0])), int(round(node[1]))


def build_route(rng: np.random.Generator, length_ft: float, block_ft: float = BLOCK_FT) -> Path2D:
    """A right-lane route through the grid at least ``length_ft`` feet long, turning with arcs.

    It starts mid-block, 0.5 to 0.9 blocks before its first intersection, heading in a random
    compass direction.
    """
    direction = np.array([(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)][rng.integers(4)])
    node = block_ft * rng.integers(-3, 4, size=2).astype(float)
    lead_in = rng.uniform(0.5, 0.9) * block_ft
    radii = {-1: RIGHT_RADIUS_FT, 0: 0.0, 1: LEFT_RADIUS_FT}
    visited = {_key(node - block_ft * direction), _key(node)}
    turn = _next_turn(rng, node, block_ft * direction, visited, None)
    # Centre-line pieces as (length ft, curvature 1/ft); an arc of radius r starts r before a node.
    pieces: list[tuple[float, float]] = [(lead_in - radii[turn], 0.0)]
    node_centre_s, nodes, approach, exits = [], [], [], []
    travelled = pieces[0][0]
    for _ in range(int(length_ft // block_ft) + 2):
        nodes.append(node)
        approach.append(direction)
        radius = radii[turn]
        if turn:
            arc = radius * math.pi / 2
            pieces.append((arc, turn / radius))
            node_centre_s.append(travelled + arc / 2)
            travelled += arc
        else:
            node_centre_s.append(travelled)
        direction = _rotate(direction, turn)
        exits.append(direction)
        node = node + block_ft * direction
        visited.add(_key(node))
        turn = _next_turn(rng, node, block_ft * direction, visited, turn)
        following = block_ft - radius - radii[turn]
        pieces.append((following, 0.0))
        travelled += following
    start_heading = math.atan2(*approach[0][::-1])
    start = nodes[0] - lead_in * approach[0]
    centre, heading, curvature, steps = _integrate(pieces, start, start_heading)
    offset = LANE_FT * np.stack([np.sin(heading), -np.cos(heading)], axis=-1)
    xy = centre + offset
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    # The right lane is outside a left turn and inside a right one.
    with np.errstate(divide="ignore"):
        lane_radius = np.where(curvature == 0, np.inf, 1 / np.abs(curvature) + LANE_FT * np.sign(curvature))
    node_index = np.searchsorted(steps, node_centre_s)
    return Path2D(s, xy, heading, lane_radius, s[node_index], np.array(nodes), np.array(approach), np.array(exits))


def _integrate(pieces: list[tuple[float, float]], start: np.ndarray, heading0: float) -> tuple[np.ndarray, ...]:
    """Centre-line samples of ``pieces``: positions ``[S, 2]``, headings, curvatures and arc lengths ``[S]``."""
    lengths = np.array([p[0] for p in pieces])
    kappas = np.array([p[1] for p in pieces])
    counts = np.maximum(np.ceil(lengths / STEP_FT).astype(int), 1)
    step = np.repeat(lengths / counts, counts)
    kappa = np.repeat(kappas, counts)
    turned = np.cumsum(kappa * step)
    mid_heading = heading0 + turned - kappa * step / 2
    moves = step[:, None] * np.stack([np.cos(mid_heading), np.sin(mid_heading)], axis=-1)
    centre = start + np.concatenate([[[0.0, 0.0]], np.cumsum(moves, axis=0)])
    heading = heading0 + np.concatenate([[0.0], turned])
    # A sample's curvature is the one of the step leaving it, so arcs start at their first sample.
    curvature = np.concatenate([kappa, [0.0]])
    steps = np.concatenate([[0.0], np.cumsum(step)])
    return centre, heading, curvature, steps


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


def drive_profile(path: Path2D, limit: np.ndarray, start_s: float, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length (ft) and speed (ft/s) at ``times`` (s) of a vehicle at ``limit`` speed from ``start_s``."""
    mid_speed = np.maximum((limit[1:] + limit[:-1]) / 2, 1e-3)
    time_at = np.concatenate([[0.0], np.cumsum(np.diff(path.s) / mid_speed)])
    time_at -= np.interp(start_s, path.s, time_at)
    s = np.interp(times, time_at, path.s)
    return s, np.interp(s, path.s, limit)


@dataclass(frozen=True)
class Driver:
    """The ego driver's IDM and lane-keeping settings; feet and seconds."""

    desired_speed: float
    headway_s: float
    min_gap_ft: float
    accel: float
    brake: float
    lateral_accel: float
    reaction_s: float
    lane_offset_ft: float
    accel_noise: float

    @classmethod
    def draw(cls, rng: np.random.Generator, cruise: float) -> Driver:
        return cls(
            desired_speed=cruise * rng.uniform(1.15, 1.35), headway_s=rng.uniform(2.5, 4.0), min_gap_ft=20.0,
            accel=rng.uniform(2.5, 4.0), brake=rng.uniform(4.0, 6.0), lateral_accel=rng.uniform(7.0, 11.0),
            reaction_s=rng.uniform(0.3, 1.0), lane_offset_ft=rng.normal(0.0, 1.2), accel_noise=rng.uniform(0.1, 0.4),
        )

    def equilibrium_gap(self, speed: float) -> float:
        """IDM's steady bumper-to-bumper gap in feet behind a leader at ``speed`` ft/s."""
        return (self.min_gap_ft + speed * self.headway_s) / math.sqrt(1 - (speed / self.desired_speed) ** 4)


def follow(path: Path2D, driver: Driver, lead_s: np.ndarray, lead_v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The ego's arc length ``[T]`` in feet: IDM behind the lead, reacting to what it saw ``reaction_s`` ago.

    Its free-road speed follows the path's speed limit for the driver, so it slows for turns itself.
    """
    dt = 1 / FRAME_RATE
    free = speed_limit(path, driver.desired_speed, driver.lateral_accel, driver.brake, driver.accel)
    lag = int(round(driver.reaction_s * FRAME_RATE))
    noise = driver.accel_noise * rng.standard_normal(len(lead_s))
    root_ab = 2 * math.sqrt(driver.accel * driver.brake)
    s = np.empty(len(lead_s))
    v = np.empty(len(lead_s))
    v[0] = float(lead_v[0])
    s[0] = float(lead_s[0]) - CAR_FT - driver.equilibrium_gap(v[0])
    for t in range(len(lead_s) - 1):
        seen = max(t - lag, 0)
        speed, gap = v[seen], float(lead_s[seen]) - s[seen] - CAR_FT
        wanted = driver.min_gap_ft + speed * driver.headway_s + speed * (speed - float(lead_v[seen])) / root_ab
        v0 = float(np.interp(s[seen], path.s, free))
        a = driver.accel * (1 - (speed / v0) ** 4 - (max(wanted, 0.0) / max(gap, 1.0)) ** 2) + noise[t]
        v[t + 1] = max(v[t] + a * dt, 0.0)
        s[t + 1] = s[t] + (v[t] + v[t + 1]) / 2 * dt
    return s


def lateral_wander(rng: np.random.Generator, times: np.ndarray, offset_ft: float) -> np.ndarray:
    """The ego's distance in feet right of the lane centre at ``times`` (s): a bias plus slow sway."""
    periods = rng.uniform(6.0, 30.0, size=3)
    amplitudes = rng.uniform(0.2, 0.8, size=3)
    phases = rng.uniform(0, 2 * math.pi, size=3)
    return offset_ft + (amplitudes * np.sin(2 * math.pi * times[:, None] / periods + phases)).sum(axis=1)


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
        across = _rotate(path.approach[k], 1)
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


def simulate_recording(
    seed: Seed, duration_s: float = 90.0, lead_speed_mph: float = 30.0, traffic: bool = True,
    block_ft: float = BLOCK_FT, noise_ft: float = 0.005,
) -> np.ndarray:
    """One seeded recording ``[T, N, 5]`` (T = 10 Hz frames over ``duration_s`` seconds); feet.

    The lead cruises at ``lead_speed_mph`` through the grid, turning left or right or crossing
    at each intersection, slowing for turns. The ego follows along the same lane with a per-driver
    IDM, reaction lag and lateral offset, plus ``noise_ft`` feet of position jitter. With
    ``traffic``, rows 2.. hold crossing, oncoming and parked cars sorted by distance to the ego.
    """
    rng = np.random.default_rng(seed)
    times = np.arange(int(round(duration_s * FRAME_RATE))) / FRAME_RATE
    cruise = lead_speed_mph * FT_PER_S_PER_MPH
    driver = Driver.draw(rng, cruise)
    start_gap = CAR_FT + driver.equilibrium_gap(cruise)
    path = build_route(rng, start_gap + cruise * duration_s + 2 * block_ft, block_ft)
    lead_s, lead_v = drive_profile(path, speed_limit(path, cruise, lateral_accel=8.5, brake=4.5, accel=3.5), start_gap, times)
    ego_s = follow(path, driver, lead_s, lead_v, rng)
    ego = path.at(ego_s, lateral_wander(rng, times, driver.lane_offset_ft)) + noise_ft * rng.standard_normal((len(times), 2))
    vehicles = [ego[:, None], path.at(lead_s)[:, None]]
    if traffic:
        others = other_traffic(rng, path, times, lead_s, ego_s)
        order = np.argsort(np.linalg.norm(others - ego[:, None], axis=-1), axis=1, kind="stable")
        vehicles.append(np.take_along_axis(others, order[..., None], axis=1))
    xy = np.concatenate(vehicles, axis=1)
    classes = np.zeros(xy.shape[:2] + (3,))
    classes[:, 0, 0] = classes[:, 1, 1] = 1.0
    classes[:, 2:, 2] = 1.0
    return np.concatenate([xy, classes], axis=-1)


def near_intersection(xy: np.ndarray, block_ft: float = BLOCK_FT, radius_ft: float = INTERSECTION_RADIUS_FT) -> np.ndarray:
    """Whether each position ``[..., 2]`` (feet) lies within ``radius_ft`` of a grid intersection."""
    return np.linalg.norm(xy - block_ft * np.round(xy / block_ft), axis=-1) < radius_ft


def intersection_filter(name: str, recording: np.ndarray, starts: np.ndarray, obs_len: int = 10, block_ft: float = BLOCK_FT) -> np.ndarray:
    """Keep windows whose lead (at t) or ego (at t+obs_len) is near an intersection, like PROTOCOL.md's filter."""
    return near_intersection(recording[starts, 1, :2], block_ft) | near_intersection(recording[starts + obs_len, 0, :2], block_ft)


class SyntheticDataset(Dataset):
    """Seeded synthetic recordings generated in memory; observe 1 s, predict the ego 3, 5 or 8 s; feet.

    Recording i of a split alternates lead speed (30 / 40 mph) and traffic as ``CONDITIONS``;
    the splits draw from disjoint seeds.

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
    horizons = {"3s": 30, "5s": 50, "8s": 80}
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
        self._recordings: dict[str, list[tuple[str, np.ndarray]]] = {}

    def recordings(self, split: str) -> list[tuple[str, np.ndarray]]:
        """``(name, recording [T, N, 5])`` of every recording in ``split``, generated once."""
        if split not in self.splits:
            raise OptionError(f"split: {split!r} is not one of {', '.join(self.splits)}")
        if split not in self._recordings:
            self._recordings[split] = [self._simulate(split, i) for i in range(self.num_recordings[split])]
        return self._recordings[split]

    def _simulate(self, split: str, index: int) -> tuple[str, np.ndarray]:
        speed, traffic = CONDITIONS[index % len(CONDITIONS)]
        traffic = traffic and self.traffic
        seed = (self.seed, self.splits.index(split), index)
        name = f"SYN{self.seed}_{split}{index:02d}_{'YES' if traffic else 'NO'}{speed}.npy"
        return name, simulate_recording(seed, self.duration_s, speed, traffic, self.block_ft)

    def protocol(self, horizon: str) -> WindowProtocol:
        return WindowProtocol(pred_len=self.pred_len(horizon), filter=self.window_mode)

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
