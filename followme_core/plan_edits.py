"""Edits of a lead plan for route design (``followme whatif``): shift it sideways, re-time it, widen its turns.

Every edit takes a ``LeadPlan`` (any number of windows) and returns a new one with the same frames
(``first_frame``, ``pred_len``, ``valid``), so edits combine by composition and repeat freely:
``scale_speed(shift_lateral(plan, 2.0), 1.2)``. Feet and the plan's frame rate; numpy only.

The plan's path is the polyline through its valid frame positions. Beyond its ends the path is
taken to continue straight along its end directions (``EXTENSION_FT``), which a plan driven faster
or a turn widened near an end may reach; say so where that matters.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from followme_core.errors import OptionError, ValueCheckError
from followme_core.geometry import arc_lengths
from followme_core.lead_plan import LeadPlan

#: Bounds of each edit's parameter: (low, high), inclusive.
SHIFT_LATERAL_BOUNDS_FT = (-12.0, 12.0)
SPEED_SCALE_BOUNDS = (0.5, 2.0)
TURN_RADIUS_SCALE_BOUNDS = (0.5, 2.0)

#: How far the path is continued straight past each end, feet.
EXTENSION_FT = 2000.0
#: Arc length over which an end's direction, and a turn's approach and exit direction, are measured.
DIRECTION_BASE_FT = 20.0
#: Turn detection: curvature smoothed over this arc length exceeds ``TURN_CURVATURE`` (1/ft) over a
#: stretch whose heading changes by at least ``TURN_MIN_DEGREES``.
CURVATURE_WINDOW_FT = 15.0
TURN_CURVATURE = 1 / 400.0
TURN_MIN_DEGREES = 30.0
RESAMPLE_FT = 1.0
#: A widened turn starts on the straight before it; how far (ft, and fraction of the distance to
#: the corner) that straight may stray from the approach line before the edit is refused.
STRAIGHT_TOLERANCE_FT = 1.5
STRAIGHT_TOLERANCE_FRACTION = 0.03


def _check_bounds(name: str, value: float, bounds: tuple[float, float], unit: str = "") -> float:
    low, high = bounds
    if not np.isfinite(value) or not low <= value <= high:
        raise OptionError(f"{name}: {value!r}{unit} is outside its bounds [{low:g}, {high:g}]{unit}")
    return float(value)


@dataclass(frozen=True)
class _Path:
    """One window's path: polyline ``xy [S, 2]`` (feet) with arc lengths ``arc [S]``, extended straight
    ``EXTENSION_FT`` before its first and after its last valid point (arc 0 is the first valid point)."""

    xy: np.ndarray
    arc: np.ndarray
    length: float

    def at(self, s: np.ndarray) -> np.ndarray:
        """Positions ``[..., 2]`` at arc lengths ``s`` (feet)."""
        return np.stack([np.interp(s, self.arc, self.xy[:, 0]), np.interp(s, self.arc, self.xy[:, 1])], axis=-1)

    def direction(self, s_from: np.ndarray | float, s_to: np.ndarray | float) -> np.ndarray:
        """Unit direction ``[..., 2]`` of the chord from arc ``s_from`` to ``s_to``."""
        chord = self.at(np.asarray(s_to)) - self.at(np.asarray(s_from))
        return chord / np.linalg.norm(chord, axis=-1, keepdims=True)


def _path_of(xy: np.ndarray) -> _Path:
    """The extended path through frame positions ``xy [F, 2]`` (stops, i.e. repeated points, dropped)."""
    arc = arc_lengths(xy)
    moving = np.concatenate([[True], np.diff(arc) > 1e-9])
    xy, arc = xy[moving], arc[moving]
    if len(xy) < 2:
        raise ValueCheckError("lead plan: the lead does not move over the plan, so its path has no direction to edit")
    core = _Path(xy, arc, float(arc[-1]))
    base = min(DIRECTION_BASE_FT, core.length)
    start = core.direction(0.0, base)
    end = core.direction(core.length - base, core.length)
    xy = np.concatenate([[xy[0] - EXTENSION_FT * start], xy, [xy[-1] + EXTENSION_FT * end]])
    arc = np.concatenate([[-EXTENSION_FT], arc, [core.length + EXTENSION_FT]])
    return _Path(xy, arc, core.length)


def _variants(plan: LeadPlan, values: Sequence[float], edit: Callable[[np.ndarray, int, np.ndarray], np.ndarray]) -> list[LeadPlan]:
    """One plan per value: each window's valid positions become ``edit(valid_xy [F, 2], now, values [V])[v]``
    (``[V, F, 2]``); ``now`` indexes frame 0 in them. The path is worked out once for all values."""
    positions = np.repeat(plan.positions[None], len(values), axis=0)
    for b in range(len(plan)):
        valid = plan.valid[b]
        now = plan.frame_index(0) - int(np.argmax(valid))
        positions[:, b, valid] = edit(plan.positions[b, valid], now, np.asarray(values, float))
    return [plan.with_positions(p) for p in positions]


def shift_lateral(plan: LeadPlan, ft: float) -> LeadPlan:
    """The plan moved ``ft`` feet sideways, normal to its path (positive: to the left of the direction
    of travel, as the vehicle y axis and ``route-follow``'s offsets); its timing is kept frame by frame.

    Each frame's position moves exactly ``|ft|`` along the path's normal there, so on a straight the
    new path is a parallel line ``|ft|`` away and on an arc of radius R one of radius R -/+ ``ft``.
    """
    return edit_variants(plan, "shift_lateral", [ft])[0]


def _shifted(xy: np.ndarray, now: int, feet: np.ndarray) -> np.ndarray:
    path = _path_of(xy)
    s = np.clip(arc_lengths(xy), 0.0, path.length)
    # The chord over a short symmetric arc is the tangent (exactly so on a circle).
    half = min(RESAMPLE_FT, path.length / 2)
    tangent = path.direction(s - half, s + half)
    left = np.stack([-tangent[:, 1], tangent[:, 0]], axis=-1)
    return xy + feet[:, None, None] * left


def scale_speed(plan: LeadPlan, x: float) -> LeadPlan:
    """The same path played ``x`` times as fast from now on: the frames up to frame 0 keep their
    positions (the lead has driven them; frame 0 is observed), and frame ``j > 0`` takes the position
    the plan had at frame ``x * j``, so a stop stays where it was and lasts ``1 / x`` as long.

    A faster plan runs past the plan's last frame: it goes on at its last speed, straight along the
    end direction.
    """
    return edit_variants(plan, "speed_scale", [x])[0]


def _retimed(xy: np.ndarray, now: int, scales: np.ndarray) -> np.ndarray:
    path = _path_of(xy)
    s = arc_lengths(xy)
    now = max(now, 0)
    last = len(s) - 1
    warped = now + scales[:, None] * (np.arange(now + 1, len(s)) - now)  # [V, F - now - 1] frames
    last_speed = s[-1] - s[-2] if last else 0.0
    retimed = np.repeat(xy[None], len(scales), axis=0)
    retimed[:, now + 1 :] = path.at(np.interp(warped, np.arange(len(s)), s) + last_speed * np.maximum(warped - last, 0.0))
    return retimed


@dataclass(frozen=True)
class Turn:
    """A turn of a path: it starts at arc ``start`` and ends at ``end`` (feet), on lines through
    ``start_xy`` and ``end_xy`` (directions ``approach``, ``exit``) that meet at ``corner``."""

    start: float
    end: float
    start_xy: np.ndarray
    end_xy: np.ndarray
    approach: np.ndarray
    exit: np.ndarray
    corner: np.ndarray

    @property
    def heading_change_degrees(self) -> float:
        cross = self.approach[0] * self.exit[1] - self.approach[1] * self.exit[0]
        return float(np.degrees(np.arctan2(cross, self.approach @ self.exit)))


def find_turns(xy: np.ndarray) -> list[Turn]:
    """The turns the lead completes along frame positions ``xy [F, 2]`` (feet), in order.

    A turn is a stretch whose curvature, smoothed over ``CURVATURE_WINDOW_FT``, exceeds
    ``TURN_CURVATURE`` and whose heading changes by at least ``TURN_MIN_DEGREES``; a turn the plan
    enters or leaves beyond its ends is not counted.
    """
    path = _path_of(xy)
    s = np.arange(0.0, path.length + RESAMPLE_FT / 2, RESAMPLE_FT)
    if len(s) < 4:
        return []
    step = np.diff(path.at(s), axis=0)
    heading = np.unwrap(np.arctan2(step[:, 1], step[:, 0]))
    window = max(int(round(CURVATURE_WINDOW_FT / RESAMPLE_FT)), 1)
    curvature = np.convolve(np.diff(heading) / RESAMPLE_FT, np.ones(window) / window, mode="same")
    turning = np.abs(curvature) > TURN_CURVATURE
    edges = np.flatnonzero(np.diff(np.concatenate([[0], turning.astype(np.int8), [0]])))
    turns = []
    for first, last in zip(edges[0::2], edges[1::2]):
        # Sample i of ``curvature`` lies between steps i and i+1, i.e. at s[i + 1].
        start, end = s[first], s[min(last + 1, len(s) - 1)]
        if first == 0 or last >= len(curvature) or abs(heading[last] - heading[first]) < np.radians(TURN_MIN_DEGREES):
            continue
        approach = path.direction(start - DIRECTION_BASE_FT, start)
        exit_ = path.direction(end, end + DIRECTION_BASE_FT)
        start_xy, end_xy = path.at(np.array(start)), path.at(np.array(end))
        cross = approach[0] * exit_[1] - approach[1] * exit_[0]
        if abs(cross) < np.sin(np.radians(TURN_MIN_DEGREES)):
            continue  # a U-turn or an S-bend: no corner to scale about
        # start + u * approach == end - w * exit
        u, w = np.linalg.solve(np.stack([approach, exit_], axis=1), end_xy - start_xy)
        if u <= 0 or w <= 0:
            continue
        turns.append(Turn(float(start), float(end), start_xy, end_xy, approach, exit_, start_xy + u * approach))
    return turns


def scale_turn_radius(plan: LeadPlan, x: float) -> LeadPlan:
    """The plan with every turn it completes taken with ``x`` times its radius (wider above 1, tighter below).

    Each turn is scaled about its corner (where its approach and exit lines meet): a homothety, so an
    arc of radius R between two straights becomes one of radius ``x R`` tangent to the same
    straights, starting and ending ``x`` times as far from the corner. The lead keeps its timing
    outside the edited stretch of road and takes the same time through it. A plan without a turn
    comes back unchanged (``find_turns`` tells). Widened turns need straight road before and after
    them: an edit that reaches into the next turn is refused.
    """
    return edit_variants(plan, "turn_radius_scale", [x])[0]


def _turns_scaled(xy: np.ndarray, now: int, scales: np.ndarray) -> np.ndarray:
    path = _path_of(xy)
    turns = find_turns(xy)
    out = np.empty((len(scales), *xy.shape))
    for v, x in enumerate(scales):
        sections = [_scaled_turn(path, turn, x) for turn in turns]
        for (lo, hi, _), (next_lo, _, _) in zip(sections, sections[1:]):
            if hi > next_lo:
                raise OptionError(f"turn_radius_scale: {x:g} makes the turns at {lo:.0f} ft and {next_lo:.0f} ft along the plan overlap")
        out[v] = _reroute(path, sections, arc_lengths(xy)) if sections else xy
    return out


def _scaled_turn(path: _Path, turn: Turn, x: float) -> tuple[float, float, np.ndarray]:
    """``(lo, hi, xy)``: the stretch ``[lo, hi]`` of arc (feet) that scaling ``turn`` by ``x`` replaces,
    and the polyline ``xy [M, 2]`` that replaces it."""
    to_start = float(np.linalg.norm(turn.start_xy - turn.corner))
    to_end = float(np.linalg.norm(turn.end_xy - turn.corner))
    inside = path.arc[(path.arc > turn.start) & (path.arc < turn.end)]
    arc_points = path.at(np.concatenate([[turn.start], inside, [turn.end]]))
    scaled = turn.corner + x * (arc_points - turn.corner)
    if x >= 1:
        lo, hi = turn.start - (x - 1) * to_start, turn.end + (x - 1) * to_end
        # The ends are on the straights (checked below); joining at the path's own points keeps arc lengths exact.
        scaled[0], scaled[-1] = path.at(np.array(lo)), path.at(np.array(hi))
        for s, anchor, direction in ((lo, turn.start_xy, turn.approach), (hi, turn.end_xy, turn.exit)):
            offset = path.at(np.array(s)) - anchor
            off_line = abs(offset[0] * direction[1] - offset[1] * direction[0])
            if off_line > STRAIGHT_TOLERANCE_FT + STRAIGHT_TOLERANCE_FRACTION * (x - 1) * max(to_start, to_end):
                raise OptionError(
                    f"turn_radius_scale: {x:g} widens the turn at {turn.start:.0f} ft along the plan beyond the straight road around it "
                    f"({off_line:.1f} ft off its line)"
                )
        return lo, hi, scaled
    # Tighter: the straights run on to the smaller turn.
    return turn.start, turn.end, np.concatenate([[turn.start_xy], scaled, [turn.end_xy]])


def _reroute(path: _Path, sections: list[tuple[float, float, np.ndarray]], frame_arc: np.ndarray) -> np.ndarray:
    """Frame positions ``[F, 2]`` on ``path`` with each stretch ``[lo, hi]`` replaced by its polyline; a
    frame inside a stretch goes the same fraction of the way along its replacement."""
    # Pieces of the new path (polylines) and the map old arc -> new arc at the stretch ends.
    pieces: list[np.ndarray] = []
    cursor, offset = path.arc[0], 0.0
    old_knots, new_knots = [cursor], [cursor]
    for lo, hi, xy in sections:
        keep = (path.arc >= cursor) & (path.arc < lo)
        pieces.append(np.concatenate([path.xy[keep], path.at(np.array([lo]))]))
        length = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
        old_knots += [lo, hi]
        new_knots += [lo + offset, lo + offset + length]
        pieces.append(xy)
        offset += length - (hi - lo)
        cursor = hi
    keep = path.arc > cursor
    pieces.append(np.concatenate([path.at(np.array([cursor])), path.xy[keep]]))
    old_knots.append(path.arc[-1])
    new_knots.append(path.arc[-1] + offset)
    xy = np.concatenate(pieces)
    arc = path.arc[0] + arc_lengths(xy)
    moving = np.concatenate([[True], np.diff(arc) > 1e-9])
    rerouted = _Path(xy[moving], arc[moving], path.length + offset)
    return rerouted.at(np.interp(frame_arc, old_knots, new_knots))


#: The edits by the names the CLI and ``whatif`` use: name -> (function of many values, bounds, unit, identity value).
EDITS: dict[str, tuple[Callable[[np.ndarray, int, np.ndarray], np.ndarray], tuple[float, float], str, float]] = {
    "shift_lateral": (_shifted, SHIFT_LATERAL_BOUNDS_FT, " ft", 0.0),
    "speed_scale": (_retimed, SPEED_SCALE_BOUNDS, "", 1.0),
    "turn_radius_scale": (_turns_scaled, TURN_RADIUS_SCALE_BOUNDS, "", 1.0),
}
#: The order ``apply_edits`` applies edits in: geometry of turns, then the sideways shift, then the clock.
EDIT_ORDER = ("turn_radius_scale", "shift_lateral", "speed_scale")


def edit_variants(plan: LeadPlan, name: str, values: Sequence[float]) -> list[LeadPlan]:
    """``plan`` edited by edit ``name`` once per value (the path worked out once); bounds checked first."""
    if name not in EDITS:
        raise OptionError(f"plan edit {name!r} is not one of {', '.join(EDITS)}")
    edit, bounds, unit, _ = EDITS[name]
    return _variants(plan, [_check_bounds(name, v, bounds, unit) for v in values], edit)


def apply_edits(plan: LeadPlan, edits: dict[str, float]) -> LeadPlan:
    """``plan`` with the named edits applied (turn radius, then lateral shift, then speed); values at
    their identity are skipped. Unknown names are one-line errors listing the known ones."""
    unknown = sorted(set(edits) - set(EDITS))
    if unknown:
        raise OptionError(f"plan edit {unknown[0]!r} is not one of {', '.join(EDITS)}")
    for name in EDIT_ORDER:
        value = edits.get(name, EDITS[name][3])
        if value != EDITS[name][3]:
            (plan,) = edit_variants(plan, name, [value])
    return plan
