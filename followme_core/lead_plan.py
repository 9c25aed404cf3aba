"""The lead's plan: its planned space-time trajectory (``LeadPlan``) and the route-only form (``LeadRoute``).

The lead in FollowMe drives a route planned before the drive, in space and in time, and does not
wait for the driver. A ``LeadPlan`` holds that plan over the road ahead of the ego: the lead's
positions from the frame where it passed nearest the ego's last observed position through the
last predicted frame. A ``LeadRoute`` is the same path with the planned speed at each point and
no clock, for planners that publish only that. Feet, map frame; see docs/lead-plan.md.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from followme_core.errors import DataError, OptionError, ShapeError, ValueCheckError
from followme_core.geometry import arc_lengths, nearest_arc_length
from followme_core.validation import as_float_array, check_shape

#: The plan forms a predictor can need and a data set can provide.
SPACE_TIME = "space-time"
ROUTE = "route"
PLAN_FORMS = (SPACE_TIME, ROUTE)

#: How far back a data set's plans start: 12 s covers the lead's usual 5-7 s gap with room to spare.
PLAN_SECONDS_BACK = 12.0

#: Route defaults: a point every 5 ft over 1275 ft, enough for 20 s at 40 mph.
DEFAULT_SPACING_FT = 5.0
DEFAULT_ROUTE_POINTS = 256


def plan_first_frame(frame_rate: float, seconds_back: float = PLAN_SECONDS_BACK) -> int:
    """``first_frame`` of a plan reaching ``seconds_back`` before the ego's last observed frame (-120 at 10 Hz)."""
    return -int(round(seconds_back * frame_rate))


def _check_mask(name: str, valid: object, spec: Sequence[int | str | None], sizes: dict[str, int]) -> np.ndarray:
    array = np.asarray(valid)
    check_shape(name, array, spec, sizes)
    if array.dtype != np.bool_:
        raise ShapeError(f"{name}: expected dtype bool, got {array.dtype}")
    if (np.diff(array.astype(np.int8), axis=-1) < 0).any():
        row = int(np.argwhere(np.diff(array.astype(np.int8), axis=-1) < 0)[0][0])
        raise ValueCheckError(f"{name}: must be False then True along each row (padding first), window {row} is not")
    return array


