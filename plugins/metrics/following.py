"""Shared pieces of the metrics of following: lengths in the data's unit, the best sample's error
along and across the true path, and positions projected onto the lead's planned path.

The lead's path is the polyline of ``LeadPlan.positions`` (one point per frame, from where the
lead passed nearest the ego's last observed position; the padding before that repeats the first
valid point, so it adds only zero-length segments at arc length 0).
"""

from __future__ import annotations

import numpy as np

from followme_core import LeadPlan, OptionError, ShapeError
from followme_core.scoring.analysis import along_across
from followme_core.scoring.displacement import best_sample

#: How many feet one length unit is.
FEET_PER_UNIT = {"ft": 1.0, "m": 1 / 0.3048}
#: Points x path vertices handled at once by ``project_onto_path`` (bounds its memory to ~50 MB).
_PROJECTION_CHUNK = 2_000_000
#: Path segments searched on each side of a point's nearest vertex.
_NEIGHBOUR_SEGMENTS = 2


def feet_in_unit(feet: float, unit: str) -> float:
    """``feet`` expressed in ``unit`` ("ft" or "m"); OptionError for another unit."""
    if unit not in FEET_PER_UNIT:
        raise OptionError(f"length unit {unit!r}: this metric knows {', '.join(FEET_PER_UNIT)}")
    return feet / FEET_PER_UNIT[unit]


def best_sample_track_errors(samples: np.ndarray, truth: np.ndarray, last_observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``[B, T]`` along-track and ``[B, T]`` cross-track (left positive) error of the best-of-K sample (lowest ADE)
    of ``samples [B, K, T, 2]``: its error against ``truth [B, T, 2]`` split along the true path's local direction,
    the direction from the true position one step before (``last_observed [B, 2]`` for the first step) to this one."""
    return along_across(best_sample(samples, truth) - truth, truth, last_observed)


def project_onto_path(points: np.ndarray, path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length ``[B, M]`` along ``path [B, P, 2]`` of each point's nearest path point, and the point's
    signed distance ``[B, M]`` from it (positive left of the direction of travel), for ``points [B, M, 2]``.

    Repeated vertices (a stopped lead, ``LeadPlan``'s padding) are dropped first. The nearest point is
    then searched on the segments next to the vertex nearest each point (``_NEIGHBOUR_SEGMENTS`` on each
    side): exact unless the path passes about as near the point elsewhere, and then off by at most half
    a segment (half a frame's travel). Points beyond either end project onto that end (arc length 0 or
    the path's length).
    """
    batch, count = points.shape[:2]
    # Centred on the path's start: squared distances of raw map coordinates (thousands of feet) lose digits.
    origin = path[:, :1]
    path, points = _distinct_vertices(path - origin), points - origin
    step = np.diff(path, axis=1)  # [B, S, 2]
    length = np.linalg.norm(step, axis=-1)  # [B, S]
    arc_at_start = np.concatenate([np.zeros((batch, 1)), np.cumsum(length, axis=1)[:, :-1]], axis=1)
    nearest = np.empty((batch, count), np.int64)
    rows = max(1, _PROJECTION_CHUNK // max(count * path.shape[1], 1))
    for lo in range(0, batch, rows):
        w = slice(lo, lo + rows)
        # |p - v|^2 - |p|^2 = |v|^2 - 2 p.v: one matrix product per chunk of windows.
        squared = (path[w] ** 2).sum(-1)[:, None, :] - 2 * points[w] @ path[w].transpose(0, 2, 1)
        nearest[w] = squared.argmin(-1)
    # Segment i joins vertices i and i + 1.
    segment = np.clip(nearest[..., None] + np.arange(-_NEIGHBOUR_SEGMENTS, _NEIGHBOUR_SEGMENTS), 0, step.shape[1] - 1)  # [B, M, C]
    window = np.arange(batch)[:, None, None]
    seg_step, seg_length = step[window, segment], length[window, segment]
    rel = points[:, :, None] - path[window, segment]  # [B, M, C, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        along = np.nan_to_num(np.clip((rel * seg_step).sum(-1) / seg_length**2, 0.0, 1.0))  # zero-length segments: their start
    gap = rel - along[..., None] * seg_step
    squared = (gap**2).sum(-1)
    best = squared.argmin(-1)[..., None]  # [B, M, 1]

    def pick(values: np.ndarray) -> np.ndarray:
        return np.take_along_axis(values, best, axis=2)[..., 0]

    arc = pick(arc_at_start[window, segment] + along * seg_length)
    cross = seg_step[..., 0] * gap[..., 1] - seg_step[..., 1] * gap[..., 0]
    offset = np.sign(pick(cross)) * np.sqrt(pick(squared))
    return arc, offset


def _distinct_vertices(path: np.ndarray) -> np.ndarray:
    """``path [B, P, 2]`` without vertices that repeat the one before, as ``[B, P', 2]`` with each row padded
    at its end with copies of its last vertex; the arc length to every kept vertex is unchanged."""
    keep = np.concatenate([np.ones((len(path), 1), bool), (np.diff(path, axis=1) != 0).any(-1)], axis=1)  # [B, P]
    order = np.argsort(~keep, axis=1, kind="stable")  # kept vertices first, in their order
    last = keep.sum(1, keepdims=True) - 1
    columns = np.take_along_axis(order, np.minimum(np.arange(max(int(last.max()) + 1, 2)), last), axis=1)
    return np.take_along_axis(path, columns[..., None], axis=1)


def lead_arrival_time(plan: LeadPlan, arc: np.ndarray) -> np.ndarray:
    """``[B, M]`` time in seconds (relative to the ego's last observed frame) at which the lead's plan first
    reached arc length ``arc [B, M]`` along its path, interpolated between frames; clamped to the plan's span."""
    path = plan.positions
    travelled = np.concatenate([np.zeros((len(path), 1)), np.cumsum(np.linalg.norm(np.diff(path, axis=1), axis=-1), axis=1)], axis=1)
    seconds = (plan.first_frame + np.arange(path.shape[1])) / plan.frame_rate  # [P]
    arc = np.clip(arc, 0.0, travelled[:, -1:])
    # The first valid frame at or past ``arc``; the one before it is valid and strictly short of it, so a stop never divides by zero.
    first_valid = plan.valid.argmax(axis=1)[:, None]
    after = np.clip((travelled[:, None, :] < arc[..., None]).sum(-1), first_valid + 1, path.shape[1] - 1)  # [B, M]
    before_arc = np.take_along_axis(travelled, after - 1, axis=1)
    after_arc = np.take_along_axis(travelled, after, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.nan_to_num(np.clip((arc - before_arc) / (after_arc - before_arc), 0.0, 1.0))
    return seconds[after - 1] + fraction / plan.frame_rate


def check_plan(plan: LeadPlan, samples: np.ndarray) -> None:
    """ShapeError unless ``plan`` covers the B windows and T steps of ``samples [B, K, T, 2]``."""
    if not isinstance(plan, LeadPlan):
        raise ShapeError(f"lead_plan: expected a LeadPlan, got {type(plan).__name__}")
    if len(plan) != samples.shape[0] or plan.pred_len != samples.shape[2]:
        raise ShapeError(f"lead_plan: {len(plan)} windows reaching frame {plan.pred_len}, samples {samples.shape[0]} windows of {samples.shape[2]} steps")
