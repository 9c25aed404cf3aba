"""Geometry along the lead's route shared by the route-using predictors (numpy; feet, frames)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from followme_core import Batch, LeadRoute, OptionError


@dataclass(frozen=True)
class RouteSampling:
    """How a route predictor reads the lead's plan: its path resampled every ``spacing_ft`` feet, ``points`` points."""

    spacing_ft: float
    points: int

    def route(self, batch: Batch, predictor_name: str, plan_form: str) -> LeadRoute:
        """``batch.lead_route``; OptionError naming ``predictor_name`` and its ``plan_form`` when the windows carry no plan."""
        route = batch.lead_route(self.spacing_ft, self.points)
        if route is None:
            raise OptionError(f"predictor {predictor_name!r} needs the lead's plan ({plan_form}), which these windows do not carry")
        return route

    def lane_offsets(self, batch: Batch, route: LeadRoute) -> np.ndarray | None:
        """``[B, S]`` feet left of the lane of each point of ``route`` (``lane_offsets``), or None where the
        plan names no lane (``LeadPlan.lane``: the plan drives its lane's centre)."""
        plan = batch.lead_plan
        if plan is None or plan.lane is None:
            return None
        return lane_offsets(route, plan.lane_plan().route(self.spacing_ft, self.points, start=batch.last_ego_position))

    def settings(self) -> dict[str, Any]:
        """``spacing_ft`` and ``points``, for the predictor's ``describe``."""
        return {"spacing_ft": self.spacing_ft, "points": self.points}


def ego_step(batch: Batch, frames: int) -> np.ndarray:
    """``[B, 2]`` the ego's mean per-frame displacement (feet per frame) over its last ``frames`` observed frames."""
    ego = batch.obs[:, :, 0]
    frames = max(1, min(frames, batch.obs_len - 1))
    return (ego[:, -1] - ego[:, -1 - frames]) / frames