def _pad_with_first_valid(positions: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``positions [B, P, 2]`` with each invalid leading entry replaced by the row's first valid one."""
    first = valid.argmax(axis=1)  # rows are False..True, so this is the first True
    anchor = positions[np.arange(len(positions)), first]
    return np.where(valid[..., None], positions, anchor[:, None])


@dataclass(frozen=True)
class LeadPlan:
    """The lead's planned trajectory for B windows, one row per frame.

    Attributes:
        positions: ``[B, P, 2]`` feet, map frame; ``positions[:, j]`` is frame ``first_frame + j``
            relative to the ego's last observed frame (0); the last column is frame ``pred_len``.
        valid: ``[B, P]`` bool, False then True: True from the frame where the lead passed nearest
            the ego's last observed position (the road ahead that the lead has already driven),
            False before; positions there are copies of the first valid one (enforced here). Every
            frame from 1 to ``pred_len`` is valid. When the lead passed the ego's position before
            ``first_frame`` (more than ``-first_frame`` frames ahead), the whole row is valid and the
            path starts ahead of the ego: the plan is truncated there.
        first_frame: frame of ``positions[:, 0]``, at most 0 (e.g. -120: 12 s back at 10 Hz).
        frame_rate: frames per second (10 for FollowMe), to turn steps into speeds.
        lane: ``[B, P, 2]`` feet, or None: the centre of the lane the plan is laid in, one point per
            plan frame (the planned position less the lead's planned offset in its lane), read as a
            path. None means the plan drives its lane's centre (FollowMe's lead; ``lane_positions``
            is then the plan's own path). An edit of the plan moves the route, not the road, so
            ``with_positions`` keeps it (see there).
    """

    positions: np.ndarray
    valid: np.ndarray
    first_frame: int
    frame_rate: float = 10.0
    lane: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.first_frame, (int, np.integer)) or self.first_frame > 0:
            raise ValueCheckError(f"lead_plan.first_frame: must be an integer at most 0, got {self.first_frame!r}")
        if not (math.isfinite(self.frame_rate) and self.frame_rate > 0):
            raise ValueCheckError(f"lead_plan.frame_rate: must be a positive number, got {self.frame_rate!r}")
        sizes: dict[str, int] = {}
        positions = as_float_array("lead_plan.positions", self.positions, ("B", "P", 2), sizes)
        valid = _check_mask("lead_plan.valid", self.valid, ("B", "P"), sizes)
        if positions.shape[1] < 2 - self.first_frame:
            raise ShapeError(f"lead_plan.positions: {positions.shape[1]} frames from first_frame {self.first_frame} do not reach frame 1")
        future = valid[:, -self.first_frame + 1 :]
        if not future.all():
            row = int(np.argwhere(~future)[0][0])
            raise ValueCheckError(f"lead_plan.valid: frames 1..{self.pred_len} (the predicted ones) must all be valid; window {row} is not")
        object.__setattr__(self, "first_frame", int(self.first_frame))
        object.__setattr__(self, "frame_rate", float(self.frame_rate))
        object.__setattr__(self, "positions", _pad_with_first_valid(positions, valid))
        object.__setattr__(self, "valid", valid)
        if self.lane is not None:
            lane = as_float_array("lead_plan.lane", self.lane, ("B", "P", 2), sizes)
            object.__setattr__(self, "lane", _pad_with_first_valid(lane, valid))

    @classmethod
    def from_frames(
        cls, positions: np.ndarray, pred_len: int, first_frame: int, valid: np.ndarray | None = None, frame_rate: float = 10.0
    ) -> LeadPlan:
        """A plan checked against the horizon: ``positions`` must span ``first_frame .. pred_len`` (ShapeError otherwise)."""
        rows = np.shape(positions)[1] if np.ndim(positions) == 3 else -1
        expected = pred_len - first_frame + 1
        if rows != expected:
            raise ShapeError(
                f"lead_plan.positions: expected {expected} frames ({first_frame} .. {pred_len}) for a {pred_len}-frame horizon, got shape {np.shape(positions)}"
            )
        if valid is None:
            valid = np.ones(np.shape(positions)[:2], bool)
        return cls(positions, valid, first_frame, frame_rate)

    def __len__(self) -> int:
        return self.positions.shape[0]

    @property
    def pred_len(self) -> int:
        """The last frame the plan reaches (the horizon it was made for)."""
        return self.positions.shape[1] - 1 + self.first_frame

    @property
    def future(self) -> np.ndarray:
        """``[B, pred_len, 2]`` the planned positions over the predicted frames 1..pred_len, feet."""
        return self.positions[:, -self.pred_len :]

    def frame_index(self, frame: int) -> int:
        """Column of ``positions`` holding ``frame`` (relative to the ego's last observed frame)."""
        return frame - self.first_frame

    @property
    def lane_positions(self) -> np.ndarray:
        """``[B, P, 2]`` the lane's centre under each plan frame: ``lane``, or the plan's own positions without one."""
        return self.positions if self.lane is None else self.lane

    def lane_plan(self) -> LeadPlan:
        """The lane as a plan of its own (``lane_positions``, same frames and mask), to measure offsets from the road."""
        return LeadPlan._of_checked(self.lane_positions, self.valid, self.first_frame, self.frame_rate, None)

    @classmethod
    def _of_checked(
        cls, positions: np.ndarray, valid: np.ndarray, first_frame: int, frame_rate: float, lane: np.ndarray | None
    ) -> LeadPlan:
        """A plan made of the parts of checked plans (all their rows, or their lane), which are not checked again:
        ``whatif`` batches hundreds of candidate plans."""
        plan = object.__new__(cls)
        for name, value in (
            ("positions", positions),
            ("valid", valid),
            ("first_frame", first_frame),
            ("frame_rate", frame_rate),
            ("lane", lane),
        ):
            object.__setattr__(plan, name, value)
        return plan

    def with_positions(self, positions: np.ndarray) -> LeadPlan:
        """This plan's frames and valid mask with other ``positions [B, P, 2]`` (finite; the invalid leading
        entries re-padded), laid in the same lane: ``lane``, or where this plan has none its own positions
        (the road the route lies on stays where it was). The mask's checks, which hold already, are not
        repeated: the edits (``followme_core.plan_edits``) make hundreds of variants of one plan this way."""
        positions = np.asarray(positions, float)
        if positions.shape != self.positions.shape or not np.isfinite(positions).all():
            raise ValueCheckError(f"lead_plan.positions: expected finite positions of shape {self.positions.shape}, got {positions.shape}")
        plan = copy.copy(self)
        object.__setattr__(plan, "positions", _pad_with_first_valid(positions, self.valid))
        object.__setattr__(plan, "lane", self.lane_positions)
        return plan

    def select(self, rows: np.ndarray) -> LeadPlan:
        """The plans of windows ``rows``."""
        lane = None if self.lane is None else self.lane[rows]
        return LeadPlan(self.positions[rows], self.valid[rows], self.first_frame, self.frame_rate, lane)

    @classmethod
    def concatenate(cls, plans: Sequence[LeadPlan]) -> LeadPlan:
        """One plan of all windows of ``plans`` (same first_frame, horizon and frame rate); where some carry
        a lane, those without one take their own path as their lane (``lane_positions``)."""
        layouts = {(p.first_frame, p.positions.shape[1], p.frame_rate) for p in plans}
        if len(layouts) != 1:
            raise ShapeError(f"lead_plan: cannot batch plans of different (first_frame, frames, frame_rate) {sorted(layouts)}")
        lane = None if all(p.lane is None for p in plans) else np.concatenate([p.lane_positions for p in plans])
        return cls._of_checked(
            np.concatenate([p.positions for p in plans]),
            np.concatenate([p.valid for p in plans]),
            plans[0].first_frame,
            plans[0].frame_rate,
            lane,
        )

    def along(self, start: np.ndarray) -> np.ndarray:
        """``[B, P]`` feet the lead has driven along its planned path at each frame, counted from the path
        point nearest ``start [B, 2]`` (usually the ego's last observed position); negative before it.
        Differences between frames give the planned speed; padding frames repeat the first valid value."""
        start = as_float_array("start", start, (len(self), 2))
        arc = arc_lengths(self.positions)
        origin = np.array([nearest_arc_length(self.positions[b], arc[b], start[b]) for b in range(len(self))])
        return arc - origin[:, None]

    def route(
        self, spacing_ft: float = DEFAULT_SPACING_FT, points: int = DEFAULT_ROUTE_POINTS, start: np.ndarray | None = None
    ) -> LeadRoute:
        """The route-only form: the valid path resampled every ``spacing_ft`` feet with the planned speed.

        The route starts at the path point nearest ``start`` (``[B, 2]`` feet, usually the ego's last
        observed position, see ``Batch.lead_route``) or, without it, at the first valid frame (where
        the lead passed nearest the ego, by this plan's definition). Points beyond the plan's end
        are invalid copies of its last point. The speed at a point is the lead's speed (ft/s) when it
        first reached it, interpolated between frames; a stop shows as speed near 0 there.
        """
        if not spacing_ft > 0 or points < 2:
            raise OptionError(f"route: spacing must be positive and points at least 2, got {spacing_ft}, {points}")
        batch = len(self)
        path = np.zeros((batch, points, 2))
        speed = np.zeros((batch, points))
        valid = np.zeros((batch, points), bool)
        if start is not None:
            start = as_float_array("route start", start, (batch, 2))
        for b in range(batch):
            xy = self.positions[b, self.valid[b]]
            path[b], speed[b], valid[b] = _resample(xy, self.frame_rate, spacing_ft, points, None if start is None else start[b])
        return LeadRoute(path, speed, valid, float(spacing_ft))


