"""IDM: the intelligent driver model along the lead's route, behind the lead's planned motion."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from followme_core import Batch, LeadRoute, OptionError, hookimpl
from followme_core.lead_plan import DEFAULT_ROUTE_POINTS, DEFAULT_SPACING_FT, SPACE_TIME
from followme_core.seeding import standard_normal
from followme_plugins.predictors.parameter_file import ParameterFilePredictor
from followme_plugins.predictors.route_geometry import (
    RouteSampling,
    along_route,
    ego_step,
    lane_kept_offset,
    route_coordinates,
    route_speed_at,
)

PARAMS_FILE = "idm.json"
#: Bumper-to-bumper gaps are centre distances less one car length (FollowMe positions are centres).
CAR_LENGTH_FT = 15.0


@dataclass(frozen=True)
class IDMParameters:
    """The car-following law and its noise; feet, seconds.

    ``accel`` and ``brake`` are IDM's maximum and comfortable accelerations (ft/s^2), ``headway_s``
    its desired time gap, ``min_gap_ft`` its standstill gap; the free-road speed is
    ``desired_ratio`` times the lead's planned speed at the ego's place on the route. Sample noise:
    a log-normal spread ``speed_spread`` of the initial speed, a constant acceleration offset of
    std ``accel_std`` (ft/s^2) and a lateral offset of std ``lateral_std`` (ft). Laterally the ego
    keeps its offset from the lead's path, less ``lane_keeping`` (0 to 1) of the lead's own moves
    within its lane where the plan names the lane (``LeadPlan.lane``): 0 drives the lead's line,
    1 the lane's centre.
    """

    headway_s: float = 3.0
    min_gap_ft: float = 20.0
    accel: float = 2.0
    brake: float = 5.0
    desired_ratio: float = 1.1
    speed_spread: float = 0.05
    accel_std: float = 0.3
    lateral_std: float = 1.0
    lane_keeping: float = 0.0

    def __post_init__(self) -> None:
        values = asdict(self)
        bad = {
            k: v
            for k, v in values.items()
            if not np.isfinite(v) or v < 0 or (v == 0 and k in ("accel", "brake", "desired_ratio")) or (k == "lane_keeping" and v > 1)
        }
        if bad:
            raise OptionError(
                f"idm: parameters must be finite, at least 0, accel, brake, desired_ratio above 0 and lane_keeping at most 1; got {bad}"
            )


@dataclass(frozen=True)
class RouteState:
    """What the model needs of a batch, computed once: the route, the ego's place on it and the lead's plan along it.

    Attributes: route; ``start`` ``[B]`` the ego's arc (ft, at most 0); ``offset`` ``[B]`` ft left of the
    route; ``speed`` ``[B]`` ft/s; ``lead_arc`` ``[B, T_pred + 1]`` the lead's arc at frames 0..T_pred (ft);
    ``heading`` ``[B, 2]`` the ego's last step (fallback direction); ``lane_offset`` ``[B, S]`` the route's
    offset from the lane (ft left, ``lane_offsets``), None where the plan names no lane.
    """

    route: LeadRoute
    start: np.ndarray
    offset: np.ndarray
    speed: np.ndarray
    lead_arc: np.ndarray
    heading: np.ndarray
    lane_offset: np.ndarray | None = None


class IDMPredictor(ParameterFilePredictor):
    """The ego drives along the lead's route (its path ahead, from the point nearest the ego) under
    the intelligent driver model: longitudinal from the gap to the lead's planned position and
    the lead's planned speed, free-road speed from the route's speed profile, lateral offset held
    (less ``lane_keeping`` of the lead's moves in its lane, where the plan names the lane).

    Sample k draws its initial speed, acceleration offset and lateral offset from the noise of
    ``IDMParameters`` (standard normals keyed to (seed, window)). `followme train --predictor idm`
    fits the law on train and selects it on val (the ``idm-fit`` trainer).

    Args: the fields of ``IDMParameters``; ``frame_rate`` of the data (Hz); route resolution.
    """

    name = "idm"
    parameter_file = PARAMS_FILE
    parameter_kind = "IDM"
    how_to_make = "fit them with `followme train --predictor idm`"
    invalid_parameters = (ValueError, KeyError, TypeError, OptionError)
    plan_form = SPACE_TIME
    default_trainer = "idm-fit"

    def __init__(
        self, frame_rate: float = 10.0, spacing_ft: float = DEFAULT_SPACING_FT, points: int = DEFAULT_ROUTE_POINTS, **parameters: float
    ) -> None:
        self.frame_rate = float(frame_rate)
        self.route_sampling = RouteSampling(float(spacing_ft), int(points))
        try:
            self.parameters = IDMParameters(**{k: float(v) for k, v in parameters.items()})
        except TypeError as exc:
            raise OptionError(f"idm: {exc}") from None

    def route_state(self, batch: Batch, with_lane: bool | None = None) -> RouteState:
        """``batch``'s ``RouteState``; the route's offsets from the lane only ``with_lane`` (None: where this
        predictor's ``lane_keeping`` uses them; the fit asks for them to search it)."""
        route = self.route_sampling.route(batch, self.name, self.plan_form)
        step = ego_step(batch, 1)
        along, offset = route_coordinates(route, batch.last_ego_position, step)
        lead_arc = batch.lead_plan.along(batch.last_ego_position)[:, batch.lead_plan.frame_index(0) :]
        speed = np.linalg.norm(step, axis=-1) * self.frame_rate
        with_lane = self.parameters.lane_keeping > 0 if with_lane is None else with_lane
        lane_offset = self.route_sampling.lane_offsets(batch, route) if with_lane else None
        return RouteState(route, np.minimum(along, 0.0), offset, speed, lead_arc, step, lane_offset)

    def simulate(self, state: RouteState, parameters: IDMParameters, noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc ``[B, K, T]`` (ft) and lateral offset ``[B, K, T]`` (ft) of K samples; ``noise`` ``[B, K, 3]`` standard normal."""
        p, dt = parameters, 1.0 / self.frame_rate
        steps = state.lead_arc.shape[1] - 1
        lead_speed = np.diff(state.lead_arc, axis=1) / dt  # [B, T] planned speed over each step
        s = np.repeat(state.start[:, None], noise.shape[1], axis=1)
        v = state.speed[:, None] * np.exp(p.speed_spread * noise[..., 0])
        bias = p.accel_std * noise[..., 1]
        root_ab = 2.0 * np.sqrt(p.accel * p.brake)
        arcs = np.empty(s.shape + (steps,))
        for t in range(steps):
            gap = np.maximum(state.lead_arc[:, t, None] - s - CAR_LENGTH_FT, 1.0)
            desired = np.maximum(p.desired_ratio * route_speed_at(state.route, np.maximum(s, 0.0)), 5.0)
            wanted = p.min_gap_ft + np.maximum(v * p.headway_s + v * (v - lead_speed[:, t, None]) / root_ab, 0.0)
            a = p.accel * (1.0 - (v / desired) ** 4 - (wanted / gap) ** 2) + bias
            v_next = np.maximum(v + a * dt, 0.0)
            s = s + (v + v_next) / 2 * dt
            v = v_next
            arcs[..., t] = s
        lateral = state.offset[:, None] + p.lateral_std * noise[..., 2]
        return arcs, lane_kept_offset(lateral, state.lane_offset, state.route, state.start, arcs, p.lane_keeping)

    def positions(self, state: RouteState, parameters: IDMParameters, noise: np.ndarray) -> np.ndarray:
        """``[B, K, T, 2]`` absolute feet of ``simulate``'s samples."""
        arcs, lateral = self.simulate(state, parameters, noise)
        return along_route(state.route, arcs, lateral, state.heading)

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        return self.positions(self.route_state(batch), self.parameters, standard_normal(seed, batch, (num_samples, 3)))

    def set_parameters(self, parameters: IDMParameters) -> None:
        self.parameters = parameters

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "plan_form": self.plan_form,
            "frame_rate": self.frame_rate,
            **self.route_sampling.settings(),
            **asdict(self.parameters),
        }

    @classmethod
    def from_parameters(cls, params: dict[str, Any]) -> IDMPredictor:
        # Parameter files written before lane_keeping existed drive the lead's line (its default, 0).
        fields = {k: params[k] for k in IDMParameters.__dataclass_fields__ if k in params or k != "lane_keeping"}
        return cls(float(params["frame_rate"]), float(params["spacing_ft"]), int(params["points"]), **fields)


@hookimpl
def register_predictors(register):
    register(
        "idm",
        IDMPredictor,
        description="intelligent driver model along the lead's route behind its planned motion (needs the space-time plan; fit with idm-fit)",
    )
