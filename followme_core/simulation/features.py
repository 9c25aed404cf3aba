"""Per-frame features of driven traces, by central differences, and their place on the lead's path.

A trace is ``[..., T, 2]`` positions in feet (map frame) at ``frame_rate`` Hz, one row per frame.
Derivatives are central differences inside the trace and one-sided at its two ends
(``np.gradient``): speed is the norm of the velocity so taken, longitudinal acceleration the rate
of change of that speed, jerk the rate of change of the acceleration, yaw rate that of the
heading of the velocity. The realism scores (``followme_core.simulation.realism``) and the route
measures (``measures``) read these features; nothing else re-derives them. Numpy only.
"""

from __future__ import annotations

import numpy as np

from followme_core.errors import ShapeError, ValueCheckError
from followme_core.geometry import arc_lengths

#: Time gaps divide by the ego's speed floored at this (ft/s), so that a standing ego's gap stays finite.
SPEED_FLOOR_FT_S = 5.0
#: Below this speed (ft/s) a trace has no heading of its own: the heading it last had is held.
HEADING_MIN_SPEED_FT_S = 1.0
#: The path projection first finds the nearest of every ``COARSE_STRIDE``-th path vertex, then the
#: nearest vertex within ``COARSE_STRIDE`` of it.
COARSE_STRIDE = 8
#: Points projected at once: bounds the projection's temporaries (a few MB), whatever the number of traces.
_POINTS_PER_CHUNK = 8192

FEATURES = {
    "speed_ft_s": "speed, the norm of the central-difference velocity (ft/s)",
    "accel_ft_s2": "longitudinal acceleration, the central-difference rate of change of the speed (ft/s^2)",
    "jerk_ft_s3": "jerk, the central-difference rate of change of the longitudinal acceleration (ft/s^3)",
    "yaw_rate_rad_s": "yaw rate, the central-difference rate of change of the velocity's heading (rad/s, left positive)",
    "time_gap_s": "distance to the lead (centre to centre) / own speed floored at 5 ft/s (s)",
    "gap_along_path_ft": "the lead's arc length along its own path minus the ego's (ft; negative: ego ahead)",
    "lateral_offset_ft": "signed offset of the ego from the lead's path (ft, left of the lead's direction positive)",
    "nearest_other_ft": "distance (centre to centre) to the nearest other vehicle (ft; inf where none)",
    "progress_ft": "the ego's arc length along the lead's path, from the lead's first frame (ft)",
}


def velocities(xy: np.ndarray, frame_rate: float) -> np.ndarray:
    """``[..., T, 2]`` ft/s of positions ``xy [..., T, 2]`` (feet): central differences, one-sided at the ends."""
    if xy.shape[-2] < 2:
        raise ShapeError(f"trace: needs at least 2 frames for a velocity, got shape {xy.shape}")
    return np.gradient(xy, 1.0 / frame_rate, axis=-2)


def headings(xy: np.ndarray, frame_rate: float) -> np.ndarray:
    """``[..., T]`` radians of the central-difference velocity of ``xy [..., T, 2]``, unwrapped along T; where
    the trace moves slower than ``HEADING_MIN_SPEED_FT_S`` it keeps the heading it last had (before it first
    moves, the first it has). NaN for a trace that never moves."""
    velocity = velocities(xy, frame_rate)
    heading = np.arctan2(velocity[..., 1], velocity[..., 0])
    moving = np.hypot(velocity[..., 0], velocity[..., 1]) >= HEADING_MIN_SPEED_FT_S
    frames = np.arange(heading.shape[-1])
    last_moving = np.maximum.accumulate(np.where(moving, frames, -1), axis=-1)
    first_moving = np.argmax(moving, axis=-1)[..., None]
    source = np.where(last_moving < 0, first_moving, last_moving)
    held = np.take_along_axis(heading, source, axis=-1)
    held = np.unwrap(held, axis=-1)
    return np.where(moving.any(axis=-1, keepdims=True), held, np.nan)


