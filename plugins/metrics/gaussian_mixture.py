"""Batched 2-D Gaussian-mixture EM: one mixture per point, every point at once, numpy only.

A *point* is one (window, future step) and its K samples ``[K, 2]`` (feet). The fit follows
scikit-learn's ``GaussianMixture(covariance_type="full")`` so that the two agree: k-means
initialisation, ``reg_covar`` added to every covariance's diagonal, EM until the mean
log-likelihood changes by less than ``tol`` or ``max_iter`` is reached, and BIC to choose
the number of components. Unlike a per-point loop it fits all points in one set of array
operations (loops run only over EM iterations and component counts), and its k-means++
seeding draws from a hash of each point's own samples and the seed, so results do not
depend on batching or on the order of the points.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cached_property

import numpy as np

REG_COVAR = 1e-6
TOL = 1e-3
MAX_ITER = 100
MAX_COMPONENTS = 4
#: Samples (points x K) fitted together: bounds peak memory to about 150 MB per worker thread.
CHUNK_SAMPLES = 2**19
_LLOYD_ITERS = 30
_LOG_2PI = float(np.log(2 * np.pi))
# scikit-learn adds this to every component's responsibility mass so that an empty component
# gets a finite mean instead of 0/0.
_EMPTY_MASS = 10 * np.finfo(np.float64).eps

#: ``status`` codes of a fit.
OK, NON_FINITE, NOT_POSITIVE_DEFINITE, DEGENERATE = 0, 1, 2, 3
#: A point whose K samples are all identical (deterministic predictors, K = 1) has no spread to fit:
#: its covariance would be ``reg_covar`` alone and any distance from it meaningless, so it fails.
FIT_FAILURES: dict[int, str] = {
    NON_FINITE: "non_finite_parameters",
    NOT_POSITIVE_DEFINITE: "not_positive_definite",
    DEGENERATE: "degenerate_samples",
}


@dataclass(frozen=True)
class MixtureFit:
    """The lowest-BIC mixture of each of N points, padded with weight-0 components to M = max.

    Attributes:
        weights: ``[N, M]``, zero for padding.
        means: ``[N, M, 2]`` feet.
        covariances: ``[N, M, 2, 2]`` feet², ``reg_covar`` included; the identity for padding.
        n_components: ``[N]`` components of the selected mixture.
        converged: ``[N]`` whether the selected mixture's EM met ``tol`` within ``max_iter``.
        degenerate: ``[N]`` whether all K samples were identical (the covariance is then ``reg_covar`` alone).
        status: ``[N]`` ``OK`` or a key of ``FIT_FAILURES``.
    """

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    n_components: np.ndarray
    converged: np.ndarray
    degenerate: np.ndarray
    status: np.ndarray

    @cached_property
    def moments(self) -> tuple[np.ndarray, np.ndarray]:
        """The mixture's mean ``[N, 2]`` and covariance ``[N, 2, 2]`` (within-component plus spread of the means)."""
        centre = np.einsum("nm,nmi->ni", self.weights, self.means)
        spread = self.means - centre[:, None]
        covariance = np.einsum("nm,nmij->nij", self.weights, self.covariances) + np.einsum("nm,nmi,nmj->nij", self.weights, spread, spread)
        return centre, covariance


@dataclass
class _Params:
    """Mixture parameters of n points with m components; covariance as (xx, xy, yy), each ``[n, m]``."""

    log_weights: np.ndarray
    mean_x: np.ndarray
    mean_y: np.ndarray
    cov_xx: np.ndarray
    cov_xy: np.ndarray
    cov_yy: np.ndarray

    def take(self, index: np.ndarray) -> _Params:
        return _Params(*(getattr(self, f)[index] for f in _PARAM_FIELDS))

    def put(self, index: np.ndarray, other: _Params) -> None:
        for f in _PARAM_FIELDS:
            getattr(self, f)[index] = getattr(other, f)


_PARAM_FIELDS = ("log_weights", "mean_x", "mean_y", "cov_xx", "cov_xy", "cov_yy")


