"""Route design: what a driver will do on each candidate lead plan (``followme whatif``).

Given one observed scene and candidate lead plans, a plan-using predictor predicts the ego on each
(all candidates in one batched call: ``predict_plans`` where the predictor has it, which does the
scene's part of the work once, else ``predict`` of the scene repeated once per plan), and the predicted samples are summarised by how
they follow the lead: lateral deviation from its path, time gap, closest approach, lane exits.
These are the model's predictions, not measurements of drivers. Numpy only (no torch).

All candidates of a scene are one window repeated, so they share the window's noise draws (common
random numbers): differences between candidates come from the plans, not from the sampling.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from followme_core.errors import OptionError, ShapeError
from followme_core.interfaces import CandidatePlansPredictor, Predictor
from followme_core.lead_plan import LeadPlan
from followme_core.memory import MEMORY_ENV, check_memory
from followme_core.plan_edits import EDIT_ORDER, EDITS, edit_variants
from followme_core.scene import Batch, Scene
from followme_core.validation import check_shape

#: Lane width assumed for lane exits: 12 ft (the US standard lane, and the synthetic scenes'), about the
#: lane the plan is laid in (``LeadPlan.lane``: an edited plan's is the recorded route's, the road not
#: moving with the route), or the lead's path where the plan names none; a sample leaves the lane when
#: its centre is more than half a lane from that centre line.
LANE_WIDTH_FT = 12.0

#: The per-candidate summaries, name -> description (unit in the name).
MEASURES = {
    "lateral_deviation_ft": "expected |lateral offset| of the ego from the lead's path, over samples and steps",
    "lateral_spread_ft": "spread (std over samples) of the lateral offset, averaged over steps",
    "lateral_offset_ft": "expected signed lateral offset (positive: left of the lead's path)",
    "time_gap_s": "expected time since the lead was where the ego is, over samples and steps",
    "time_gap_min_s": "expected smallest time gap of a sample over the horizon",
    "closest_approach_ft": "expected smallest distance of a sample to the lead's planned position (centre to centre)",
    "closest_approach_min_ft": "smallest distance of any sample to the lead's planned position",
    "lane_exit_fraction": "fraction of samples whose centre leaves the lane (|offset from its centre| > lane width / 2) at some step",
    "speed_ft_s": "expected mean speed of the ego over the horizon (distance travelled / time)",
}

#: Objectives ``optimise`` minimises: CLI name -> measure.
OBJECTIVES = {"lateral-deviation": "lateral_deviation_ft", "lateral-spread": "lateral_spread_ft", "lane-exit": "lane_exit_fraction"}

#: Segment jumps the samples' centre makes from its first guess, and a sample point from its centre's
#: segment, and the most segments per jump (a plan segment is one frame of the lead's travel, 4-6 ft at 30-40 mph).
_CENTRE_JUMPS, _JUMPS, _MAX_JUMP = 3, 2, 8

#: Sample points projected at a time: 256 kB per float64 temporary.
_POINTS_PER_CHUNK = 32768


@dataclass(frozen=True)
class Candidate:
    """One candidate lead plan (one window) with a label and the edits that made it, if any."""

    label: str
    plan: LeadPlan
    edits: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class WhatIfResult:
    """The prediction on one candidate: ``samples [K, T_pred, 2]`` feet (map frame) and ``measures``."""

    label: str
    edits: Mapping[str, float]
    samples: np.ndarray
    measures: Mapping[str, float]

    def to_dict(self, with_samples: bool = False) -> dict[str, Any]:
        out: dict[str, Any] = {"label": self.label, "edits": dict(self.edits), "measures": dict(self.measures)}
        if with_samples:
            out["samples"] = self.samples.round(4).tolist()
        return out


def _moving_segments(plan: LeadPlan) -> tuple[_Segments, np.ndarray]:
    """The plan's path as segments between consecutive frames where the lead moves, and the plan column
    each starts at ``[C, S]``; rows padded with their last moving segment. Dropping the standing-still
    segments makes a point at a stop belong to the frame the lead got there."""
    x, y = plan.positions[..., 0], plan.positions[..., 1]
    dx, dy = np.diff(x, axis=1), np.diff(y, axis=1)
    moving = dx * dx + dy * dy > 1e-12
    if not moving.any(axis=1).all():
        raise OptionError(f"plan: the lead does not move in window {int(np.argmin(moving.any(axis=1)))}, so it has no path to follow")
    num, segments = moving.shape
    count = moving.sum(axis=1)
    kept = np.flatnonzero(moving)  # the moving segments' flat indices, row by row
    row_start = np.cumsum(count) - count
    flat = kept[row_start[:, None] + np.minimum(np.arange(segments), count[:, None] - 1)]  # [C, S]
    start = (flat + np.arange(num)[:, None]).ravel()  # a row of positions is one longer than its row of segments
    path = _Segments(segments, x.ravel().take(start), y.ravel().take(start), dx.ravel().take(flat.ravel()), dy.ravel().take(flat.ravel()))
    return path, flat - segments * np.arange(num)[:, None]


class _Segments:
    """Segments of C paths of S segments each as flat coordinate arrays, for fast gathers: start
    ``(ax, ay)`` and vector ``(dx, dy)``, each ``[C * S]``; segment ``i`` of path ``c`` is entry ``c * S + i``.

    A point's fraction along a segment is ``q . e - e0`` with ``e = d / |d|^2``, and its signed offset
    ``q . n - n0`` with ``n`` the unit left normal, so each projection gathers three numbers per
    segment and point, not five (the constants are exact to ~1e-12 ft at map coordinates of 1e4 ft).
    """

    def __init__(self, count: int, ax: np.ndarray, ay: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> None:
        self.count = count
        self.ax, self.ay, self.dx, self.dy = ax, ay, dx, dy
        self.length2 = dx * dx + dy * dy
        self.ex, self.ey = dx / self.length2, dy / self.length2
        self.e0 = ax * self.ex + ay * self.ey
        self.length = np.sqrt(self.length2)
        self.nx, self.ny = -dy / self.length, dx / self.length
        self.n0 = ax * self.nx + ay * self.ny

    def fraction(self, flat_index: np.ndarray, qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
        """The unclipped fraction along each segment ``flat_index`` of the projection of ``(qx, qy)``."""
        return qx * self.ex.take(flat_index) + qy * self.ey.take(flat_index) - self.e0.take(flat_index)

    def lateral(self, flat_index: np.ndarray, qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
        """The signed offset (left positive) of each point ``(qx, qy)`` from the line of its segment ``flat_index``."""
        return qx * self.nx.take(flat_index) + qy * self.ny.take(flat_index) - self.n0.take(flat_index)

    def nearest(self, q: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Of segments ``index [C, M, W]`` the nearest to each point ``q [C, M, 2]``: its fraction along
        the segment, the point's signed offset (left positive) and its index, each ``[C, M]``."""
        flat = index + self.count * np.arange(len(index))[:, None, None]
        qx, qy = q[..., 0, None], q[..., 1, None]
        dx, dy = self.dx.take(flat), self.dy.take(flat)
        rx, ry = qx - self.ax.take(flat), qy - self.ay.take(flat)
        length2 = self.length2.take(flat)
        u = np.clip((rx * dx + ry * dy) / length2, 0.0, 1.0)
        best = ((rx - u * dx) ** 2 + (ry - u * dy) ** 2).argmin(-1)[..., None]

        def pick(v: np.ndarray) -> np.ndarray:
            return np.take_along_axis(v, best, -1)[..., 0]

        length = np.sqrt(pick(length2))
        return pick(u), (pick(dx) * pick(ry) - pick(dy) * pick(rx)) / length, pick(index)