def _resample(
    xy: np.ndarray, frame_rate: float, spacing: float, points: int, start: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One window's route from frame positions ``xy [F, 2]``: path ``[S, 2]``, speed ``[S]``, valid ``[S]``."""
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    arc = arc_lengths(xy)
    frame_speed = np.concatenate([step[:1], (step[1:] + step[:-1]) / 2, step[-1:]]) * frame_rate if len(step) else np.zeros(1)
    origin = 0.0 if start is None else nearest_arc_length(xy, arc, start)
    wanted = origin + spacing * np.arange(points)
    valid = wanted <= arc[-1] + 1e-9
    wanted = np.minimum(wanted, arc[-1])
    # A stop repeats an arc length; the first frame reaching a point is the one that counts.
    segment = np.clip(np.searchsorted(arc, wanted, side="left") - 1, 0, max(len(step) - 1, 0))
    if len(step) == 0:
        return np.repeat(xy[:1], points, 0), np.zeros(points), valid
    length = np.maximum(step[segment], 1e-12)
    fraction = np.clip((wanted - arc[segment]) / length, 0.0, 1.0)
    path = xy[segment] + fraction[:, None] * (xy[segment + 1] - xy[segment])
    speed = frame_speed[segment] + fraction * (frame_speed[segment + 1] - frame_speed[segment])
    return path, speed, valid


@dataclass(frozen=True)
class LeadRoute:
    """The path ahead of the ego with the lead's planned speed at each point, no clock.

    Attributes:
        path: ``[B, S, 2]`` feet, map frame, a point every ``spacing`` ft of arc length from the path
            point nearest the ego's last observed position.
        speed: ``[B, S]`` ft/s, the lead's planned speed at each point.
        valid: ``[B, S]`` bool, True then False: False past the plan's end (copies of its last point);
            the first point is always valid (a lead that stood still has a route of one valid point).
        spacing: feet between points.
    """

    path: np.ndarray
    speed: np.ndarray
    valid: np.ndarray
    spacing: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.spacing) and self.spacing > 0):
            raise ValueCheckError(f"lead_route.spacing: must be a positive number of feet, got {self.spacing!r}")
        sizes: dict[str, int] = {}
        path = as_float_array("lead_route.path", self.path, ("B", "S", 2), sizes)
        speed = as_float_array("lead_route.speed", self.speed, ("B", "S"), sizes)
        valid = np.asarray(self.valid)
        check_shape("lead_route.valid", valid, ("B", "S"), sizes)
        if valid.dtype != np.bool_:
            raise ShapeError(f"lead_route.valid: expected dtype bool, got {valid.dtype}")
        if (speed < 0).any():
            raise ValueCheckError("lead_route.speed: planned speeds must be at least 0 ft/s")
        if (np.diff(valid.astype(np.int8), axis=-1) > 0).any():
            raise ValueCheckError("lead_route.valid: must be True then False along each row (padding last)")
        if path.shape[1] < 2 or not valid[:, 0].all():
            raise ValueCheckError("lead_route.valid: every window needs at least two points, the first valid")
        object.__setattr__(self, "path", path)
        object.__setattr__(self, "speed", speed)
        object.__setattr__(self, "valid", valid)
        object.__setattr__(self, "spacing", float(self.spacing))

    def __len__(self) -> int:
        return self.path.shape[0]

    @property
    def arc_length(self) -> np.ndarray:
        """``[S]`` feet along the route of each point."""
        return self.spacing * np.arange(self.path.shape[1])


