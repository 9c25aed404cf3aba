"""One simulated drive: a lead driving its plan through the grid, an ego reacting to it, optional traffic;
and the ego re-simulated over a window under an edited lead plan (same driver, same noise).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from followme_core import LeadPlan, OptionError
from followme_plugins.datasets.simulator.driving import CAR_FT, FRAME_RATE, FT_PER_S_PER_MPH, Driver, lateral_wander
from followme_plugins.datasets.simulator.gipps_stanley import GippsStanleyDriver
from followme_plugins.datasets.simulator.plans import LeadProgram, steady_program, varied_program
from followme_plugins.datasets.simulator.roads import BLOCK_FT, Path2D, build_route
from followme_plugins.datasets.simulator.steering import SteeringTrack
from followme_plugins.datasets.simulator.traffic import other_traffic

Seed = int | Sequence[int]
PLAN_KINDS = ("steady", "varied")
#: Extra entropy that keeps a varied plan's draws apart from the drive's own, so both kinds share driver and route.
_PLAN_STREAM = 7919
#: The same for the driver's steering, drawn apart so that the routes, noise and traffic stayed as they were before it.
_STEERING_STREAM = 104729
#: The drivers' laws: IDM with pure pursuit of a fixed part of the lead's line (``driving.Driver``, the family
#: ``idm`` and ``route-follow`` model), or Gipps with a Stanley controller copying the lead's line with a lag
#: (``gipps_stanley.GippsStanleyDriver``, a law no predictor shares).
FAMILIES = ("idm-pursuit", "gipps-stanley")
#: Extra entropy of a ``gipps-stanley`` driver's draws, kept apart so the same seed gives the same route, plan and noise.
_FAMILY_STREAM = 1299709


@dataclass(frozen=True)
class Drive:
    """Everything that makes one recording, kept so a window can be re-simulated.

    Arc lengths ``[T]`` feet along the lane path, speeds ft/s, offsets feet right of the lane centre;
    ``steering`` is the line the ego steers (``driver.steer``), on which it sways by ``wander``.
    """

    path: Path2D
    driver: Driver | GippsStanleyDriver
    program: LeadProgram
    times: np.ndarray
    lead_s: np.ndarray
    lead_v: np.ndarray
    ego_s: np.ndarray
    ego_v: np.ndarray
    steering: SteeringTrack
    accel_noise: np.ndarray
    wander: np.ndarray
    jitter: np.ndarray
    others: np.ndarray | None

    def lead_xy(self, frames: np.ndarray | slice = slice(None)) -> np.ndarray:
        """The lead's positions ``[F, 2]`` (feet) in ``frames``."""
        arc = self.lead_s[frames]
        return self.path.at(arc, self.program.offset_at(self.path, arc))

    def lane_xy(self, frames: np.ndarray) -> np.ndarray:
        """The centre of the lead's lane under it in ``frames`` (``[..., 2]`` feet): where it would drive without its planned offset."""
        return self.path.at(self.lead_s[frames])

    def ego_xy(self, ego_s: np.ndarray, frames: np.ndarray, steering: SteeringTrack) -> np.ndarray:
        """The ego at arcs ``ego_s`` in ``frames``: on the line it steers (``steering``) plus its own sway and jitter."""
        lateral = steering.offset_at(ego_s) + self.wander[frames]
        return self.path.at(ego_s, lateral) + self.jitter[frames]

    def recording(self) -> np.ndarray:
        """``[T, N, 5]`` in the real data's layout: ego, lead, then other vehicles sorted by distance to the ego."""
        frames = np.arange(len(self.times))
        ego = self.ego_xy(self.ego_s, frames, self.steering)
        vehicles = [ego[:, None], self.lead_xy()[:, None]]
        if self.others is not None:
            order = np.argsort(np.linalg.norm(self.others - ego[:, None], axis=-1), axis=1, kind="stable")
            vehicles.append(np.take_along_axis(self.others, order[..., None], axis=1))
        xy = np.concatenate(vehicles, axis=1)
        classes = np.zeros(xy.shape[:2] + (3,))
        classes[:, 0, 0] = classes[:, 1, 1] = 1.0
        classes[:, 2:, 2] = 1.0
        return np.concatenate([xy, classes], axis=-1)

    def resimulate(self, last_frame: int, plan: LeadPlan) -> np.ndarray:
        """The ego's positions ``[pred_len, 2]`` (feet) after recording frame ``last_frame`` when the lead drives ``plan``
        (one window; frame 0 of the plan is ``last_frame``).

        The plan is the route as designed in advance: every valid plan frame inside the recording counts, those
        before frame 0 too (the road between the ego and the lead, which the lead has driven and the ego has
        ahead), so a turn edited there changes the ego's line. The ego's past is kept; from ``last_frame`` on it
        re-runs with the same driver and noise, reacting to the edited lead with its reaction lag (over its first
        reaction time it sees the edited lead of frames just before ``last_frame``: the lead drove the designed
        route, only the ego's own past is not re-run) and steering from where it was towards its line along the
        lead's edited offsets (``driver.steer``). Plan frames equal to the recorded ones (all, for the original plan)
        keep their recorded values, so the original plan reproduces the recorded window exactly.
        """
        if len(plan) != 1:
            raise OptionError(f"resimulate: expected a one-window plan, got {len(plan)} windows")
        end = last_frame + plan.pred_len
        if last_frame < 0 or end >= len(self.times):
            raise OptionError(f"resimulate: frames {last_frame}..{end} are not inside the recording of {len(self.times)} frames")
        frames = last_frame + np.arange(plan.first_frame, plan.pred_len + 1)
        recorded = self.lead_xy(np.maximum(frames, 0))
        changed = plan.valid[0] & (frames >= 0) & (plan.positions[0] != recorded).any(axis=-1)
        lead_s, lead_v, program = self.lead_s, self.lead_v, self.program
        if changed.any():
            recorded_arc = self.lead_s[frames[changed]]
            arc, offset = project_to_lane(self.path, plan.positions[0, changed], (recorded_arc.min() - 1000.0, recorded_arc.max() + 1000.0))
            lead_s = lead_s.copy()
            lead_s[frames[changed]] = arc
            lead_v = lead_v.copy()
            lead_v[frames[changed]] = np.gradient(lead_s)[frames[changed]] * FRAME_RATE
            program = edited_offsets(self.path, program, arc, offset)
        window = slice(0, end + 1)
        ego_s, ego_v = self.driver.follow(
            self.path,
            lead_s[window],
            lead_v[window],
            self.accel_noise[window],
            start=last_frame,
            prefix=(self.ego_s[window], self.ego_v[window]),
        )
        step = max(int(np.searchsorted(self.steering.s, ego_s[last_frame], side="right")) - 1, 0)
        steering = self.driver.steer(self.path, program, ego_s, ego_v, (self.steering, step))
        future = np.arange(last_frame + 1, end + 1)
        return self.ego_xy(ego_s[future], future, steering)


