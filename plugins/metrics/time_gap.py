"""Time-gap error: how far the best-of-K sample's time gap behind the lead is from the true ego's, in seconds."""

from __future__ import annotations

import numpy as np

from followme_core import LeadPlan, MetricContext, check_samples, hookimpl
from followme_core.geometry import project_onto_path
from followme_core.scoring.displacement import best_sample

from .following import LeadPathMetric, check_plan, lead_arrival_time, plan_moves


def time_gap(positions: np.ndarray, plan: LeadPlan) -> np.ndarray:
    """``[B, T]`` time gap in seconds of the ego at ``positions [B, T, 2]`` (feet, predicted frames 1..T) behind the
    lead: the time since the lead's plan passed the point of its path nearest each position."""
    arc, _ = project_onto_path(positions, plan.positions)
    seconds = np.arange(1, positions.shape[1] + 1) / plan.frame_rate
    return seconds - lead_arrival_time(plan, arc)


def time_gap_error(samples: np.ndarray, truth: np.ndarray, plan: LeadPlan) -> np.ndarray:
    """``[B, T]`` absolute difference (seconds) between the time gap behind the lead of the best-of-K sample
    (lowest ADE) of ``samples [B, K, T, 2]`` and that of ``truth [B, T, 2]``, both measured on ``plan``;
    NaN for windows whose lead never moves (``plan_moves``)."""
    check_samples(samples, truth)
    check_plan(plan, samples)
    error = np.abs(time_gap(best_sample(samples, truth), plan) - time_gap(truth, plan))
    return np.where(plan_moves(plan)[:, None], error, np.nan)


class TimeGapError(LeadPathMetric):
    """Mean absolute time-gap error of the best-of-K sample over windows and steps (seconds).

    The time gap of an ego position is how long ago the lead passed it (the point of the lead's
    planned path nearest it, the path's ends extended straight, at the plan's mean speed there).
    ``compute()`` returns ``value`` and ``no_lead_path``: the fraction of windows left out because
    the lead stands still throughout its plan.
    """

    name = "time-gap-error"
    unit = "s"
    outputs = {"error": "value"}

    def update(self, samples: np.ndarray, truth: np.ndarray, context: MetricContext) -> None:
        plan = context.lead_plan
        self.accumulate({"error": time_gap_error(samples, truth, plan)}, plan_moves(plan))


@hookimpl
def register_metrics(register):
    register("time-gap-error", TimeGapError, description="best-of-K sample's mean |error| of the time gap behind the lead (s)")