class _Projector:
    """``project_onto_plan``'s search made ready for ``points [C, K, T, 2]``: each window's path as segments and
    each step's centre segment, so that the points themselves are projected a few windows at a time
    (``rows``), their temporaries staying in cache."""

    def __init__(self, points: np.ndarray, plan: LeadPlan, start: np.ndarray) -> None:
        num = points.shape[0]
        check_shape("plan", plan.positions, (num, None, 2))
        self.path, self.column = _moving_segments(plan)
        self.first_frame = plan.first_frame
        segments = self.path.count
        self.first = segments * np.arange(num)[:, None]
        self.last = self.first + segments - 1
        everything = np.broadcast_to(np.arange(segments), (num, 1, segments))
        u0, _, nearest = self.path.nearest(start[:, None], everything)  # [C, 1]
        length = self.path.length.reshape(num, segments)
        arc = np.concatenate([np.zeros((num, 1)), np.cumsum(length, axis=1)], axis=1)  # [C, S + 1] at segment starts
        centre = points.mean(axis=1)  # [C, T, 2]
        travelled = np.cumsum(np.linalg.norm(np.diff(centre, axis=1, prepend=start[:, None]), axis=-1), axis=1)  # [C, T]
        reached = np.take_along_axis(arc, nearest, 1) + u0 * np.take_along_axis(length, nearest, 1) + travelled
        centre_index = np.clip(_count_at_most(arc[:, 1:-1], reached), 0, segments - 1) + self.first  # [C, T]
        self.centre_index = _jump(self.path, centre_index, self.first, self.last, centre[..., 0], centre[..., 1], _CENTRE_JUMPS)

    def project(self, rows: slice, qx: np.ndarray, qy: np.ndarray, with_frame: bool = True) -> tuple[np.ndarray | None, np.ndarray]:
        """``frame`` (None unless ``with_frame``) and ``lateral``, each ``[c, K, T]``, of the points ``(qx, qy)``
        (``[c, K, T]`` each) of windows ``rows``; every sample of a step starts from its centre's segment."""
        index, fraction = _place_points(self.path, self.centre_index[rows, None], self.first[rows, None], self.last[rows, None], qx, qy)
        frame = self.first_frame + self.column.ravel().take(index) + np.clip(fraction, 0.0, 1.0) if with_frame else None
        return frame, self.path.lateral(index, qx, qy)


