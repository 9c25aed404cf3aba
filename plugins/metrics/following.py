"""Shared pieces of the metrics of following: lengths in the data's unit, the best sample's error
along and across the true path, and positions projected onto the lead's planned path.

The lead's path is the polyline of ``LeadPlan.positions`` (one point per frame, from where the
lead passed nearest the ego's last observed position; the padding before that repeats the first
valid point, so it adds only zero-length segments at arc length 0).
"""

from __future__ import annotations

import numpy as np

from followme_core import LeadPlan, OptionError, ShapeError
from followme_core.scoring.analysis import along_across, best_sample

#: How many feet one length unit is.
FEET_PER_UNIT = {"ft": 1.0, "m": 1 / 0.3048}
#: Points x path segments handled at once by ``project_onto_path`` (bounds its memory to ~100 MB).
_PROJECTION_CHUNK = 2_000_000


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

    The nearest point is searched over the whole polyline; points beyond either end project onto
    that end (arc length 0 or the path's length).
    """
    start, step = path[:, :-1], np.diff(path, axis=1)  # [B, S, 2]
    length = np.linalg.norm(step, axis=-1)  # [B, S]
    arc_at_start = np.concatenate([np.zeros((len(path), 1)), np.cumsum(length, axis=1)[:, :-1]], axis=1)
    arc, offset = np.empty(points.shape[:2]), np.empty(points.shape[:2])
    rows = max(1, _PROJECTION_CHUNK // max(points.shape[1] * step.shape[1], 1))
    for lo in range(0, len(points), rows):
        w = slice(lo, lo + rows)
        rel = points[w, :, None] - start[w, None]  # [b, M, S, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            along = np.clip((rel * step[w, None]).sum(-1) / (length[w, None] ** 2), 0.0, 1.0)
        along = np.nan_to_num(along)  # zero-length segments project onto their start
        gap = rel - along[..., None] * step[w, None]
        nearest = np.argmin((gap**2).sum(-1), axis=-1)[..., None]  # [b, M, 1]
        pick = lambda a: np.take_along_axis(a, nearest, axis=2)[..., 0]  # noqa: E731
        seg_len = np.broadcast_to(length[w, None], along.shape)
        arc[w] = pick(np.broadcast_to(arc_at_start[w, None], along.shape)) + pick(along) * pick(seg_len)
        cross = step[w, None, :, 0] * gap[..., 1] - step[w, None, :, 1] * gap[..., 0]
        offset[w] = np.sign(pick(cross)) * np.sqrt(pick((gap**2).sum(-1)))
    return arc, offset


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
