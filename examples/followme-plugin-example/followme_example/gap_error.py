"""Gap error: a metric that needs the batch context (the lead's true future), as a plugin writes one."""

from __future__ import annotations

import numpy as np

from followme_core import Metric, MetricContext, check_samples


def gap_error(samples: np.ndarray, truth: np.ndarray, lead_future: np.ndarray) -> np.ndarray:
    """``[B, T]`` absolute error of the best-of-K sample's (lowest ADE) distance to the lead, against the true
    ego's distance to it: ``samples [B, K, T, 2]``, ``truth`` and ``lead_future [B, T, 2]``, in the data's unit."""
    check_samples(samples, truth)
    check_samples(samples, lead_future)
    ade = np.linalg.norm(samples - truth[:, None], axis=-1).mean(-1)  # [B, K]
    best = samples[np.arange(len(samples)), ade.argmin(1)]  # [B, T, 2]
    return np.abs(np.linalg.norm(best - lead_future, axis=-1) - np.linalg.norm(truth - lead_future, axis=-1))


class GapError(Metric):
    """Mean absolute error of the gap (straight-line distance) to the lead, best-of-K sample, over windows and steps."""

    name = "gap-error"
    unit = "{length}"  # feet on FollowMe, metres on metre data
    context_fields = ("lead_future",)  # update() gets a MetricContext holding at least these

    def __init__(self) -> None:
        super().__init__()
        self.add_state("total", 0.0)
        self.add_state("count", 0)

    def update(self, samples: np.ndarray, truth: np.ndarray, context: MetricContext) -> None:
        errors = gap_error(samples, truth, context.lead_future)
        self.total += float(errors.sum())
        self.count += errors.size

    def compute(self) -> float:
        return self.total / self.count if self.count else float("nan")
