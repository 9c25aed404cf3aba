"""Lateral deviation from the lead's path: the predicted distribution of the ego's offset from the
path the lead drove, against the true offset (CRPS, feet)."""

from __future__ import annotations

import numpy as np

from followme_core import LeadPlan, MetricContext, check_samples, hookimpl
from followme_core.geometry import project_onto_path

from .following import LeadPathMetric, check_plan, plan_moves


def lateral_offsets(samples: np.ndarray, truth: np.ndarray, plan: LeadPlan) -> tuple[np.ndarray, np.ndarray]:
    """Signed distances (feet, positive left of the lead's direction of travel) from the lead's planned path:
    ``[B, K, T]`` of ``samples [B, K, T, 2]`` and ``[B, T]`` of ``truth [B, T, 2]``."""
    check_samples(samples, truth)
    check_plan(plan, samples)
    b, k, t, _ = samples.shape
    points = np.concatenate([samples.reshape(b, k * t, 2), truth], axis=1)
    _, offset = project_onto_path(points, plan.positions)
    return offset[:, : k * t].reshape(b, k, t), offset[:, k * t :]


def crps(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``[B, T]`` continuous ranked probability score of the K-sample ensemble ``samples [B, K, T]`` for
    the scalar ``truth [B, T]``: E|X - y| - E|X - X'| / 2 over the samples (in the samples' unit; the mean
    absolute error when K = 1)."""
    k = samples.shape[1]
    spread = np.sort(samples, axis=1)
    # E|X - X'| over all K² pairs, from the sorted samples: (2 / K²) sum_i (2i - K - 1) x_(i).
    weights = (2 * np.arange(1, k + 1) - k - 1)[None, :, None]
    pairwise = 2.0 / k**2 * (weights * spread).sum(1)
    return np.abs(samples - truth[:, None]).mean(1) - pairwise / 2


def lateral_deviation(samples: np.ndarray, truth: np.ndarray, plan: LeadPlan) -> dict[str, np.ndarray]:
    """Per (window, step) ``[B, T]``: ``crps`` of the samples' lateral offset from the lead's path against the
    true one, the samples' mean absolute offset ``predicted_abs`` and the truth's ``true_abs``; feet. NaN for
    windows whose lead never moves (``plan_moves``)."""
    predicted, true = lateral_offsets(samples, truth, plan)
    moves = plan_moves(plan)[:, None]
    scores = {"crps": crps(predicted, true), "predicted_abs": np.abs(predicted).mean(1), "true_abs": np.abs(true)}
    return {name: np.where(moves, values, np.nan) for name, values in scores.items()}


class LateralDeviation(LeadPathMetric):
    """How well the predicted distribution of the ego's lateral offset from the lead's path matches the true offset.

    ``compute()`` returns ``value`` (the mean CRPS over windows and steps, feet: 0 when every sample
    keeps the true offset), ``predicted_mean_abs`` and ``true_mean_abs`` (the mean absolute offset
    of the samples and of the truth, feet: how closely the predicted and the real driver keep to
    the lead's path), and ``no_lead_path`` (the fraction of windows left out because the lead
    stands still throughout its plan).
    """

    name = "lateral-deviation"
    outputs = {"crps": "value", "predicted_abs": "predicted_mean_abs", "true_abs": "true_mean_abs"}

    def update(self, samples: np.ndarray, truth: np.ndarray, context: MetricContext) -> None:
        plan = context.lead_plan
        self.accumulate(lateral_deviation(samples, truth, plan), plan_moves(plan))


@hookimpl
def register_metrics(register):
    register(
        "lateral-deviation",
        LateralDeviation,
        description="CRPS of the predicted lateral offset from the lead's path against the true one (ft)",
    )
