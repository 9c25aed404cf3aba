"""Route-follow: the ego drives on along the lead's path at its own current speed; no training."""

from __future__ import annotations

from typing import Any

import numpy as np

from followme_core import Batch, OptionError, Predictor, hookimpl
from followme_core.lead_plan import DEFAULT_ROUTE_POINTS, DEFAULT_SPACING_FT, ROUTE
from followme_core.seeding import standard_normal
from followme_plugins.predictors.route_geometry import RouteSampling, along_route, ego_step, lane_kept_offset, route_coordinates


class RouteFollowPredictor(Predictor):
    """The ego advances along the lead's route (its path ahead, from the point nearest the ego) at
    its current speed, keeping its current lateral offset from the path. Where the lead has not
    driven the ego's position (the start of a recording), the route is extended straight back to it.
    Where the plan names the lane it is laid in (``LeadPlan.lane``), the ego follows the lead's moves
    within the lane only in part: ``lane_keeping`` (0 to 1) of them it does not follow.

    Sample k drives at ``speed * exp(speed_spread * z1)`` and ``lateral_spread_ft * z2`` feet
    further left, with z1, z2 standard normal draws keyed to (seed, window); with both spreads 0
    every sample is the nominal trajectory. Past the route's end it goes straight on.

    Args:
        velocity_frames: the ego's speed is its mean displacement over its last this many frames.
        speed_spread: log-normal spread of the samples' speed (relative).
        lateral_spread_ft: spread of the samples' lateral offset, feet.
        keep_offset: hold the ego's current offset from the path (False: drive on the path itself).
        lane_keeping: the part of the lead's moves in its lane the ego keeps out of (0: drives the
            lead's line, 1: its lane's centre); no effect on plans that name no lane.
        spacing_ft, points: resolution and length of the route read from the plan.
    """

    name = "route-follow"
    plan_form = ROUTE

    def __init__(
        self,
        velocity_frames: int = 1,
        speed_spread: float = 0.08,
        lateral_spread_ft: float = 1.0,
        keep_offset: bool = True,
        lane_keeping: float = 0.0,
        spacing_ft: float = DEFAULT_SPACING_FT,
        points: int = DEFAULT_ROUTE_POINTS,
    ) -> None:
        if velocity_frames < 1 or speed_spread < 0 or lateral_spread_ft < 0 or not 0 <= lane_keeping <= 1:
            raise OptionError("route-follow: velocity_frames must be at least 1, the spreads at least 0 and lane_keeping from 0 to 1")
        self.velocity_frames = int(velocity_frames)
        self.speed_spread = float(speed_spread)
        self.lateral_spread_ft = float(lateral_spread_ft)
        self.keep_offset = bool(keep_offset)
        self.lane_keeping = float(lane_keeping)
        self.route_sampling = RouteSampling(float(spacing_ft), int(points))

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        route = self.route_sampling.route(batch, self.name, self.plan_form)
        step = ego_step(batch, self.velocity_frames)  # [B, 2] ft per frame
        speed = np.linalg.norm(step, axis=-1)
        along, offset = route_coordinates(route, batch.last_ego_position, step)
        if not self.keep_offset:
            offset = np.zeros(len(batch))
        noise = standard_normal(seed, batch, (num_samples, 2))  # [B, K, 2]
        sample_speed = speed[:, None] * np.exp(self.speed_spread * noise[..., 0])  # [B, K]
        lateral = offset[:, None] + self.lateral_spread_ft * noise[..., 1]
        frames = np.arange(1, batch.pred_len + 1)
        start = np.minimum(along, 0.0)
        arc = start[:, None, None] + sample_speed[..., None] * frames  # [B, K, T] feet along the route
        lane_offset = self.route_sampling.lane_offsets(batch, route) if self.lane_keeping else None
        return along_route(route, arc, lane_kept_offset(lateral, lane_offset, route, start, arc, self.lane_keeping), step)

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "plan_form": self.plan_form,
            "velocity_frames": self.velocity_frames,
            "speed_spread": self.speed_spread,
            "lateral_spread_ft": self.lateral_spread_ft,
            "keep_offset": self.keep_offset,
            "lane_keeping": self.lane_keeping,
            **self.route_sampling.settings(),
        }


@hookimpl
def register_predictors(register):
    register(
        "route-follow",
        RouteFollowPredictor,
        description="drives on along the lead's route at the ego's own speed (needs the lead's route; no training)",
    )
