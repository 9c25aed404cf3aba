"""Samples whole trajectories from a linear-Gaussian state-space model (a Kalman forecast)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from followme_core import Batch, Sampler, hookimpl
from followme_core.seeding import standard_normal


@dataclass(frozen=True)
class LinearGaussianForecast:
    """x_0 ~ N(mean, cov); x_{h+1} = F x_h + w, w ~ N(0, Q); positions are ``H x_h``, h = 1..T.

    Attributes:
        mean: ``[B, S]`` filtered state at the last observed frame (feet, feet per second).
        cov: ``[S, S]`` its covariance, shared by every window.
        transition: ``[S, S]`` F.
        process_cov: ``[S, S]`` Q.
        observation: ``[2, S]`` H, picks the position from the state.
    """

    mean: np.ndarray
    cov: np.ndarray
    transition: np.ndarray
    process_cov: np.ndarray
    observation: np.ndarray


def cholesky(cov: np.ndarray) -> np.ndarray:
    # Q of a constant-velocity model is only positive semi-definite in exact arithmetic.
    return np.linalg.cholesky(cov + 1e-12 * np.eye(len(cov)))


class LinearGaussianSampler(Sampler):
    """Draws K trajectories per window by rolling the state-space model forward with sampled noise.

    Samples are correlated over time as the model says, unlike independent per-step draws.
    """

    name = "linear-gaussian"
    distribution_type = LinearGaussianForecast

    def sample(self, distribution: LinearGaussianForecast, batch: Batch, num_samples: int, seed: int) -> np.ndarray:
        d = distribution
        steps, size = batch.pred_len, d.mean.shape[1]
        noise = standard_normal(seed, batch, (num_samples, steps + 1, size))  # [B, K, T+1, S]
        state = d.mean[:, None] + noise[:, :, 0] @ cholesky(d.cov).T  # [B, K, S]
        process = noise[:, :, 1:] @ cholesky(d.process_cov).T
        positions = np.empty((len(batch), num_samples, steps, 2))
        for h in range(steps):
            state = state @ d.transition.T + process[:, :, h]
            positions[:, :, h] = state @ d.observation.T
        return positions


@hookimpl
def register_samplers(register):
    register("linear-gaussian", LinearGaussianSampler, description="trajectories from a linear-Gaussian state-space forecast (Kalman)")
