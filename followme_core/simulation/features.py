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
#: nearest segment within ``COARSE_STRIDE`` segments of it.
COARSE_STRIDE = 16
#: Points x coarse vertices compared at once in the projection (bounds its memory to ~16 MB).
_PROJECTION_CHUNK = 2_000_000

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
    of every ``COARSE_STRIDE``-th vertex, then the nearest segment within ``COARSE_STRIDE`` segments of
    it; exact unless another part of the path comes about as near the point (a FollowMe route never
    comes back within 400 ft of itself). The first and last segments extend straight beyond the path's
    ends, so a point behind its start has a negative arc length. Costs O(points x P / stride), not
    O(points x P) as ``geometry.project_onto_path`` does (a whole route has thousands of vertices).
    """
    path = np.asarray(path, float)
    if path.ndim != 2 or path.shape[1] != 2:
        raise ShapeError(f"path: expected [P, 2], got shape {path.shape}")
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9])
    path = path[keep]
    if len(path) < 2:
        raise ValueCheckError("path: the lead does not move, so it has no path to measure along")
    origin = path[0]
    path = path - origin  # map coordinates of thousands of feet lose digits in squared distances
    flat = points.reshape(-1, 2) - origin
    step = np.diff(path, axis=0)  # [S, 2]
    length = np.linalg.norm(step, axis=1)
    arc_at_start = np.concatenate([[0.0], np.cumsum(length)[:-1]])
    coarse_index = np.unique(np.concatenate([np.arange(0, len(path), COARSE_STRIDE), [len(path) - 1]]))
    coarse = path[coarse_index]
    nearest = np.empty(len(flat), np.int64)
    rows = max(1, _PROJECTION_CHUNK // len(coarse))
    coarse_norm = (coarse**2).sum(1)
    for lo in range(0, len(flat), rows):
        chunk = flat[lo : lo + rows]
        nearest[lo : lo + rows] = (coarse_norm[None] - 2 * chunk @ coarse.T).argmin(axis=1)
    segments = len(step)
    segment = np.clip(coarse_index[nearest][:, None] + np.arange(-COARSE_STRIDE, COARSE_STRIDE + 1), 0, segments - 1)  # [M, W]
    seg_step, seg_length = step[segment], length[segment]
    rel = flat[:, None] - path[segment]
    lower = np.where(segment == 0, -np.inf, 0.0)
    upper = np.where(segment == segments - 1, np.inf, 1.0)
    along = np.clip((rel * seg_step).sum(-1) / seg_length**2, lower, upper)
    gap = rel - along[..., None] * seg_step
    squared = (gap**2).sum(-1)
    best = squared.argmin(-1)[:, None]

    def pick(values: np.ndarray) -> np.ndarray:
        return np.take_along_axis(values, best, axis=1)[:, 0]

    arc = pick(arc_at_start[segment] + along * seg_length)
    cross = seg_step[..., 0] * gap[..., 1] - seg_step[..., 1] * gap[..., 0]
    offset = np.sign(pick(cross)) * np.sqrt(pick(squared))
    return arc.reshape(points.shape[:-1]), offset.reshape(points.shape[:-1])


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
        np.full(ego.shape[:-1], np.inf) if others is None or others.shape[1] == 0 else nearest_distance(ego, np.asarray(others, float), others_valid)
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