def project_to_lane(path: Path2D, xy: np.ndarray, near: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Arc (ft) along the lane path and offset (ft right of it) of positions ``xy [M, 2]``; with ``near``,
    only path arcs in that range (ft) are searched (faster, and never another pass of a crossing route)."""
    low, high = (0, len(path.s)) if near is None else (int(np.searchsorted(path.s, near[0])), int(np.searchsorted(path.s, near[1])) + 1)
    nearest = low + np.linalg.norm(xy[:, None] - path.xy[None, low:high], axis=-1).argmin(axis=1)
    segment = np.minimum(nearest, len(path.s) - 2)
    step = path.xy[segment + 1] - path.xy[segment]
    length = np.linalg.norm(step, axis=-1)
    along = np.clip(((xy - path.xy[segment]) * step).sum(-1) / np.maximum(length, 1e-12) ** 2, -1.0, 2.0)
    arc = path.s[segment] + along * length
    heading = np.interp(arc, path.s, path.heading)
    centre = path.at(arc)
    offset = (xy[:, 0] - centre[:, 0]) * np.sin(heading) - (xy[:, 1] - centre[:, 1]) * np.cos(heading)
    return arc, offset


def edited_offsets(path: Path2D, program: LeadProgram, arc: np.ndarray, offset: np.ndarray) -> LeadProgram:
    """``program`` with its lateral offsets between the smallest and largest of ``arc`` replaced by ``offset`` there."""
    order = np.argsort(arc, kind="stable")
    arc, offset = arc[order], offset[order]
    inside = (path.s >= arc[0]) & (path.s <= arc[-1])
    profile = program.offset.copy()
    profile[inside] = np.interp(path.s[inside], arc, offset)
    return LeadProgram(program.limit, profile, program.stops)


def simulate_drive(
    seed: Seed,
    duration_s: float = 90.0,
    lead_speed_mph: float = 30.0,
    traffic: bool = True,
    block_ft: float = BLOCK_FT,
    noise_ft: float = 0.005,
    plans: str = "steady",
    family: str = "idm-pursuit",
) -> Drive:
    """One seeded drive over ``duration_s`` seconds at 10 Hz; feet.

    The lead drives its plan through the grid (``plans``: "steady", cruising at ``lead_speed_mph`` and slowing
    for turns, like FollowMe's lead; "varied", see ``varied_program``). The ego follows its path with a
    per-driver IDM and reaction lag, steers by pure pursuit along the lead's path followed partly
    (``Driver.steer``) with its own lateral sway, plus ``noise_ft`` feet of position jitter (``family``
    "idm-pursuit"; "gipps-stanley" drives by ``GippsStanleyDriver`` instead, on the same route, plan, noise,
    sway and traffic). With ``traffic``, crossing, oncoming and parked cars. The same seed gives the same
    driver and route for both kinds of plan.
    """
    if plans not in PLAN_KINDS:
        raise OptionError(f"plans: {plans!r} is not one of {', '.join(PLAN_KINDS)}")
    if family not in FAMILIES:
        raise OptionError(f"family: {family!r} is not one of {', '.join(FAMILIES)}")
    rng = np.random.default_rng(seed)
    times = np.arange(int(round(duration_s * FRAME_RATE))) / FRAME_RATE
    cruise = lead_speed_mph * FT_PER_S_PER_MPH
    idm_driver = Driver.draw(rng, cruise, np.random.default_rng([*np.atleast_1d(seed).tolist(), _STEERING_STREAM]))
    # The IDM driver is drawn in either family: its draws and start gap fix the route, so both families drive the same roads.
    start_gap = CAR_FT + idm_driver.equilibrium_gap(cruise)
    path = build_route(rng, start_gap + cruise * duration_s + 2 * block_ft, block_ft)
    if plans == "steady":
        program = steady_program(path, cruise)
    else:
        program = varied_program(np.random.default_rng([*np.atleast_1d(seed).tolist(), _PLAN_STREAM]), path, cruise)
    lead_s, lead_v = program.drive(path, start_gap, times)
    accel_noise = idm_driver.accel_noise * rng.standard_normal(len(times))
    driver = (
        idm_driver
        if family == "idm-pursuit"
        else GippsStanleyDriver.draw(np.random.default_rng([*np.atleast_1d(seed).tolist(), _FAMILY_STREAM]), cruise)
    )
    ego_s, ego_v = driver.follow(path, lead_s, lead_v, accel_noise)
    steering = driver.steer(path, program, ego_s, ego_v)
    wander = lateral_wander(rng, times, idm_driver.lane_offset_ft)
    jitter = noise_ft * rng.standard_normal((len(times), 2))
    others = other_traffic(rng, path, times, lead_s, ego_s) if traffic else None
    return Drive(path, driver, program, times, lead_s, lead_v, ego_s, ego_v, steering, accel_noise, wander, jitter, others)
