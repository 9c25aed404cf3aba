"""Best-of-K average and final displacement errors, in feet."""

from __future__ import annotations

import numpy as np

from followme_core import hookimpl
from followme_core.scoring.displacement import best_of_k_ade, best_of_k_fde

from .mean import MeanMetric


class BestOfKADE(MeanMetric):
    """Best-of-K ADE averaged over windows (feet); each window's best sample is chosen by its ADE."""

    name = "ade"

    def update(self, samples: np.ndarray, truth: np.ndarray) -> None:
        self.accumulate(best_of_k_ade(samples, truth))


class BestOfKFDE(MeanMetric):
    """Best-of-K FDE averaged over windows (feet); each window's best sample is chosen by its FDE."""

    name = "fde"

    def update(self, samples: np.ndarray, truth: np.ndarray) -> None:
        self.accumulate(best_of_k_fde(samples, truth))


@hookimpl
def register_metrics(register):
    register("ade", BestOfKADE, description="best-of-K average displacement error (ft)")
    register("fde", BestOfKFDE, description="best-of-K final displacement error (ft)")
