"""Time-gap error: how far the best-of-K sample's time gap behind the lead is from the true ego's, in seconds."""

from __future__ import annotations

import numpy as np

from followme_core import LeadPlan, MetricContext, check_samples, hookimpl
from followme_core.scoring.displacement import best_sample

from .following import check_plan, lead_arrival_time, project_onto_path
from .mean import MeanMetric


def time_gap(positions: np.ndarray, plan: LeadPlan) -> np.ndarray:
    """``[B, T]`` time gap in seconds of the ego at ``positions [B, T, 2]`` (feet, predicted frames 1..T) behind the
    lead: the time since the lead's plan passed the point of its path nearest each position."""
    arc, _ = project_onto_path(positions, plan.positions)
    seconds = np.arange(1, positions.shape[1] + 1) / plan.frame_rate
    return seconds - lead_arrival_time(plan, arc)


def time_gap_error(samples: np.ndarray, truth: np.ndarray, plan: LeadPlan) -> np.ndarray:
    """``[B, T]`` absolute difference (seconds) between the time gap behind the lead of the best-of-K sample
    (lowest ADE) of ``samples [B, K, T, 2]`` and that of ``truth [B, T, 2]``, both measured on ``plan``."""
    check_samples(samples, truth)
    check_plan(plan, samples)
    return np.abs(time_gap(best_sample(samples, truth), plan) - time_gap(truth, plan))


class TimeGapError(MeanMetric):
    """Mean absolute time-gap error of the best-of-K sample over windows and steps (seconds).

    The time gap of an ego position is how long ago the lead passed it (the point of the lead's
    planned path nearest it); positions beside the path's ends count at the ends.
    """

    name = "time-gap-error"
    unit = "s"
    context_fields = ("lead_plan",)

    def update(self, samples: np.ndarray, truth: np.ndarray, context: MetricContext) -> None:
        self.accumulate(time_gap_error(samples, truth, context.lead_plan))


@hookimpl
def register_metrics(register):
    register("time-gap-error", TimeGapError, description="best-of-K sample's mean |error| of the time gap behind the lead (s)")
