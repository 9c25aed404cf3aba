"""Miss rate: the fraction of windows whose best-of-K sample ends more than 6 ft from the truth."""

from __future__ import annotations

import numpy as np

from followme_core import MetricContext, hookimpl
from followme_core.scoring.displacement import best_of_k_fde

from .following import feet_in_unit
from .mean import MeanMetric

THRESHOLD_FT = 6.0


def miss_rate(samples: np.ndarray, truth: np.ndarray, threshold: float = THRESHOLD_FT) -> np.ndarray:
    """``[B]`` 1.0 where no sample of ``samples [B, K, T, 2]`` ends within ``threshold`` (the data's length
    unit, feet by default) of ``truth [B, T, 2]`` at the last step, else 0.0."""
    return (best_of_k_fde(samples, truth) > threshold).astype(np.float64)


class MissRate(MeanMetric):
    """Fraction of windows missed: best-of-K final displacement above ``threshold_ft`` feet (6 ft; 1.83 m on metre data)."""

    name = "miss-rate"
    unit = "fraction"
    context_fields = ("length_unit",)

    def __init__(self, threshold_ft: float = THRESHOLD_FT) -> None:
        super().__init__()
        self.threshold_ft = threshold_ft

    def update(self, samples: np.ndarray, truth: np.ndarray, context: MetricContext) -> None:
        self.accumulate(miss_rate(samples, truth, feet_in_unit(self.threshold_ft, context.length_unit)))


@hookimpl
def register_metrics(register):
    register("miss-rate", MissRate, description="fraction of windows whose best-of-K final displacement exceeds 6 ft")
