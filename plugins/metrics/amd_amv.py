"""AMD and AMV (Social-Implicit, ECCV 2022): how well K sampled futures cover the truth.

For every point (window, future step) a full-covariance Gaussian mixture with 1 to 4
components is fitted to the K samples by BIC (see ``gaussian_mixture``). Then:

* **AMD**, average Mahalanobis distance (unitless): the distance of the true position from the
  mixture, using Social-Implicit's mixture-weighted inverse covariance
  ``G = Σₖ wₖ Iₖ Σₖ⁻¹ / Σₖ wₖ Iₖ``, where ``Iₖ`` is the integral of component k's unnormalised
  density along the segment from the truth to the mixture's mean, and ``AMD = √(vᵀ G v)``
  with ``v`` = mean - truth. ``Iₖ`` has a closed form in erf; it is evaluated in log space
  (erfcx for the tails, Gauss-Legendre where the integrand is nearly flat), so a far-away truth
  or a tight mixture gives a finite, correct distance instead of 0/0 or infinity.
* **AMV**, average maximum eigenvalue (feet²): the largest eigenvalue of the mixture's
  covariance (within-component plus the spread of the component means).

Both are averaged over windows and steps. This implementation averages AMV's per-point
eigenvalue; the Social-Implicit reference code instead takes the eigenvalue of the covariance
averaged over a scene's points.

At every EM fixed point the mixture's covariance equals the samples' covariance plus
``reg_covar``, so AMV does not depend on which local optimum EM reaches. AMD does: with few
samples (K = 20) BIC sometimes accepts a component collapsed onto two samples, and whether EM
finds it depends on the initialisation, here as in scikit-learn; the mean over points is then
driven by a handful of large distances.
"""

from __future__ import annotations

import numpy as np

from followme_core import OptionError, hookimpl
from followme_core.interfaces import check_samples
from followme_core.validation import check_finite, check_shape

from .distribution import PointMetric, PointScores
from .gaussian_mixture import FIT_FAILURES, OK, MixtureFit, cholesky_2x2, fit_best_mixture, whiten

NON_FINITE_DISTANCE = max(FIT_FAILURES) + 1
AMD_FAILURES = {**FIT_FAILURES, NON_FINITE_DISTANCE: "non_finite_distance"}
DIAGNOSTICS = ("not_converged", "mean_components")

_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(8)
_GL_NODES = (_GL_NODES + 1) / 2
_GL_WEIGHTS = _GL_WEIGHTS / 2
# Below this log-drop of the integrand along the segment, 8-point Gauss-Legendre is exact to
# ~1e-16, whereas the erf form would subtract nearly equal numbers.
_QUADRATURE_DROP = 2.0
# Numerical Recipes' erfc fit, t * exp(-x² + P(t)) with t = 1 / (1 + x / 2): relative error < 1.2e-7.
_ERFC_COEFFICIENTS = (
    -1.26551223,
    1.00002368,
    0.37409196,
    0.09678418,
    -0.18628806,
    0.27886807,
    -1.13520398,
    1.48851587,
    -0.82215223,
    0.17087277,
)


def erfcx(x: np.ndarray) -> np.ndarray:
    """``exp(x²) erfc(x)`` for ``x >= 0``, relative error < 1.2e-7; finite for any finite x."""
    t = 1.0 / (1.0 + 0.5 * np.asarray(x, dtype=np.float64))
    poly = np.zeros_like(t)
    for coefficient in reversed(_ERFC_COEFFICIENTS):
        poly = poly * t + coefficient
    return t * np.exp(poly)


def erf(x: np.ndarray) -> np.ndarray:
    """The error function, absolute error < 1.2e-7."""
    x = np.asarray(x, dtype=np.float64)
    magnitude = np.abs(x)
    return np.sign(x) * (1.0 - erfcx(magnitude) * np.exp(-magnitude * magnitude))


