"""Polylines in the plane (numpy, torch-free): arc length along them and projection onto them.

Shared by the lead's plan (``LeadPlan.along``, route resampling), plan edits, the simulator's roads
and the following metrics. Feet, or whatever unit the points are in.
"""

from __future__ import annotations

import numpy as np

#: Points x path vertices handled at once by ``project_onto_path`` (bounds its memory to ~50 MB).
_PROJECTION_CHUNK = 2_000_000
#: Path segments searched on each side of a point's nearest vertex.
_NEIGHBOUR_SEGMENTS = 2


def arc_lengths(xy: np.ndarray) -> np.ndarray:
    """``[..., P]`` length along the polyline ``xy [..., P, 2]`` from its first vertex to each vertex (0 at the first)."""
    step = np.linalg.norm(np.diff(xy, axis=-2), axis=-1)
    return np.concatenate([np.zeros((*step.shape[:-1], 1)), np.cumsum(step, axis=-1)], axis=-1)


def nearest_arc_length(xy: np.ndarray, arc: np.ndarray, point: np.ndarray) -> float:
    """Arc length (ft) of the point of the polyline ``xy [F, 2]`` (arc lengths ``arc [F]``, see ``arc_lengths``) nearest
    ``point [2]``: exact, searched over every segment, clipped to the polyline's ends."""
    if len(xy) < 2:
        return 0.0
    a, d = xy[:-1], np.diff(xy, axis=0)
    length2 = np.maximum((d**2).sum(1), 1e-12)
    t = np.clip(((point - a) * d).sum(1) / length2, 0.0, 1.0)
    distance = np.linalg.norm(a + t[:, None] * d - point, axis=1)
    i = int(distance.argmin())
    return float(arc[i] + t[i] * (arc[i + 1] - arc[i]))


def project_onto_path(points: np.ndarray, path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length ``[B, M]`` along ``path [B, P, 2]`` of each point's nearest path point, and the point's
    signed distance ``[B, M]`` from it (positive left of the direction of travel), for ``points [B, M, 2]``.

    Repeated vertices (a stopped lead, ``LeadPlan``'s padding) are dropped first. The nearest point is
    then searched on the segments next to the vertex nearest each point (``_NEIGHBOUR_SEGMENTS`` on each
    side): exact unless the path passes about as near the point elsewhere, and then off by at most half
    a segment (half a frame's travel). The first and last segments extend straight beyond the path's
    ends, so a point behind its start (an ego the lead has not yet led over that road) has a lateral
    offset from the path's direction there and a negative arc length; one past its end, an arc length
    beyond the path's.
    """
    batch, count = points.shape[:2]
    # Centred on the path's start: squared distances of raw map coordinates (thousands of feet) lose digits.
    origin = path[:, :1]
    (path, kept), points = _distinct_vertices(path - origin), points - origin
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
    lower = np.where(segment == 0, -np.inf, 0.0)
    upper = np.where(segment == kept[:, None, None] - 2, np.inf, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        along = np.nan_to_num(np.clip((rel * seg_step).sum(-1) / seg_length**2, lower, upper))  # zero-length segments: their start
    gap = rel - along[..., None] * seg_step
    squared = (gap**2).sum(-1)
    best = squared.argmin(-1)[..., None]  # [B, M, 1]

    def pick(values: np.ndarray) -> np.ndarray:
        return np.take_along_axis(values, best, axis=2)[..., 0]

    arc = pick(arc_at_start[window, segment] + along * seg_length)
    cross = seg_step[..., 0] * gap[..., 1] - seg_step[..., 1] * gap[..., 0]
    offset = np.sign(pick(cross)) * np.sqrt(pick(squared))
    return arc, offset


def _distinct_vertices(path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``path [B, P, 2]`` without vertices that repeat the one before, as ``[B, P', 2]`` with each row padded
    at its end with copies of its last vertex (the arc length to every kept vertex is unchanged), and the
    number of distinct vertices ``[B]`` of each row."""
    keep = np.concatenate([np.ones((len(path), 1), bool), (np.diff(path, axis=1) != 0).any(-1)], axis=1)  # [B, P]
    order = np.argsort(~keep, axis=1, kind="stable")  # kept vertices first, in their order
    last = keep.sum(1, keepdims=True) - 1
    columns = np.take_along_axis(order, np.minimum(np.arange(max(int(last.max()) + 1, 2)), last), axis=1)
    return np.take_along_axis(path, columns[..., None], axis=1), last[:, 0] + 1
