"""Best-of-K average and final displacement errors, in feet."""

from __future__ import annotations

import numpy as np

from followme_core import check_samples, hookimpl

from .mean import MeanMetric


def displacement(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``[B, K, T]`` Euclidean distance of every sample from the truth at every step, feet."""
    return np.linalg.norm(samples - truth[:, None], axis=-1)


def best_of_k_ade(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``[B]`` smallest, over the K samples ``[B, K, T, 2]``, mean displacement from ``truth [B, T, 2]``; feet."""
    check_samples(samples, truth)
    return displacement(samples, truth).mean(-1).min(-1)


def best_of_k_fde(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``[B]`` smallest, over the K samples ``[B, K, T, 2]``, displacement at the last step; feet."""
    check_samples(samples, truth)
    return np.linalg.norm(samples[:, :, -1] - truth[:, None, -1], axis=-1).min(-1)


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