def require_plan_form(predictor_name: str, plan_form: str | None, dataset_name: str, dataset_forms: Sequence[str]) -> None:
    """Raise OptionError (one line) when the predictor needs a plan form the data set does not provide."""
    if plan_form is None:
        return
    if plan_form not in PLAN_FORMS:
        raise OptionError(f"predictor {predictor_name!r} declares plan form {plan_form!r}, not one of {', '.join(PLAN_FORMS)}")
    if plan_form not in dataset_forms:
        raise OptionError(
            f"predictor {predictor_name!r} needs the lead's plan ({plan_form}), which data set {dataset_name!r} does not provide"
        )


# --- plan files ---------------------------------------------------------------------------------------


def load_plan_file(path: str | Path, pred_len: int | None = None, frame_rate: float | None = None) -> LeadPlan | LeadRoute:
    """Read a plan file (JSON) as a one-window ``LeadPlan`` or ``LeadRoute``.

    Space-time form: ``{"frame_rate": 10, "first_frame": -120, "positions": [[x, y], ...]}`` with one
    row per frame from first_frame to the horizon's last frame, optional ``"valid": [bool, ...]`` and
    ``"lane": [[x, y], ...]`` (the lane's centre under each frame, see ``LeadPlan.lane``).
    Route form: ``{"spacing": 5.0, "path": [[x, y], ...], "speed": [ft/s, ...]}``, optional ``"valid"``.
    ``pred_len`` (the model's horizon in frames) and ``frame_rate`` are checked where given.
    Errors are one line naming the file and the problem (DataError, ShapeError, ValueCheckError).
    """
    path = Path(path)
    try:
        content = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: no such plan file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: not a JSON plan file ({exc})") from None
    try:
        return plan_from_dict(content, pred_len, frame_rate)
    except (ShapeError, ValueCheckError, DataError, OptionError) as exc:
        raise type(exc)(f"{path}: {exc}") from None


