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


def route_speed_at(route: LeadRoute, arc: np.ndarray) -> np.ndarray:
    """The lead's planned speed (ft/s) at arc lengths ``arc [B, ...]`` (feet), held past the route's end."""
    batch = len(route)
    flat = arc.reshape(batch, -1)
    count = route.valid.sum(axis=1)
    position = np.clip(flat / route.spacing, 0.0, (count - 1)[:, None].astype(float))
    low = position.astype(int)
    high = np.minimum(low + 1, (count - 1)[:, None])
    rows = np.arange(batch)[:, None]
    fraction = position - low
    speed = route.speed[rows, low] * (1 - fraction) + route.speed[rows, high] * fraction
    return speed.reshape(arc.shape)