def cholesky_2x2(xx: np.ndarray, xy: np.ndarray, yy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lower Cholesky factor (l11, l21, l22) of ``[[xx, xy], [xy, yy]]``, elementwise; NaN where not positive definite."""
    with np.errstate(invalid="ignore", divide="ignore"):
        l11 = np.sqrt(xx)
        l21 = xy / l11
        l22 = np.sqrt(yy - l21 * l21)
    return l11, l21, l22


def whiten(l11: np.ndarray, l21: np.ndarray, l22: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``L⁻¹ [dx, dy]``: the vector in units where the covariance ``L Lᵀ`` is the identity."""
    z1 = dx / l11
    return z1, (dy - l21 * z1) / l22


def _features(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``[n, K, 6]`` monomials (1, x, y, x², xy, y²) of samples ``x, y [n, K]``.

    Every quadratic form in the EM (squared distances, Mahalanobis terms) and every moment sum
    is then one batched matrix product with these.
    """
    return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=-1)


def _log_weighted_density(features: np.ndarray, p: _Params) -> np.ndarray:
    """``[n, m, K]`` log-weight plus log-density of every sample under every component."""
    det = p.cov_xx * p.cov_yy - p.cov_xy**2
    pxx, pxy, pyy = p.cov_yy / det, -p.cov_xy / det, p.cov_xx / det
    lx, ly = pxx * p.mean_x + pxy * p.mean_y, pxy * p.mean_x + pyy * p.mean_y
    constant = p.log_weights - _LOG_2PI - 0.5 * np.log(det) - 0.5 * (lx * p.mean_x + ly * p.mean_y)
    coefficients = np.stack([constant, lx, ly, -0.5 * pxx, -pxy, -0.5 * pyy], axis=1)
    return coefficients.transpose(0, 2, 1) @ features.transpose(0, 2, 1)


def _e_step(features: np.ndarray, p: _Params) -> tuple[np.ndarray, np.ndarray]:
    """Mean log-likelihood ``[n]`` and responsibilities ``[n, m, K]``."""
    weighted = _log_weighted_density(features, p)
    top = weighted.max(axis=1, keepdims=True)
    scaled = np.exp(weighted - top)
    total = scaled.sum(axis=1, keepdims=True)
    return (top + np.log(total))[:, 0].mean(axis=1), scaled / total


def _m_step(features: np.ndarray, resp: np.ndarray, reg_covar: float) -> _Params:
    moments = resp @ features
    mass = moments[..., 0] + _EMPTY_MASS
    mean_x, mean_y = moments[..., 1] / mass, moments[..., 2] / mass
    # Raw second moments minus the mean's square: safe because the points are centred first.
    cov_xx = moments[..., 3] / mass - mean_x * mean_x + reg_covar
    cov_xy = moments[..., 4] / mass - mean_x * mean_y
    cov_yy = moments[..., 5] / mass - mean_y * mean_y + reg_covar
    log_weights = np.log(mass / mass.sum(axis=1, keepdims=True))
    return _Params(log_weights, mean_x, mean_y, cov_xx, cov_xy, cov_yy)


def _splitmix64(z: np.ndarray) -> np.ndarray:
    z = z + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def point_uniforms(points: np.ndarray, seed: int, count: int) -> np.ndarray:
    """``[N, count]`` uniforms in [0, 1) that depend only on each point's samples ``[N, K, 2]`` and ``seed``."""
    bits = np.ascontiguousarray(points, dtype=np.float64).reshape(len(points), -1).view(np.uint64)
    columns = _splitmix64(np.arange(bits.shape[1], dtype=np.uint64) + np.uint64(seed % 2**64) * np.uint64(0x632BE59BD9B4E019))
    with np.errstate(over="ignore"):
        key = _splitmix64(bits ^ columns).sum(axis=1, dtype=np.uint64)
    draws = _splitmix64(key[:, None] ^ _splitmix64(np.arange(count, dtype=np.uint64))[None])
    return (draws >> np.uint64(11)).astype(np.float64) * 2.0**-53


def _squared_distances(features: np.ndarray, cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
    """``[n, K, m]`` from every sample to every centre ``cx, cy [n, m]``."""
    zeros, ones = np.zeros_like(cx), np.ones_like(cx)
    return features @ np.stack([cx * cx + cy * cy, -2 * cx, -2 * cy, ones, zeros, ones], axis=1)


def _kmeans_labels(features: np.ndarray, m: int, uniforms: np.ndarray) -> np.ndarray:
    """``[n, K]`` k-means cluster of every sample: k-means++ seeding from ``uniforms [n, m]``, then Lloyd."""
    n, k = features.shape[:2]
    x, y = features[..., 1], features[..., 2]
    rows = np.arange(n)
    first = np.minimum((uniforms[:, 0] * k).astype(np.int64), k - 1)
    cx, cy = x[rows, first][:, None], y[rows, first][:, None]
    nearest = (x - cx) ** 2 + (y - cy) ** 2
    for j in range(1, m):
        cumulative = np.cumsum(nearest, axis=1)
        # The first sample whose cumulative D² passes the draw: chosen with probability ∝ D².
        chosen = np.minimum((cumulative <= uniforms[:, j : j + 1] * cumulative[:, -1:]).sum(axis=1), k - 1)
        cx = np.concatenate([cx, x[rows, chosen][:, None]], axis=1)
        cy = np.concatenate([cy, y[rows, chosen][:, None]], axis=1)
        nearest = np.minimum(nearest, (x - cx[:, -1:]) ** 2 + (y - cy[:, -1:]) ** 2)
    labels = _squared_distances(features, cx, cy).argmin(axis=2)
    active = rows
    for _ in range(_LLOYD_ITERS):
        onehot = (labels[active, None, :] == np.arange(m)[:, None]).astype(np.float64)
        sums = onehot @ features[active, :, :3]
        counts = sums[..., 0]
        with np.errstate(invalid="ignore", divide="ignore"):
            cx[active] = np.where(counts > 0, sums[..., 1] / counts, cx[active])
            cy[active] = np.where(counts > 0, sums[..., 2] / counts, cy[active])
        new = _squared_distances(features[active], cx[active], cy[active]).argmin(axis=2)
        moved = (new != labels[active]).any(axis=1)
        labels[active] = new
        active = active[moved]
        if active.size == 0:
            break
    return labels


def _run_em(features: np.ndarray, params: _Params, reg_covar: float, tol: float, max_iter: int) -> np.ndarray:
    """Iterate EM on ``params`` in place, each point until its mean log-likelihood settles; ``[n]`` converged."""
    n = len(features)
    bound = np.full(n, -np.inf)
    converged = np.zeros(n, dtype=bool)
    active = np.arange(n)
    for _ in range(max_iter):
        active_features = features[active]
        new_bound, resp = _e_step(active_features, params.take(active))
        params.put(active, _m_step(active_features, resp, reg_covar))
        with np.errstate(invalid="ignore"):
            done = np.abs(new_bound - bound[active]) < tol
        bound[active] = new_bound
        converged[active[done]] = True
        active = active[~done]
        if active.size == 0:
            break
    return converged


def _fit_em(
    features: np.ndarray, m: int, uniforms: np.ndarray, reg_covar: float, tol: float, max_iter: int
) -> tuple[_Params, np.ndarray, np.ndarray]:
    """EM with m components for every point: parameters, BIC ``[n]`` and converged ``[n]``."""
    n, k = features.shape[:2]
    if m == 1:
        # The first M-step is already the fixed point that EM would confirm.
        params = _m_step(features, np.ones((n, 1, k)), reg_covar)
        converged = np.ones(n, dtype=bool)
    else:
        labels = _kmeans_labels(features, m, uniforms)
        params = _m_step(features, (labels[:, None] == np.arange(m)[:, None]).astype(np.float64), reg_covar)
        converged = _run_em(features, params, reg_covar, tol, max_iter)
    log_likelihood, _ = _e_step(features, params)
    n_parameters = 6 * m - 1
    bic = -2.0 * k * log_likelihood + n_parameters * np.log(k)
    return params, bic, converged


def _fit_chunk(points: np.ndarray, max_components: int, reg_covar: float, tol: float, max_iter: int, seed: int) -> MixtureFit:
    # Overflow on absurd inputs is not an error here: it surfaces as a reported status.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _fit_chunk_quietly(points, max_components, reg_covar, tol, max_iter, seed)


def _fit_chunk_quietly(points: np.ndarray, max_components: int, reg_covar: float, tol: float, max_iter: int, seed: int) -> MixtureFit:
    n, k = points.shape[:2]
    offset = points.mean(axis=1)
    # Centred, so that the covariance sums do not lose digits to coordinates thousands of feet from the origin.
    centred = points - offset[:, None]
    features = _features(centred[..., 0], centred[..., 1])
    uniforms = point_uniforms(points, seed, max_components * (max_components + 1) // 2)
    best = _Params(
        np.full((n, max_components), -np.inf),
        np.zeros((n, max_components)),
        np.zeros((n, max_components)),
        np.ones((n, max_components)),
        np.zeros((n, max_components)),
        np.ones((n, max_components)),
    )
    best_bic = np.full(n, np.inf)
    n_components = np.zeros(n, dtype=np.int64)
    converged = np.zeros(n, dtype=bool)
    active = np.arange(n)
    for m in range(1, max_components + 1):
        first_uniform = m * (m - 1) // 2
        params, bic, done = _fit_em(features[active], m, uniforms[active, first_uniform : first_uniform + m], reg_covar, tol, max_iter)
        # Stop at the first component count whose BIC does not improve (as the Social-Implicit reference does).
        better = bic < best_bic[active]
        chosen = active[better]
        for f in _PARAM_FIELDS:
            getattr(best, f)[chosen, :m] = getattr(params, f)[better]
        best_bic[chosen] = bic[better]
        n_components[chosen] = m
        converged[chosen] = done[better]
        active = chosen
        if active.size == 0:
            break
    return _to_fit(best, offset, n_components, converged, np.ptp(points, axis=1).max(axis=1) == 0)


def _to_fit(p: _Params, offset: np.ndarray, n_components: np.ndarray, converged: np.ndarray, degenerate: np.ndarray) -> MixtureFit:
    means = np.stack([p.mean_x, p.mean_y], axis=-1) + offset[:, None]
    covariances = np.stack([np.stack([p.cov_xx, p.cov_xy], -1), np.stack([p.cov_xy, p.cov_yy], -1)], -2)
    weights = np.exp(p.log_weights)
    status = np.full(len(weights), OK, dtype=np.int8)
    # No component count gave a finite BIC: nothing was fitted, so nothing may be scored.
    fitted = n_components > 0
    finite = fitted & np.isfinite(weights).all(1) & np.isfinite(means).all((1, 2)) & np.isfinite(covariances).all((1, 2, 3))
    l11, _, l22 = cholesky_2x2(p.cov_xx, p.cov_xy, p.cov_yy)
    with np.errstate(invalid="ignore"):
        positive = ((l11 > 0) & (l22 > 0)).all(axis=1)
    status[~positive] = NOT_POSITIVE_DEFINITE
    status[~finite] = NON_FINITE
    status[degenerate] = DEGENERATE
    return MixtureFit(weights, means, covariances, n_components, converged, degenerate, status)


def fit_best_mixture(
    points: np.ndarray,
    *,
    max_components: int = MAX_COMPONENTS,
    reg_covar: float = REG_COVAR,
    tol: float = TOL,
    max_iter: int = MAX_ITER,
    seed: int = 0,
    chunk_samples: int = CHUNK_SAMPLES,
    workers: int | None = None,
) -> MixtureFit:
    """Fit 1, 2, ... ``max_components`` full-covariance components to each point's samples ``[N, K, 2]`` (feet).

    Stops, per point, as soon as the BIC stops improving and keeps the lowest-BIC mixture.
    The same points and seed give the same fit, however they are batched or ordered, and
    whatever the number of worker threads (default: one per CPU).
    """
    points = np.asarray(points, dtype=np.float64)
    chunk_points = max(1, chunk_samples // max(points.shape[1], 1))
    starts = range(0, max(len(points), 1), chunk_points)
    # numpy releases the GIL inside its array loops, so chunks fit in parallel on threads.
    with ThreadPoolExecutor(max_workers=min(workers or os.cpu_count() or 1, len(starts))) as pool:
        chunks = list(
            pool.map(lambda start: _fit_chunk(points[start : start + chunk_points], max_components, reg_covar, tol, max_iter, seed), starts)
        )
    return MixtureFit(*(np.concatenate([getattr(c, f) for c in chunks]) for f in MixtureFit.__dataclass_fields__))
