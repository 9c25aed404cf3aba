"""The synthetic road grid: lane paths through square blocks, turning with arcs; feet.

Roads form a square grid with an intersection every ``block_ft`` feet in x and y; vehicles keep
to the right, ``LANE_FT`` from the centre line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from followme_core.geometry import arc_lengths

BLOCK_FT = 2000.0
LANE_FT = 6.0
CURB_FT = 17.0
#: Centre-line radii of right and left turns; in the right lane they become 74 ft and 116 ft.
RIGHT_RADIUS_FT = 80.0
LEFT_RADIUS_FT = 110.0
STEP_FT = 1.0
INTERSECTION_RADIUS_FT = 400.0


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


def rotate(direction: np.ndarray, turn: int) -> np.ndarray:
    """``direction`` turned 90 degrees left (+1), right (-1), or kept (0)."""
    return np.array([-turn * direction[1], turn * direction[0]]) if turn else direction


def _next_turn(rng: np.random.Generator, node: np.ndarray, step: np.ndarray, visited: set[tuple[int, int]], last: int | None) -> int:
    """Left (+1), right (-1) or straight (0) at ``node``, arriving along ``step`` (feet).

    Never two straights in a row; a turn towards an intersection not yet ``visited`` where one exists.
    """
    choices = [-1, 1] if last == 0 else [-1, 0, 1]
    fresh = [t for t in choices if _key(node + rotate(step, t)) not in visited]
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
        direction = rotate(direction, turn)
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
    s = arc_lengths(xy)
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


def near_intersection(xy: np.ndarray, block_ft: float = BLOCK_FT, radius_ft: float = INTERSECTION_RADIUS_FT) -> np.ndarray:
    """Whether each position ``[..., 2]`` (feet) lies within ``radius_ft`` of a grid intersection."""
    return np.linalg.norm(xy - block_ft * np.round(xy / block_ft), axis=-1) < radius_ft