def _chunks(num: int, points_per_window: int) -> list[slice]:
    """Slices of ``num`` windows of about ``_POINTS_PER_CHUNK`` points each (at least one window)."""
    size = max(1, _POINTS_PER_CHUNK // points_per_window)
    return [slice(i, i + size) for i in range(0, num, size)]


def _coordinates(points: np.ndarray, rows: slice) -> tuple[np.ndarray, np.ndarray]:
    """The x and y of ``points [C, K, T, 2]``'s windows ``rows``, each contiguous ``[c, K, T]``."""
    return np.ascontiguousarray(points[rows, ..., 0]), np.ascontiguousarray(points[rows, ..., 1])


def project_onto_plan(points: np.ndarray, plan: LeadPlan, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest points of each window's planned path to ``points [C, K, T, 2]`` (feet, one trajectory per ``[c, k]``).

    The search is local, so a path that comes back near itself is not confused: the centre of each
    window's samples at step t is first placed on the path as far along it from the point nearest
    ``start [C, 2]`` (the ego's last observed position) as the centre has travelled by then; each
    sample point starts from its step's centre segment; both then jump whole segments along the
    path until their projection falls inside one (``_CENTRE_JUMPS`` and ``_JUMPS`` times, at most
    ``_MAX_JUMP`` segments a jump). Near a vertex at a bend the segment found may be the neighbour of the nearest one; the
    offset then differs by a fraction of the bend's sagitta over one frame's travel (hundredths of a foot).

    Returns:
        frame ``[C, K, T]``: the (fractional) plan frame of the nearest point, i.e. when the lead is
        planned to be there, relative to the ego's last observed frame; lateral ``[C, K, T]``: the
        signed distance in feet, positive to the left of the lead's direction of travel.
    """
    projector = _Projector(points, plan, start)
    frame, lateral = np.empty(points.shape[:-1]), np.empty(points.shape[:-1])
    for rows in _chunks(len(points), points.shape[1] * points.shape[2]):
        frame[rows], lateral[rows] = projector.project(rows, *_coordinates(points, rows))
    return frame, lateral


def _count_at_most(rows: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``[C, M]``: how many entries of each sorted row of ``rows [C, N]`` are at most each of ``values [C, M]``
    (one ``searchsorted`` over all rows at once, each row shifted past the one before it)."""
    shift = (np.abs(rows).max(initial=0.0) + np.abs(values).max(initial=0.0) + 1.0) * 2.0 * np.arange(len(rows))[:, None]
    found = np.searchsorted((rows + shift).ravel(), (values + shift).ravel(), side="right").reshape(values.shape)
    return found - rows.shape[1] * np.arange(len(rows))[:, None]


def _jumped(index: np.ndarray, fraction: np.ndarray, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """Flat segment indices ``index`` moved along each path (``first .. last``), whole segments at a time
    (at most ``_MAX_JUMP``), by the unclipped ``fraction`` of a point's projection along them."""
    step = np.floor(np.clip(fraction, -_MAX_JUMP, _MAX_JUMP)).astype(np.int64)
    return np.minimum(np.maximum(index + step, first), last)  # np.clip with array bounds is slower


def _jump(
    path: _Segments, index: np.ndarray, first: np.ndarray, last: np.ndarray, qx: np.ndarray, qy: np.ndarray, jumps: int
) -> np.ndarray:
    """Flat segment indices ``index [C, M]`` moved along each path (``first .. last [C, 1]``), ``jumps`` times,
    towards the segment each point ``(qx, qy)`` projects into."""
    for _ in range(jumps):
        moved = _jumped(index, path.fraction(index, qx, qy), first, last)
        if np.array_equal(moved, index):  # settled: every later jump would stay too
            break
        index = moved
    return index


def _place_points(
    path: _Segments, centre_index: np.ndarray, first: np.ndarray, last: np.ndarray, qx: np.ndarray, qy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each point's segment (flat) after ``_JUMPS`` jumps from its step's centre segment ``centre_index [c, 1, T]``,
    and the unclipped fraction along it, each ``[c, K, T]``. The first jump reads the centre's segment once
    per step, broadcast over the samples; after each later one only the points it moved are projected
    again (on the whatif benchmark's turning scene, the second jump moves about 10% of them)."""
    index = _jumped(centre_index, path.fraction(centre_index, qx, qy), first, last)
    fraction = path.fraction(index, qx, qy)
    for _ in range(_JUMPS - 1):
        moved = _jumped(index, fraction, first, last)
        again = np.flatnonzero(moved != index)
        if not again.size:
            break
        fraction.ravel()[again] = path.fraction(moved.ravel()[again], qx.ravel()[again], qy.ravel()[again])
        index = moved
    return index, fraction


def _norm(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """``sqrt(dx^2 + dy^2)``, several times faster than ``np.hypot`` (which guards against overflow no
    distance in feet comes near)."""
    out = dx * dx
    out += dy * dy
    return np.sqrt(out, out=out)


def following_measures(
    samples: np.ndarray, plan: LeadPlan, start: np.ndarray, lane_width_ft: float = LANE_WIDTH_FT
) -> dict[str, np.ndarray]:
    """``MEASURES`` of ``samples [C, K, T, 2]`` (feet) against each window's plan (C windows); each ``[C]``.

    ``start [C, 2]`` is the ego's last observed position. Time gaps are in seconds at the plan's
    frame rate; a sample ahead of the lead's planned position has a negative time gap. Worked a few
    windows at a time (``_chunks``), so that every temporary stays in cache.
    """
    num, _, steps, _ = samples.shape
    on_plan = _Projector(samples, plan, start)
    on_lane = None if plan.lane is None else _Projector(samples, plan.lane_plan(), start)
    lead = plan.future[:, None, :steps]  # [C, 1, T, 2]
    measures = {name: np.empty(num) for name in MEASURES}
    for rows in _chunks(num, samples.shape[1] * steps):
        x, y = _coordinates(samples, rows)
        frame, lateral = on_plan.project(rows, x, y)
        from_lane = lateral if on_lane is None else on_lane.project(rows, x, y, with_frame=False)[1]
        gap = (np.arange(1, steps + 1) - frame) / plan.frame_rate  # [c, K, T]
        closest = _norm(x - lead[rows, ..., 0], y - lead[rows, ..., 1]).min(axis=-1)  # [c, K]
        first_step = _norm(x[..., 0] - start[rows, None, 0], y[..., 0] - start[rows, None, 1])
        travelled = first_step + _norm(np.diff(x, axis=-1), np.diff(y, axis=-1)).sum(axis=-1)  # [c, K] ft
        for name, value in (
            ("lateral_deviation_ft", np.abs(lateral).mean(axis=(1, 2))),
            ("lateral_spread_ft", lateral.std(axis=1).mean(axis=-1)),
            ("lateral_offset_ft", lateral.mean(axis=(1, 2))),
            ("time_gap_s", gap.mean(axis=(1, 2))),
            ("time_gap_min_s", gap.min(axis=-1).mean(axis=-1)),
            ("closest_approach_ft", closest.mean(axis=-1)),
            ("closest_approach_min_ft", closest.min(axis=-1)),
            ("lane_exit_fraction", (np.abs(from_lane) > lane_width_ft / 2).any(axis=-1).mean(axis=-1)),
            ("speed_ft_s", travelled.mean(axis=-1) * plan.frame_rate / steps),
        ):
            measures[name][rows] = value
    return measures


def _as_candidates(plans: Sequence[Candidate | LeadPlan] | LeadPlan) -> list[Candidate]:
    if isinstance(plans, LeadPlan):
        return [Candidate(f"plan {i}", plans.select(np.array([i]))) for i in range(len(plans))]
    candidates = []
    for i, plan in enumerate(plans):
        if isinstance(plan, Candidate):
            candidates.append(plan)
        elif isinstance(plan, LeadPlan):
            candidates.append(Candidate(f"plan {i}", plan))
        else:
            raise OptionError(
                f"plans: candidate {i} is a {type(plan).__name__}, not a space-time LeadPlan (whatif needs the plan's clock for time gaps)"
            )
    if not candidates:
        raise OptionError("plans: give at least one candidate plan")
    for candidate in candidates:
        if len(candidate.plan) != 1:
            raise ShapeError(f"plans: candidate {candidate.label!r} holds {len(candidate.plan)} windows; give one plan per candidate")
    return candidates


def plan_model(model: Predictor | str | Path, threads: int = 1) -> Predictor:
    """``model`` itself, or the exported ``.onnx`` model at that path (run by onnxruntime with ``threads``, no torch)."""
    if isinstance(model, Predictor):
        return model
    from followme_core.runtime import OnnxPredictor

    return OnnxPredictor(model, threads)


def whatif(
    predictor: Predictor | str | Path,
    scene: Scene,
    plans: Sequence[Candidate | LeadPlan] | LeadPlan,
    num_samples: int = 20,
    seed: int = 0,
    lane_width_ft: float = LANE_WIDTH_FT,
    threads: int = 1,
) -> list[WhatIfResult]:
    """The ego of ``scene`` predicted on each candidate plan, with its following ``MEASURES``
    (``followme_core.api.whatif``).

    ``predictor`` must use the lead's plan (``plan_form`` not None): route-follow, idm, a plan
    STGCNN, eager or exported (``OnnxPredictor``, or the path of its ``.onnx``, run with ``threads``).
    Every candidate must reach the predictor's horizon (``plan.pred_len``) and share one
    ``first_frame``; all run in one call (``CandidatePlansPredictor.predict_plans`` where the
    predictor is one, else ``predict``).
    """
    predictor = plan_model(predictor, threads)
    if getattr(predictor, "plan_form", None) is None:
        raise OptionError(
            f"predictor {predictor.name!r} takes no lead plan, so candidate plans cannot change its prediction; use a plan-using predictor"
        )
    candidates = _as_candidates(plans)
    pred_len = getattr(predictor, "pred_len", None)
    for candidate in candidates:
        if pred_len is not None and candidate.plan.pred_len != pred_len:
            raise ShapeError(f"plan {candidate.label!r}: reaches frame {candidate.plan.pred_len}; the model predicts {pred_len} frames")
        if scene.future is not None and candidate.plan.pred_len != len(scene.future):
            raise ShapeError(
                f"plan {candidate.label!r}: reaches frame {candidate.plan.pred_len}; the scene's future has {len(scene.future)} frames"
            )
    plan = LeadPlan.concatenate([c.plan for c in candidates])
    if isinstance(predictor, CandidatePlansPredictor):
        samples = predictor.predict_plans(scene, plan, num_samples, seed)  # [C, K, T, 2]
    else:
        samples = predictor.predict(Batch.for_plans(scene, plan), num_samples, seed)
    start = np.broadcast_to(scene.obs[-1, 0], (len(candidates), 2))
    measures = following_measures(samples, plan, start, lane_width_ft)
    return [
        WhatIfResult(c.label, dict(c.edits), samples[i], {name: float(values[i]) for name, values in measures.items()})
        for i, c in enumerate(candidates)
    ]


def no_reaction_measures(
    unedited: WhatIfResult, plans: Sequence[Candidate], start: np.ndarray, lane_width_ft: float = LANE_WIDTH_FT
) -> list[dict[str, float]]:
    """The no-reaction reference of each candidate: the ``MEASURES`` of ``unedited``'s samples (the prediction on
    the unedited plan) scored against each candidate's plan; ``start [2]`` the ego's last observed position.

    A driver who ignored the edit would score this; the prediction's change beyond it is the model's response,
    the rest the edit's geometry alone (a path moved away from where the ego drives anyway).
    """
    plan = LeadPlan.concatenate([c.plan for c in plans])
    samples = np.broadcast_to(unedited.samples, (len(plans), *unedited.samples.shape))
    measures = following_measures(samples, plan, np.broadcast_to(start, (len(plans), 2)), lane_width_ft)
    return [{name: float(values[i]) for name, values in measures.items()} for i in range(len(plans))]


def outside_variation(edits: Mapping[str, float], variation: Mapping[str, tuple[float, float]]) -> list[str]:
    """The names of ``edits`` (edit name -> value) outside ``variation`` (edit name -> (low, high), the range the
    training plans covered, ``Dataset.plan_variation``), in ``EDIT_ORDER``; an edit the variation does not name
    counts as outside (its training plans never varied that way)."""
    outside = []
    for name in EDIT_ORDER:
        if name in edits:
            low, high = variation.get(name, (np.nan, np.nan))
            # A small tolerance: 1.333 typed for 40/30 is inside.
            if not (low - 1e-3 <= float(edits[name]) <= high + 1e-3):
                outside.append(name)
    return outside


def edit_label(edits: Mapping[str, float]) -> str:
    """``{"shift_lateral": 2.0, "speed_scale": 1.2}`` -> ``"shift_lateral=2 speed_scale=1.2"``; ``"recorded"`` for none."""
    return " ".join(f"{name}={value:g}" for name, value in edits.items()) or "recorded"


def edit_grid(grid: Mapping[str, Sequence[float]]) -> list[dict[str, float]]:
    """Every combination of the ``grid``'s values (edit name -> values), in the grid's order."""
    unknown = sorted(set(grid) - set(EDITS))
    if unknown:
        raise OptionError(f"plan edit {unknown[0]!r} is not one of {', '.join(EDITS)}")
    names = list(grid)
    return [dict(zip(names, values)) for values in itertools.product(*(grid[name] for name in names))]


def edited_candidates(base: LeadPlan, grid: Mapping[str, Sequence[float]], include_base: bool = True) -> list[Candidate]:
    """The recorded plan (first, when ``include_base``) and ``base`` edited by every combination of ``grid``
    (in the grid's order), each combination applied in ``EDIT_ORDER``.

    Work is shared level by level: each turn-radius value is applied once, each set of shifts once per
    turn-radius value, each set of speed scales once per (turn radius, shift) plan.
    """
    combos = edit_grid(grid)
    levels = [name for name in EDIT_ORDER if name in grid]
    plans: dict[tuple[float, ...], LeadPlan] = {(): base}
    for name in levels:
        values = list(dict.fromkeys(float(v) for v in grid[name]))
        plans = {key + (value,): plan for key, parent in plans.items() for value, plan in zip(values, edit_variants(parent, name, values))}
    candidates = [Candidate("recorded", base)] if include_base else []
    return candidates + [Candidate(edit_label(edits), plans[tuple(float(edits[name]) for name in levels)], edits) for edits in combos]


@dataclass(frozen=True)
class OptimiseResult:
    """What ``optimise`` found: the ``best`` feasible candidate, the ``recorded`` plan's result, all edited
    candidates' ``results`` and the ``feasible`` ones (meeting the time-gap floor), in grid order."""

    objective: str
    min_time_gap_s: float | None
    best: WhatIfResult | None
    recorded: WhatIfResult
    results: list[WhatIfResult]
    feasible: list[WhatIfResult]
    #: The best candidate's plan (one window), None when no candidate is feasible.
    best_plan: LeadPlan | None = None

    @property
    def measure(self) -> str:
        """The measure the objective minimises (a key of ``MEASURES``)."""
        return OBJECTIVES[self.objective]

    @property
    def improvement(self) -> float | None:
        """How much lower the objective is on the best candidate than on the recorded plan."""
        return None if self.best is None else self.recorded.measures[self.measure] - self.best.measures[self.measure]


def candidate_bytes(num_samples: int, pred_len: int, plan_frames: int) -> int:
    """Memory one candidate of a batched what-if call takes: about twelve float64 copies of its samples
    ``[K, T, 2]`` (the prediction, positions, measures' temporaries) and four of its plan ``[P, 2]``
    (measured with route-follow: 318 KB a candidate at K = 20, 8 s, P = 201)."""
    return 8 * (24 * num_samples * pred_len + 8 * plan_frames)


def optimise(
    predictor: Predictor | str | Path,
    scene: Scene,
    base: LeadPlan,
    grid: Mapping[str, Sequence[float]],
    objective: str = "lateral-deviation",
    min_time_gap_s: float | None = None,
    num_samples: int = 20,
    seed: int = 0,
    lane_width_ft: float = LANE_WIDTH_FT,
    threads: int = 1,
) -> OptimiseResult:
    """Exhaustive grid search (``followme_core.api.optimise_plan``): every combination of ``grid`` (edit name ->
    values, e.g. ``{"shift_lateral": [-2, 0, 2]}``) applied to ``base``, predicted in one batched call
    (``predictor`` as ``whatif`` takes it); the best is the feasible candidate (expected smallest time gap
    ``time_gap_min_s`` at least ``min_time_gap_s``, where given) with the lowest ``objective``
    (a key of ``OBJECTIVES``); ties go to the first in grid order. Deterministic for a seed.
    """
    if objective not in OBJECTIVES:
        raise OptionError(f"objective {objective!r} is not one of {', '.join(OBJECTIVES)}")
    count = 1 + int(np.prod([len(values) for values in grid.values()], dtype=float))
    check_memory(
        f"--optimise over {count - 1:,} candidates with {num_samples} samples each",
        count * candidate_bytes(num_samples, base.pred_len, base.positions.shape[1]),
        "use fewer values per --grid edit (its COUNT) or fewer --samples, search a coarse grid first and then a fine one "
        f"around its best, or raise {MEMORY_ENV}",
    )
    candidates = edited_candidates(base, grid)
    results = whatif(predictor, scene, candidates, num_samples, seed, lane_width_ft, threads)
    recorded, edited = results[0], results[1:]
    feasible = [i for i, r in enumerate(edited) if min_time_gap_s is None or r.measures["time_gap_min_s"] >= min_time_gap_s]
    measure = OBJECTIVES[objective]
    best = min(feasible, key=lambda i: edited[i].measures[measure]) if feasible else None
    return OptimiseResult(
        objective,
        min_time_gap_s,
        None if best is None else edited[best],
        recorded,
        edited,
        [edited[i] for i in feasible],
        None if best is None else candidates[best + 1].plan,
    )


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation of ``a [N]`` and ``b [N]`` (ties get their average rank); NaN when either is constant."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or a.ndim != 1:
        raise ShapeError(f"spearman: expected two [N] arrays, got shapes {a.shape} and {b.shape}")
    ra, rb = _average_ranks(a), _average_ranks(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    denominator = np.sqrt((ra**2).sum() * (rb**2).sum())
    return float((ra * rb).sum() / denominator) if denominator > 0 else float("nan")


class SceneRankCorrelation:
    """Spearman's rank correlation of ``guesses`` against ``truths`` (one ``[C_i]`` array per scene, the same
    lengths), pooled over the scenes' entries and within scenes, for any resample of the scenes
    (``bootstrap_scenes``): each scene's own correlation is computed once."""

    def __init__(self, guesses: Sequence[np.ndarray], truths: Sequence[np.ndarray]) -> None:
        if len(guesses) != len(truths) or not guesses:
            raise ShapeError(f"scene_rank_correlations: expected one guess and one truth per scene, got {len(guesses)} and {len(truths)}")
        self.guesses, self.truths = [np.asarray(g, float) for g in guesses], [np.asarray(t, float) for t in truths]
        self.within_scene = np.array([spearman(g, t) for g, t in zip(self.guesses, self.truths)])

    def __call__(self, rows: np.ndarray | None = None) -> tuple[float, float]:
        """(pooled, within) over the scenes ``rows`` (indices, repeats allowed; None: all): the correlation of
        their entries pooled, and the mean of their own correlations (NaN scenes, where either side is
        constant, left out; NaN when all are)."""
        rows = np.arange(len(self.guesses)) if rows is None else np.asarray(rows)
        pooled = spearman(np.concatenate([self.guesses[i] for i in rows]), np.concatenate([self.truths[i] for i in rows]))
        within = self.within_scene[rows]
        finite = within[np.isfinite(within)]
        return pooled, float(finite.mean()) if finite.size else float("nan")


def scene_rank_correlations(guesses: Sequence[np.ndarray], truths: Sequence[np.ndarray]) -> tuple[float, float]:
    """(pooled, within scenes) Spearman of ``guesses`` against ``truths``, one array per scene (``SceneRankCorrelation``)."""
    return SceneRankCorrelation(guesses, truths)()


def bootstrap_scenes(
    statistic: Callable[[np.ndarray], Sequence[float]], scenes: int, resamples: int = 1000, seed: int = 0, level: float = 0.95
) -> np.ndarray:
    """Percentile intervals ``[M, 2]`` of the M numbers ``statistic(rows)`` returns, ``rows [scenes]`` the scene
    indices of one resample drawn with replacement (the scenes are the independent units: the candidates of one
    scene share its driver and noise). NaN resamples are left out of an interval."""
    if scenes < 2 or resamples < 1:
        raise OptionError(f"bootstrap_scenes: needs at least 2 scenes and 1 resample, got {scenes} and {resamples}")
    rng = np.random.default_rng(seed)
    draws = np.array([statistic(rng.integers(0, scenes, scenes)) for _ in range(resamples)], dtype=float)  # [R, M]
    tail = (1 - level) / 2 * 100
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column gives a NaN interval
        return np.stack([np.nanpercentile(draws, tail, axis=0), np.nanpercentile(draws, 100 - tail, axis=0)], axis=-1)


def _average_ranks(values: np.ndarray) -> np.ndarray:
    order = np.argsort(values, kind="stable")
    ranks = np.empty(len(values))
    ranks[order] = np.arange(len(values), dtype=float)
    _, inverse, counts = np.unique(values, return_inverse=True, return_counts=True)
    # Average the ranks within each group of ties.
    sums = np.bincount(inverse, weights=ranks)
    return sums[inverse] / counts[inverse]
