"""Shared pieces of the metrics of following: lengths in the data's unit, the best sample's error
along and across the true path (and ``TrackErrorMetric``, the base of the metrics averaging it), and
the lead's arrival time at points of its planned path (the projection onto it is
``followme_core.geometry.project_onto_path``).

The lead's path is the polyline of ``LeadPlan.positions`` (one point per frame, from where the
lead passed nearest the ego's last observed position; the padding before that repeats the first
valid point, so it adds only zero-length segments at arc length 0).
"""

from __future__ import annotations

import numpy as np

from collections.abc import Callable, Mapping
from typing import ClassVar

from followme_core import LeadPlan, Metric, MetricContext, OptionError, ShapeError
from followme_core.geometry import arc_lengths
from followme_core.scoring.analysis import along_across
from followme_core.scoring.displacement import best_sample

from .mean import MeanMetric

#: How many feet one length unit is.
FEET_PER_UNIT = {"ft": 1.0, "m": 1 / 0.3048}


def feet_in_unit(feet: float, unit: str) -> float:
    """``feet`` expressed in ``unit`` ("ft" or "m"); OptionError for another unit."""
    if unit not in FEET_PER_UNIT:
        raise OptionError(f"length unit {unit!r}: this metric knows {', '.join(FEET_PER_UNIT)}")
    return feet / FEET_PER_UNIT[unit]


def best_sample_track_errors(samples: np.ndarray, truth: np.ndarray, last_observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``[B, T]`` along-track and ``[B, T]`` cross-track (left positive) error of the best-of-K sample (lowest ADE)
    of ``samples [B, K, T, 2]``: its error against ``truth [B, T, 2]`` split along the true path's local direction,
    the direction from the true position one step before (``last_observed [B, 2]`` for the first step) to this one."""
    return along_across(best_sample(samples, truth) - truth, truth, last_observed)


class TrackErrorMetric(MeanMetric):
    """Mean over windows and steps of the ``[B, T]`` error that ``track_error(samples, truth, last_observed)``,
    the subclass's functional twin, gives for the ego's last observed position."""

    track_error: ClassVar[Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]]
    context_fields = ("obs",)

    def update(self, samples: np.ndarray, truth: np.ndarray, context: MetricContext) -> None:
        self.accumulate(self.track_error(samples, truth, context.last_ego_position))


def lead_arrival_time(plan: LeadPlan, arc: np.ndarray) -> np.ndarray:
    """``[B, M]`` time in seconds (relative to the ego's last observed frame) at which the lead's plan first
    reached arc length ``arc [B, M]`` along its path, interpolated between frames; before the path's start
    and past its end (``project_onto_path``'s extensions) extrapolated at the plan's mean speed."""
    path = plan.positions
    travelled = arc_lengths(path)
    seconds = (plan.first_frame + np.arange(path.shape[1])) / plan.frame_rate  # [P]
    beyond = arc - np.clip(arc, 0.0, travelled[:, -1:])
    arc = arc - beyond
    # The first valid frame at or past ``arc``; the one before it is valid and strictly short of it, so a stop never divides by zero.
    first_valid = plan.valid.argmax(axis=1)[:, None]
    after = np.clip((travelled[:, None, :] < arc[..., None]).sum(-1), first_valid + 1, path.shape[1] - 1)  # [B, M]
    before_arc = np.take_along_axis(travelled, after - 1, axis=1)
    after_arc = np.take_along_axis(travelled, after, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.nan_to_num(np.clip((arc - before_arc) / (after_arc - before_arc), 0.0, 1.0))
    mean_speed = travelled[:, -1:] * plan.frame_rate / (path.shape[1] - 1 - first_valid)
    with np.errstate(invalid="ignore", divide="ignore"):
        extrapolated = np.where(mean_speed > 0, beyond / mean_speed, 0.0)
    return seconds[after - 1] + fraction / plan.frame_rate + extrapolated


def plan_moves(plan: LeadPlan) -> np.ndarray:
    """``[B]`` False for windows whose lead stands still throughout its plan: no path to measure against
    (at the very start of some FollowMe recordings)."""
    return (np.diff(plan.positions, axis=1) != 0).any(axis=(1, 2))


class LeadPathMetric(Metric):
    """Means over the (window, step) points of windows whose lead's plan has a path (``plan_moves``).

    Subclasses set ``outputs`` (score name -> key in ``compute()``, the main one ``"value"``) and call
    ``accumulate``; ``compute()`` adds ``no_lead_path``, the fraction of windows left out.
    """

    outputs: ClassVar[Mapping[str, str]]
    context_fields = ("lead_plan",)

    def __init__(self) -> None:
        super().__init__()
        self.add_state("totals", dict.fromkeys(self.outputs, 0.0))
        self.add_state("points", 0)
        self.add_state("windows", 0)
        self.add_state("without_path", 0)

    def accumulate(self, scores: Mapping[str, np.ndarray], has_path: np.ndarray) -> None:
        """Add ``scores`` (name -> ``[B, T]``) of the windows where ``has_path [B]``."""
        for name in self.outputs:
            self.totals[name] += float(scores[name][has_path].sum())
        self.points += int(has_path.sum()) * next(iter(scores.values())).shape[1]
        self.windows += len(has_path)
        self.without_path += int((~has_path).sum())

    def compute(self) -> dict[str, float]:
        result = {key: self.totals[name] / self.points if self.points else float("nan") for name, key in self.outputs.items()}
        result["no_lead_path"] = self.without_path / self.windows if self.windows else float("nan")
        return result


def check_plan(plan: LeadPlan, samples: np.ndarray) -> None:
    """ShapeError unless ``plan`` covers the B windows and T steps of ``samples [B, K, T, 2]``."""
    if not isinstance(plan, LeadPlan):
        raise ShapeError(f"lead_plan: expected a LeadPlan, got {type(plan).__name__}")
    if len(plan) != samples.shape[0] or plan.pred_len != samples.shape[2]:
        raise ShapeError(
            f"lead_plan: {len(plan)} windows reaching frame {plan.pred_len}, samples {samples.shape[0]} windows of {samples.shape[2]} steps"
        )
