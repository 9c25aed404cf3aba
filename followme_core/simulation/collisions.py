"""Collisions: overlap of oriented vehicle boxes (15 x 6 ft, a mid-size car) frame by frame.

Two rectangles overlap unless one of their four edge directions separates them (the separating
axis theorem); touching counts as overlap. A vehicle whose heading is unknown (NaN: one that never
moved, or a replayed "other" row, which the FollowMe recordings re-sort by distance every frame, so
that its differences are not a vehicle's motion) is taken as the disc that circumscribes its box,
which overlaps whatever its box could in any heading. Numpy only.
"""

from __future__ import annotations

import numpy as np

from followme_core.simulation.features import HEADING_MIN_SPEED_FT_S, headings

VEHICLE_LENGTH_FT = 15.0
VEHICLE_WIDTH_FT = 6.0
#: A replayed row whose position jumps further than this between frames (ft) is another vehicle there.
MAX_STEP_FT = 20.0


def boxes_overlap(
    a_xy: np.ndarray,
    a_heading: np.ndarray,
    b_xy: np.ndarray,
    b_heading: np.ndarray,
    length_ft: float = VEHICLE_LENGTH_FT,
    width_ft: float = VEHICLE_WIDTH_FT,
) -> np.ndarray:
    """``bool [..., T]``: whether box a (centre ``a_xy [..., T, 2]`` feet, heading ``a_heading [..., T]`` radians
    of its long side) overlaps box b, both ``length_ft`` x ``width_ft``; the arrays broadcast. A NaN
    heading makes that box its circumscribed disc (radius half the diagonal)."""
    a_xy, b_xy = np.asarray(a_xy, float), np.asarray(b_xy, float)
    a_heading, b_heading = np.asarray(a_heading, float), np.asarray(b_heading, float)
    half_l, half_w = length_ft / 2, width_ft / 2
    radius = float(np.hypot(half_l, half_w))
    dx, dy = b_xy[..., 0] - a_xy[..., 0], b_xy[..., 1] - a_xy[..., 1]
    a_known, b_known = np.isfinite(a_heading), np.isfinite(b_heading)
    ca, sa = np.cos(np.nan_to_num(a_heading)), np.sin(np.nan_to_num(a_heading))
    cb, sb = np.cos(np.nan_to_num(b_heading)), np.sin(np.nan_to_num(b_heading))
    # Both boxes: the centres' offset along each of the four axes against the two boxes' half-extents there.
    cos_d = np.abs(ca * cb + sa * sb)
    sin_d = np.abs(sa * cb - ca * sb)
    long_reach = half_l + half_l * cos_d + half_w * sin_d
    wide_reach = half_w + half_l * sin_d + half_w * cos_d
    boxes = (
        (np.abs(dx * ca + dy * sa) <= long_reach)
        & (np.abs(-dx * sa + dy * ca) <= wide_reach)
        & (np.abs(dx * cb + dy * sb) <= long_reach)
        & (np.abs(-dx * sb + dy * cb) <= wide_reach)
    )
    # One box, one disc: the disc's centre against the box's nearest point.
    a_disc_b = _disc_meets_box(-dx, -dy, cb, sb, half_l, half_w, radius)  # a is the disc
    b_disc_a = _disc_meets_box(dx, dy, ca, sa, half_l, half_w, radius)  # b is the disc
    discs = dx * dx + dy * dy <= (2 * radius) ** 2
    return np.where(a_known & b_known, boxes, np.where(a_known, b_disc_a, np.where(b_known, a_disc_b, discs)))


def _disc_meets_box(
    dx: np.ndarray, dy: np.ndarray, c: np.ndarray, s: np.ndarray, half_l: float, half_w: float, radius: float
) -> np.ndarray:
    """Whether a disc of ``radius`` centred ``(dx, dy)`` from a box's centre meets the box (heading cos ``c``, sin ``s``)."""
    along, across = dx * c + dy * s, -dx * s + dy * c
    out_l = np.maximum(np.abs(along) - half_l, 0.0)
    out_w = np.maximum(np.abs(across) - half_w, 0.0)
    return out_l * out_l + out_w * out_w <= radius * radius


def replayed_headings(xy: np.ndarray, frame_rate: float) -> np.ndarray:
    """``[T, M]`` headings (radians) of replayed rows ``xy [T, M, 2]`` (feet), NaN where a row is not one vehicle
    moving: where it jumps more than ``MAX_STEP_FT`` from the frame before or after, or stands still."""
    step = np.linalg.norm(np.diff(xy, axis=0), axis=-1)  # [T-1, M]
    jump = step > MAX_STEP_FT
    broken = np.zeros(xy.shape[:2], bool)
    broken[1:] |= jump
    broken[:-1] |= jump
    heading = headings(np.swapaxes(xy, 0, 1), frame_rate).T  # held through stops; NaN where it never moved
    speed = np.linalg.norm(np.gradient(xy, 1.0 / frame_rate, axis=0), axis=-1) if len(xy) > 1 else np.zeros(xy.shape[:2])
    return np.where(broken | (speed < HEADING_MIN_SPEED_FT_S), np.nan, heading)


def collisions(
    ego: np.ndarray,
    lead: np.ndarray,
    others: np.ndarray | None,
    frame_rate: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, whether the ego traces ``ego [..., T, 2]`` (feet) overlap the lead ``lead [T, 2]`` and any of the
    replayed ``others [T, M, 2]`` (None: none); ``bool [..., T]`` each. Headings come from the traces
    (``features.headings``), the others' from ``replayed_headings``."""
    ego_heading = headings(ego, frame_rate)
    with_lead = boxes_overlap(ego, ego_heading, lead, headings(lead, frame_rate))
    with_other = np.zeros(ego.shape[:-1], bool)
    if others is not None and others.shape[1]:
        other_heading = replayed_headings(others, frame_rate)
        for m in range(others.shape[1]):
            with_other |= boxes_overlap(ego, ego_heading, others[:, m], other_heading[:, m])
    return with_lead, with_other