def plan_from_dict(content: Any, pred_len: int | None = None, frame_rate: float | None = None) -> LeadPlan | LeadRoute:
    """``load_plan_file`` for an already parsed JSON object."""
    if not isinstance(content, dict):
        raise DataError(f"expected a JSON object, got {type(content).__name__}")
    if "positions" in content:
        _require(content, ("frame_rate", "first_frame", "positions"), "space-time")
        rate = _number(content, "frame_rate")
        if frame_rate is not None and abs(rate - frame_rate) > 1e-9:
            raise OptionError(f"frame_rate: the plan is at {rate:g} Hz, the data at {frame_rate:g} Hz")
        first = content["first_frame"]
        if not isinstance(first, int) or isinstance(first, bool):
            raise ValueCheckError(f"first_frame: must be an integer, got {first!r}")
        positions = as_float_array("positions", _array(content, "positions"), (None, 2))[None]
        valid = _mask(content, positions.shape[1])
        plan = (
            LeadPlan(positions, valid, first, rate) if pred_len is None else LeadPlan.from_frames(positions, pred_len, first, valid, rate)
        )
        if "lane" not in content:
            return plan
        return replace(plan, lane=as_float_array("lane", _array(content, "lane"), (positions.shape[1], 2))[None])
    if "path" in content:
        _require(content, ("spacing", "path", "speed"), "route")
        route_path = as_float_array("path", _array(content, "path"), (None, 2))
        speed = as_float_array("speed", _array(content, "speed"), (route_path.shape[0],))
        return LeadRoute(route_path[None], speed[None], _mask(content, route_path.shape[0]), _number(content, "spacing"))
    raise DataError('a plan file holds either "positions" (space-time form) or "path" (route form); neither found')


def plan_to_dict(plan: LeadPlan | LeadRoute, window: int = 0) -> dict[str, Any]:
    """The JSON-ready plan-file object of one window of ``plan`` (inverse of ``plan_from_dict``)."""
    if isinstance(plan, LeadPlan):
        content = {
            "frame_rate": plan.frame_rate,
            "first_frame": plan.first_frame,
            "positions": plan.positions[window].tolist(),
            "valid": plan.valid[window].tolist(),
        }
        return content if plan.lane is None else {**content, "lane": plan.lane[window].tolist()}
    return {
        "spacing": plan.spacing,
        "path": plan.path[window].tolist(),
        "speed": plan.speed[window].tolist(),
        "valid": plan.valid[window].tolist(),
    }


def _require(content: dict[str, Any], keys: Sequence[str], form: str) -> None:
    missing = [k for k in keys if k not in content]
    if missing:
        raise DataError(f"{form} plan: missing key(s) {', '.join(missing)}")


def _number(content: dict[str, Any], key: str) -> float:
    value = content[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueCheckError(f"{key}: must be a finite number, got {value!r}")
    return float(value)


def _array(content: dict[str, Any], key: str) -> Any:
    # JSON has no NaN, but Python's parser reads NaN/Infinity literals; None is JSON's null.
    value = content[key]
    if isinstance(value, list) and any(v is None or (isinstance(v, list) and None in v) for v in value):
        raise ValueCheckError(f"{key}: holds null where a number is needed")
    return value


def _mask(content: dict[str, Any], length: int) -> np.ndarray:
    if "valid" not in content:
        return np.ones((1, length), bool)
    valid = content["valid"]
    if not isinstance(valid, list) or len(valid) != length or not all(isinstance(v, bool) for v in valid):
        raise ShapeError(f"valid: expected {length} booleans, one per row")
    return np.array(valid, bool)[None]
