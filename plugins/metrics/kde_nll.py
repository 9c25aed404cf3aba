"""KDE NLL: negative log-likelihood of the truth under a Gaussian KDE of the K samples (Trajectron++ style).

Per point (window, future step): a Gaussian kernel density estimate of the K samples with
Scott's bandwidth, exactly as ``scipy.stats.gaussian_kde`` builds it (kernel covariance = the
samples' unbiased covariance x K^(-1/3)); the truth's log-density (log of 1/ft²) is clipped
below at -20, and the NLL is its negation, averaged over windows and steps.

A point whose samples are identical or collinear has no 2-D KDE (scipy raises there); it is
reported as ``failed_singular_covariance`` and left out of the mean rather than counted.
"""

from __future__ import annotations

import numpy as np

from followme_core import hookimpl
from followme_core.interfaces import check_samples

from .distribution import PointMetric, PointScores
from .gaussian_mixture import cholesky_2x2, whiten

LOG_DENSITY_FLOOR = -20.0
SINGULAR = 1
KDE_FAILURES = {SINGULAR: "singular_covariance"}
# Smallest eigenvalue over largest below which the samples' covariance counts as singular: the
# centred covariance of collinear samples is exact to ~1e-16 relative, far below this.
_CONDITION_LIMIT = 1e-12


def kde_log_density(samples: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unclipped log-density ``[B, T]`` (log 1/ft²) of ``truth [B, T, 2]`` under the KDE of ``samples [B, K, T, 2]`` (feet), and ``[B, T]`` singular flags."""
    k = samples.shape[1]
    centre = samples.mean(axis=1, keepdims=True)
    dx, dy = samples[..., 0] - centre[..., 0], samples[..., 1] - centre[..., 1]
    scale = k ** (-1 / 3) / max(k - 1, 1)
    xx, xy, yy = (dx * dx).sum(1) * scale, (dx * dy).sum(1) * scale, (dy * dy).sum(1) * scale
    largest = (xx + yy) / 2 + np.hypot((xx - yy) / 2, xy)
    singular = ~(xx * yy - xy * xy > _CONDITION_LIMIT * largest * largest)
    factor = cholesky_2x2(np.where(singular, 1.0, xx), np.where(singular, 0.0, xy), np.where(singular, 1.0, yy))
    z1, z2 = whiten(*(f[:, None] for f in factor), truth[:, None, :, 0] - samples[..., 0], truth[:, None, :, 1] - samples[..., 1])
    exponent = -0.5 * (z1 * z1 + z2 * z2)
    top = exponent.max(axis=1)
    log_kernel_sum = top + np.log(np.exp(exponent - top[:, None]).sum(axis=1))
    log_density = log_kernel_sum - np.log(k) - np.log(2 * np.pi) - np.log(factor[0] * factor[2])
    return log_density, singular


def kde_nll(samples: np.ndarray, truth: np.ndarray) -> PointScores:
    """Per-point KDE NLL (nats, of densities in 1/ft²) of ``samples [B, K, T, 2]`` against ``truth [B, T, 2]`` (feet); value ``[B, T]``."""
    check_samples(samples, truth)
    log_density, singular = kde_log_density(np.asarray(samples, dtype=np.float64), np.asarray(truth, dtype=np.float64))
    value = np.where(singular, np.nan, -np.maximum(log_density, LOG_DENSITY_FLOOR))
    return PointScores(value, np.where(singular, SINGULAR, 0).astype(np.int8), KDE_FAILURES)


class KDENegativeLogLikelihood(PointMetric):
    """KDE NLL over windows and steps; ``compute()`` returns ``value``, ``fit_success`` and ``failed_singular_covariance``."""

    name = "kde-nll"
    unit = "nats"
    failures = KDE_FAILURES

    def update(self, samples: np.ndarray, truth: np.ndarray) -> None:
        self.accumulate(kde_nll(samples, truth))


@hookimpl
def register_metrics(register):
    register(
        "kde-nll",
        KDENegativeLogLikelihood,
        description="negative log-likelihood of the truth under a Gaussian KDE of the samples (Scott's bandwidth)",
    )