def log_segment_integral(zv: tuple[np.ndarray, np.ndarray], zu: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``log ∫₀¹ exp(-|t·zv - zu|² / 2) dt`` for whitened 2-D vectors given as 1-D (first, second) coordinate arrays.

    With zv = L⁻¹(mean - truth) and zu = L⁻¹(component mean - truth) this is the log of a
    component's unnormalised density integrated along the segment from truth to mean.
    Writing q(t) = s t² - 2 c t + w, the minimum q* at t* in [0, 1] is factored out, so the
    remaining integral lies in (0, 1] and nothing overflows.
    """
    s = zv[0] * zv[0] + zv[1] * zv[1]
    c = zv[0] * zu[0] + zv[1] * zu[1]
    vertex = c / np.maximum(s, 1e-300)
    t_min = np.clip(vertex, 0.0, 1.0)
    q_min = (t_min * zv[0] - zu[0]) ** 2 + (t_min * zv[1] - zu[1]) ** 2
    q_ends = np.maximum(zu[0] ** 2 + zu[1] ** 2, (zv[0] - zu[0]) ** 2 + (zv[1] - zu[1]) ** 2)
    flat = (q_ends - q_min) / 2 < _QUADRATURE_DROP
    log_rest = np.empty_like(s)
    log_rest[flat] = _log_quadrature(s[flat], c[flat], t_min[flat])
    log_rest[~flat] = _log_closed_form(s[~flat], c[~flat], vertex[~flat])
    return -q_min / 2 + log_rest


def _log_quadrature(s: np.ndarray, c: np.ndarray, t_min: np.ndarray) -> np.ndarray:
    """``log ∫₀¹ exp(-(q(t) - q(t*)) / 2) dt`` by Gauss-Legendre, for a nearly flat integrand."""
    nodes = _GL_NODES[:, None]
    # q(t) - q(t*) = (t - t*)(s (t + t*) - 2c): factored so that a large q* does not cancel.
    rise = (nodes - t_min) * (s * (nodes + t_min) - 2 * c)
    return np.log(_GL_WEIGHTS @ np.exp(-rise / 2))


def _log_closed_form(s: np.ndarray, c: np.ndarray, vertex: np.ndarray) -> np.ndarray:
    """The same integral in closed form, for an integrand that falls by a factor e² or more along the segment."""
    root = np.sqrt(2 * s)
    half_width = root / 2
    inside = (vertex > 0) & (vertex < 1)
    core = np.empty_like(s)
    a = vertex[inside]
    core[inside] = erf(half_width[inside] * (1 - a)) + erf(half_width[inside] * a)
    # Minimum at an end: the integrand falls off from that end with slope <= 0, so erfcx differences stay well conditioned.
    at_end = ~inside
    slope = np.minimum(np.where(vertex[at_end] >= 1, s[at_end] - c[at_end], c[at_end]), 0.0)
    start = -slope / root[at_end]
    core[at_end] = erfcx(start) - np.exp(slope - s[at_end] / 2) * erfcx(start + half_width[at_end])
    return 0.5 * np.log(np.pi) - np.log(root) + np.log(core)


def mixture_mahalanobis(fit: MixtureFit, truth: np.ndarray) -> np.ndarray:
    """``[N]`` Social-Implicit Mahalanobis distance of ``truth [N, 2]`` (feet) from each point's mixture."""
    centre, _ = fit.moments
    rows, components = np.nonzero(fit.weights > 0)
    cov = fit.covariances[rows, components]
    factor = cholesky_2x2(cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1])
    v = centre[rows] - truth[rows]
    u = fit.means[rows, components] - truth[rows]
    zv = whiten(*factor, v[:, 0], v[:, 1])
    zu = whiten(*factor, u[:, 0], u[:, 1])
    log_mass = np.full(fit.weights.shape, -np.inf)
    log_mass[rows, components] = np.log(fit.weights[rows, components]) + log_segment_integral(zv, zu)
    mass = np.exp(log_mass - log_mass.max(axis=1, keepdims=True))
    squared = np.zeros(fit.weights.shape)
    squared[rows, components] = zv[0] ** 2 + zv[1] ** 2
    return np.sqrt((mass * squared).sum(axis=1) / mass.sum(axis=1))


def largest_eigenvalue(covariance: np.ndarray) -> np.ndarray:
    """``[...]`` largest eigenvalue of symmetric ``[..., 2, 2]`` matrices."""
    xx, xy, yy = covariance[..., 0, 0], covariance[..., 0, 1], covariance[..., 1, 1]
    return (xx + yy) / 2 + np.hypot((xx - yy) / 2, xy)


def _points(samples: np.ndarray) -> np.ndarray:
    """``samples [B, K, T, 2]`` as points ``[B*T, K, 2]``."""
    b, k, t, _ = samples.shape
    if k < 1:
        raise OptionError("samples: AMD/AMV need at least one sample per window (K >= 1)")
    return np.asarray(samples, dtype=np.float64).transpose(0, 2, 1, 3).reshape(b * t, k, 2)