def project_onto_route(points: np.ndarray, path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length ``[...]`` along the polyline ``path [P, 2]`` (from its first vertex, feet) of the nearest path
    point to each of ``points [..., 2]``, and the point's signed distance ``[...]`` from it (left of the
    path's direction positive).

    Repeated vertices (a lead standing still) are dropped. The search is coarse to fine: the nearest
    of every ``COARSE_STRIDE``-th vertex, the nearest vertex within ``COARSE_STRIDE`` of it, then the
    nearest point of the segments beside that vertex (``geometry.project_onto_path``'s rule, with its
    guarantee: exact unless another part of the path comes about as near the point; a FollowMe route
    never comes back within 400 ft of itself). The first and last segments extend straight beyond the
    path's ends, so a point behind its start has a negative arc length. Costs O(points x P / stride),
    where ``project_onto_path`` costs O(points x P) (a whole route has thousands of vertices).
    """
    path = np.asarray(path, float)
    if path.ndim != 2 or path.shape[1] != 2:
        raise ShapeError(f"path: expected [P, 2], got shape {path.shape}")
    keep = np.concatenate([[True], np.hypot(*np.diff(path, axis=0).T) > 1e-9])
    path = path[keep]
    if len(path) < 2:
        raise ValueCheckError("path: the lead does not move, so it has no path to measure along")
    origin = path[0]
    route = _Route(path - origin)  # map coordinates of thousands of feet lose digits in squared distances
    qx, qy = (points[..., 0] - origin[0]).ravel(), (points[..., 1] - origin[1]).ravel()
    arc, offset = np.empty(len(qx)), np.empty(len(qx))
    for lo in range(0, len(qx), _POINTS_PER_CHUNK):
        chunk = slice(lo, lo + _POINTS_PER_CHUNK)
        arc[chunk], offset[chunk] = route.project(qx[chunk], qy[chunk])
    return arc.reshape(points.shape[:-1]), offset.reshape(points.shape[:-1])


class _Route:
    """A path ``[P, 2]`` (distinct vertices, feet, near the origin) made ready for ``project_onto_route``."""

    def __init__(self, path: np.ndarray) -> None:
        self.path = path
        self.coarse_index = np.unique(np.concatenate([np.arange(0, len(path), COARSE_STRIDE), [len(path) - 1]]))
        # |q - c|^2 - |q|^2 = |c|^2 - 2 q.c, in float32: it only picks the coarse vertex the exact search starts from.
        coarse = path[self.coarse_index].astype(np.float32)
        self.coarse_twice = -2 * coarse.T
        self.coarse_norm = (coarse**2).sum(1)
        self.step = np.diff(path, axis=0)  # segment i joins vertices i and i + 1
        self.length = np.hypot(self.step[:, 0], self.step[:, 1])
        self.arc_at_start = np.concatenate([[0.0], np.cumsum(self.length)[:-1]])

    def project(self, qx: np.ndarray, qy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and signed offset ``[M]`` of the points ``(qx, qy)`` (``[M]`` each)."""
        path, vertices, segments = self.path, len(self.path), len(self.step)
        squared = np.stack([qx, qy], axis=1).astype(np.float32) @ self.coarse_twice
        squared += self.coarse_norm
        nearest = self.coarse_index[squared.argmin(axis=1)]
        # The nearest vertex near the nearest coarse one, then the segments beside it.
        window = np.clip(nearest[:, None] + np.arange(-COARSE_STRIDE, COARSE_STRIDE + 1), 0, vertices - 1)
        vx, vy = path[window, 0] - qx[:, None], path[window, 1] - qy[:, None]
        vertex = np.take_along_axis(window, (vx * vx + vy * vy).argmin(axis=1)[:, None], axis=1)[:, 0]
        segment = np.clip(vertex[:, None] + np.arange(-2, 2), 0, segments - 1)  # [M, 4]
        dx, dy, seg_length = self.step[segment, 0], self.step[segment, 1], self.length[segment]
        rx, ry = qx[:, None] - path[segment, 0], qy[:, None] - path[segment, 1]
        lower = np.where(segment == 0, -np.inf, 0.0)
        upper = np.where(segment == segments - 1, np.inf, 1.0)
        along = np.clip((rx * dx + ry * dy) / seg_length**2, lower, upper)
        gx, gy = rx - along * dx, ry - along * dy
        distance2 = gx * gx + gy * gy
        best = distance2.argmin(axis=1)[:, None]

        def pick(values: np.ndarray) -> np.ndarray:
            return np.take_along_axis(values, best, axis=1)[:, 0]

        arc = pick(self.arc_at_start[segment] + along * seg_length)
        return arc, np.sign(pick(dx * gy - dy * gx)) * np.sqrt(pick(distance2))


def nearest_distance(ego: np.ndarray, others: np.ndarray, others_valid: np.ndarray | None = None) -> np.ndarray:
    """``[..., T]`` feet from each ego position ``ego [..., T, 2]`` to the nearest of ``others [T, M, 2]``
    that is valid (``others_valid [T, M]``, all where None), centre to centre; inf where none is."""
    if others.ndim != 3 or others.shape[0] != ego.shape[-2] or others.shape[2] != 2:
        raise ShapeError(f"others: expected [T, M, 2] with T = {ego.shape[-2]}, got shape {others.shape}")
    valid = np.ones(others.shape[:2], bool) if others_valid is None else np.asarray(others_valid, bool)
    if valid.shape != others.shape[:2]:
        raise ShapeError(f"others_valid: expected shape {others.shape[:2]}, got {valid.shape}")
    lead_shape = ego.shape[:-2]
    flat = ego.reshape(-1, *ego.shape[-2:])
    out = np.empty(flat.shape[:2])
    for i, trace in enumerate(flat):  # one trace at a time: [T, M] temporaries
        distance = np.hypot(trace[:, None, 0] - others[..., 0], trace[:, None, 1] - others[..., 1])
        out[i] = np.where(valid, distance, np.inf).min(axis=1, initial=np.inf)
    return out.reshape(*lead_shape, ego.shape[-2])


def trace_features(
    ego: np.ndarray,
    lead: np.ndarray,
    others: np.ndarray | None = None,
    others_valid: np.ndarray | None = None,
    frame_rate: float = 10.0,
) -> dict[str, np.ndarray]:
    """``FEATURES`` of the ego traces ``ego [..., T, 2]`` following ``lead [T, 2]`` (the lead as driven, same
    frames), with the other vehicles ``others [T, M, 2]`` where ``others_valid [T, M]`` (all valid where None;
    no others: ``nearest_other_ft`` is inf). Each feature ``[..., T]``; feet, seconds.

    The lead's path is the polyline of ``lead``; before the lead's first frame it continues straight
    (``project_onto_route``), so an ego behind where the lead was at frame 0 has a negative progress.
    """
    ego = np.asarray(ego, float)
    lead = np.asarray(lead, float)
    if ego.ndim < 2 or ego.shape[-1] != 2 or lead.shape != ego.shape[-2:]:
        raise ShapeError(f"trace_features: expected ego [..., T, 2] and lead [T, 2] with the same T, got {ego.shape} and {lead.shape}")
    if not (np.isfinite(ego).all() and np.isfinite(lead).all()):
        raise ValueCheckError("trace_features: ego and lead positions must be finite")
    dt = 1.0 / frame_rate
    velocity = velocities(ego, frame_rate)
    speed = np.hypot(velocity[..., 0], velocity[..., 1])
    accel = np.gradient(speed, dt, axis=-1)
    heading = np.nan_to_num(headings(ego, frame_rate))
    distance = np.hypot(ego[..., 0] - lead[:, 0], ego[..., 1] - lead[:, 1])
    progress, lateral = project_onto_route(ego, lead)
    lead_progress = arc_lengths(lead)
    nearest = (
        np.full(ego.shape[:-1], np.inf)
        if others is None or others.shape[1] == 0
        else nearest_distance(ego, np.asarray(others, float), others_valid)
    )
    return {
        "speed_ft_s": speed,
        "accel_ft_s2": accel,
        "jerk_ft_s3": np.gradient(accel, dt, axis=-1),
        "yaw_rate_rad_s": np.gradient(heading, dt, axis=-1),
        "time_gap_s": distance / np.maximum(speed, SPEED_FLOOR_FT_S),
        "gap_along_path_ft": lead_progress - progress,
        "lateral_offset_ft": lateral,
        "nearest_other_ft": nearest,
        "progress_ft": progress,
    }