def _unit(vector: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(vector, axis=-1, keepdims=True)
    return np.where(norm > 1e-9, vector / np.maximum(norm, 1e-12), fallback)


def route_frame(route: LeadRoute, fallback_heading: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-window route geometry: unit tangents ``[B, S, 2]`` of each segment (the last repeated), the
    valid length ``[B]`` in feet, and the last valid point ``[B, 2]``.

    A route of one valid point (a lead that stood still) points along ``fallback_heading`` ``[B, 2]``.
    """
    fallback = _unit(fallback_heading, np.array([1.0, 0.0]))
    count = route.valid.sum(axis=1)
    segments = np.diff(route.path, axis=1)
    index = np.arange(segments.shape[1])
    # Invalid segments (past the end) and zero-length ones take the last valid tangent.
    last_valid = np.clip(count - 2, 0, None)
    last_tangent = _unit(segments[np.arange(len(route)), last_valid], fallback)
    last_tangent = np.where((count >= 2)[:, None], last_tangent, fallback)
    tangents = np.where((index[None] < (count - 1)[:, None])[..., None], _unit(segments, last_tangent[:, None]), last_tangent[:, None])
    tangents = np.concatenate([tangents, tangents[:, -1:]], axis=1)
    length = route.spacing * (count - 1)
    end = route.path[np.arange(len(route)), count - 1]
    return tangents, length, end


def along_route(route: LeadRoute, arc: np.ndarray, lateral: np.ndarray | float, fallback_heading: np.ndarray) -> np.ndarray:
    """Positions ``[B, ..., 2]`` feet at arc lengths ``arc [B, ...]`` (feet from the route's first point) and
    ``lateral`` feet left of the route; past its end the route goes on straight along its last direction,
    and before its start (negative arc) straight back along its first.
    """
    tangents, length, end = route_frame(route, fallback_heading)
    batch = len(route)
    shape = arc.shape
    flat = arc.reshape(batch, -1)
    on = np.minimum(np.maximum(flat, 0.0), length[:, None])
    segment = np.minimum((on / route.spacing).astype(int), route.path.shape[1] - 2)
    fraction = on / route.spacing - segment
    rows = np.arange(batch)[:, None]
    start, stop = route.path[rows, segment], route.path[rows, segment + 1]
    tangent = tangents[rows, segment]
    inside = start + fraction[..., None] * (stop - start)
    beyond = end[:, None] + (flat - length[:, None])[..., None] * tangent
    behind = route.path[:, None, 0] + np.minimum(flat, 0.0)[..., None] * tangents[:, None, 0]
    point = np.where((flat <= length[:, None])[..., None], np.where((flat < 0)[..., None], behind, inside), beyond)
    normal = np.stack([-tangent[..., 1], tangent[..., 0]], axis=-1)
    lateral = np.broadcast_to(np.asarray(lateral, float), shape).reshape(batch, -1)
    return (point + lateral[..., None] * normal).reshape(*shape, 2)


def route_coordinates(route: LeadRoute, point: np.ndarray, fallback_heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where ``point [B, 2]`` lies relative to the route's first point: feet along its first tangent
    (negative where the point is behind the route's start, e.g. where the lead never drove) and feet left of it; ``[B]`` each.
    """
    tangents, _, _ = route_frame(route, fallback_heading)
    tangent = tangents[:, 0]
    offset = point - route.path[:, 0]
    return (offset * tangent).sum(-1), tangent[:, 0] * offset[:, 1] - tangent[:, 1] * offset[:, 0]


def route_profile_at(route: LeadRoute, values: np.ndarray, arc: np.ndarray) -> np.ndarray:
    """``values [B, S]`` given at the route's points, interpolated at arc lengths ``arc [B, ...]`` (feet);
    held before its start and past its end."""
    batch = len(route)
    flat = arc.reshape(batch, -1)
    count = route.valid.sum(axis=1)
    position = np.clip(flat / route.spacing, 0.0, (count - 1)[:, None].astype(float))
    low = position.astype(int)
    high = np.minimum(low + 1, (count - 1)[:, None])
    rows = np.arange(batch)[:, None]
    fraction = position - low
    return (values[rows, low] * (1 - fraction) + values[rows, high] * fraction).reshape(arc.shape)


def route_speed_at(route: LeadRoute, arc: np.ndarray) -> np.ndarray:
    """The lead's planned speed (ft/s) at arc lengths ``arc [B, ...]`` (feet), held past the route's end."""
    return route_profile_at(route, route.speed, arc)


#: Lane points looked at either side of a route point's own index: a route and the lane it is laid in
#: run side by side from the ego on, so their arcs part only by what a turn taken wider or tighter
#: adds (tens of feet; 32 points are 160 ft at the default spacing).
LANE_SEARCH_POINTS = 32
#: Windows measured at once, to bound the memory of the search.
_LANE_CHUNK = 256


def lane_offsets(route: LeadRoute, lane: LeadRoute) -> np.ndarray:
    """``[B, S]`` feet left of the lane of each point of ``route``: its signed distance from the line of the
    nearest segment of ``lane`` (the lane's centre resampled like the route, from the ego on), searched
    ``LANE_SEARCH_POINTS`` either side; past the lane's end, from its last segment's line drawn on."""
    if lane.path.shape != route.path.shape or lane.spacing != route.spacing:
        raise OptionError(f"lane: expected a lane resampled like the route {route.path.shape}, got {lane.path.shape}")
    width = route.path.shape[1]
    band = np.arange(-LANE_SEARCH_POINTS, LANE_SEARCH_POINTS + 1)
    segment = np.clip(np.arange(width)[:, None] + band[None], 0, width - 2)  # [S, W]
    offsets = np.empty(route.path.shape[:2])
    for begin in range(0, len(route), _LANE_CHUNK):
        rows = slice(begin, begin + _LANE_CHUNK)
        start, stop = lane.path[rows][:, segment], lane.path[rows][:, segment + 1]  # [b, S, W, 2]
        step = stop - start
        length2 = (step**2).sum(-1)
        point = route.path[rows][:, :, None] - start
        fraction = np.clip((point * step).sum(-1) / np.maximum(length2, 1e-12), 0.0, 1.0)
        distance = np.linalg.norm(point - fraction[..., None] * step, axis=-1)
        # Segments past the lane's end are points repeated: never the nearest while a real one is in reach.
        distance = np.where(lane.valid[rows][:, segment + 1] & (length2 > 1e-12), distance, np.inf)
        nearest = np.argmin(distance, axis=-1)[..., None]
        chosen_step = np.take_along_axis(step, nearest[..., None], axis=2)[:, :, 0]
        chosen_point = np.take_along_axis(point, nearest[..., None], axis=2)[:, :, 0]
        norm = np.maximum(np.linalg.norm(chosen_step, axis=-1), 1e-12)
        offsets[rows] = (chosen_step[..., 0] * chosen_point[..., 1] - chosen_step[..., 1] * chosen_point[..., 0]) / norm
    return offsets


def lane_kept_offset(
    offset: np.ndarray, lane_offset: np.ndarray | None, route: LeadRoute, start: np.ndarray, arc: np.ndarray, lane_keeping: float
) -> np.ndarray:
    """The ego's offset (ft left of the route) at arcs ``arc [B, ...]`` (feet) for a driver that keeps
    ``lane_keeping`` (0 to 1) of its lane rather than the lead's line: ``offset`` (its own at arc
    ``start [B]``, shaped like the leading axes of ``arc``, e.g. ``[B, K]``) less ``lane_keeping`` of the
    change in the lead's offset from the lane (``lane_offset [B, S]``) between ``start`` and ``arc``.
    Without a lane, or with ``lane_keeping`` 0, ``offset`` held along every arc."""
    offset = np.asarray(offset, float)
    held = np.broadcast_to(offset.reshape(offset.shape + (1,) * (arc.ndim - offset.ndim)), arc.shape)
    if lane_offset is None or lane_keeping == 0:
        return held.copy()
    here = route_profile_at(route, lane_offset, np.maximum(start, 0.0))
    there = route_profile_at(route, lane_offset, np.maximum(arc, 0.0))
    return held - lane_keeping * (there - here.reshape((-1,) + (1,) * (arc.ndim - 1)))
