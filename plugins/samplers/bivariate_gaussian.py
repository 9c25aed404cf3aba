"""Samples trajectories from independent per-step bivariate Gaussians over displacements (Social-STGCNN's)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from followme_core import Batch, Sampler, ShapeError, hookimpl
from followme_core.seeding import standard_normal
from followme_core.validation import check_shape


@dataclass(frozen=True)
class BivariateGaussianForecast:
    """Each future step's displacement of row 0 ~ N(mean, diag(std) [[1, corr], [corr, 1]] diag(std)), independent over steps.

    Units are the data set's (feet for FollowMe, metres for ETH/UCY).

    Attributes:
        origin: ``[B, 2]`` the last observed position; step 1's displacement is relative to it.
        mean: ``[B, T_pred, 2]`` displacement means.
        std: ``[B, T_pred, 2]`` displacement standard deviations (> 0).
        corr: ``[B, T_pred]`` x-y correlations in (-1, 1).
    """

    origin: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    corr: np.ndarray

    def __post_init__(self) -> None:
        sizes: dict[str, int] = {}
        check_shape("origin", self.origin, ("B", 2), sizes)
        check_shape("mean", self.mean, ("B", "T", 2), sizes)
        check_shape("std", self.std, ("B", "T", 2), sizes)
        check_shape("corr", self.corr, ("B", "T"), sizes)


class BivariateGaussianSampler(Sampler):
    """K trajectories per window: per-step displacements drawn independently, summed from the origin.

    The noise is keyed to (seed, window) (followme_core.seeding), so a window's samples do not
    depend on batching.
    """

    name = "bivariate-gaussian"
    distribution_type = BivariateGaussianForecast

    def sample(self, distribution: BivariateGaussianForecast, batch: Batch, num_samples: int, seed: int) -> np.ndarray:
        """``[B, K, T_pred, 2]`` absolute positions."""
        d = distribution
        if d.mean.shape[:2] != (len(batch), batch.pred_len):
            raise ShapeError(f"bivariate-gaussian: forecast of shape {d.mean.shape} for {len(batch)} windows of {batch.pred_len} steps")
        z = standard_normal(seed, batch, (num_samples, batch.pred_len, 2))  # [B, K, T, 2]
        corr = d.corr[:, None]
        dx = d.mean[:, None, :, 0] + d.std[:, None, :, 0] * z[..., 0]
        dy = d.mean[:, None, :, 1] + d.std[:, None, :, 1] * (corr * z[..., 0] + np.sqrt(1 - corr**2) * z[..., 1])
        return d.origin[:, None, None] + np.cumsum(np.stack([dx, dy], axis=-1), axis=2)


@hookimpl
def register_samplers(register):
    register(
        "bivariate-gaussian", BivariateGaussianSampler, description="per-step bivariate Gaussian displacements, summed (Social-STGCNN)"
    )