class _LastFit:
    """The last batch's fit, so that AMD and AMV of the same predictions fit the mixtures once."""

    samples: np.ndarray | None = None
    seed: int | None = None
    fit: MixtureFit | None = None


def _mixtures(samples: np.ndarray, seed: int) -> MixtureFit:
    if (
        _LastFit.fit is not None
        and _LastFit.seed == seed
        and _LastFit.samples.shape == samples.shape
        and np.array_equal(_LastFit.samples, samples)
    ):
        return _LastFit.fit
    fit = fit_best_mixture(_points(samples), seed=seed)
    _LastFit.samples, _LastFit.seed, _LastFit.fit = np.array(samples, copy=True), seed, fit
    return fit


def _diagnostics(fit: MixtureFit, shape: tuple[int, int]) -> dict[str, np.ndarray]:
    return {
        "not_converged": (~fit.converged).reshape(shape).astype(np.float64),
        "mean_components": fit.n_components.reshape(shape).astype(np.float64),
    }


def amd(samples: np.ndarray, truth: np.ndarray, *, seed: int = 0) -> PointScores:
    """Per-point AMD (unitless) of ``samples [B, K, T, 2]`` against ``truth [B, T, 2]`` (feet); value ``[B, T]``."""
    check_samples(samples, truth)
    b, _, t, _ = samples.shape
    fit = _mixtures(samples, seed)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        distance = mixture_mahalanobis(fit, np.asarray(truth, dtype=np.float64).reshape(b * t, 2))
    status = fit.status.copy()
    status[(status == OK) & ~np.isfinite(distance)] = NON_FINITE_DISTANCE
    value = np.where(status == OK, distance, np.nan)
    return PointScores(value.reshape(b, t), status.reshape(b, t), AMD_FAILURES, _diagnostics(fit, (b, t)))


def amv(samples: np.ndarray, *, seed: int = 0) -> PointScores:
    """Per-point AMV (feet²) of ``samples [B, K, T, 2]`` (feet): largest eigenvalue of each mixture's covariance, ``[B, T]``."""
    check_shape("samples", samples, (None, None, None, 2))
    check_finite("samples", samples)
    b, _, t, _ = samples.shape
    fit = _mixtures(samples, seed)
    _, covariance = fit.moments
    value = np.where(fit.status == OK, largest_eigenvalue(covariance), np.nan)
    return PointScores(value.reshape(b, t), fit.status.reshape(b, t), FIT_FAILURES, _diagnostics(fit, (b, t)))


class _MixtureMetric(PointMetric):
    """A per-point score of the samples' BIC-chosen mixtures, fitted with ``seed`` (once per batch for AMD and AMV together)."""

    diagnostics = DIAGNOSTICS

    def __init__(self, seed: int = 0) -> None:
        super().__init__()
        self.seed = seed


class AverageMahalanobisDistance(_MixtureMetric):
    """AMD over windows and steps; ``compute()`` returns ``value``, ``fit_success``, ``failed_<reason>``,
    ``not_converged`` (a fraction of points) and ``mean_components``; points whose K samples are all
    identical fail as ``failed_degenerate_samples``, so deterministic or K = 1 samples give ``value`` NaN."""

    name = "amd"
    unit = ""
    failures = AMD_FAILURES

    def update(self, samples: np.ndarray, truth: np.ndarray) -> None:
        self.accumulate(amd(samples, truth, seed=self.seed))


class AverageMaximumEigenvalue(_MixtureMetric):
    """AMV (feet²) over windows and steps; ``compute()`` returns the same keys as AMD's."""

    name = "amv"
    unit = "{length}^2"
    failures = FIT_FAILURES

    def update(self, samples: np.ndarray, truth: np.ndarray) -> None:
        # AMV reads no truth, but samples scored against truth of another shape are a caller's bug.
        check_samples(samples, truth)
        self.accumulate(amv(samples, seed=self.seed))


@hookimpl
def register_metrics(register):
    register(
        "amd",
        AverageMahalanobisDistance,
        description="average Mahalanobis distance of the truth from a BIC-chosen Gaussian mixture of the samples",
    )
    register("amv", AverageMaximumEigenvalue, description="average largest eigenvalue of that mixture's covariance (ft²)")
