"""Benchmark: AMD/AMV and KDE NLL on the FollowMe test split at 8 s (K = 20), against per-point loops.

Runs the Kalman predictor on the whole split, scores every (window, step) point with the
vectorised metrics, then fits scikit-learn's GaussianMixture (the public implementations' way:
one fit per point, BIC over 1..4 components with early stopping) and scipy's gaussian_kde on a
random sample of the same points, in the same run. Prints times, points per second, the
per-point speed-up, peak memory and how well the two agree.

    .venv/bin/pip install scikit-learn scipy   # benchmark only, never a dependency of followme
    .venv/bin/python benchmarks/metrics.py [--sample 300]
"""

from __future__ import annotations

import argparse
import os
import threading
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.special import erf as scipy_erf
from scipy.stats import gaussian_kde
from sklearn.mixture import GaussianMixture
from threadpoolctl import threadpool_limits

from followme_core.scoring.evaluation import evaluate
from followme_core.plugin_system.manager import get_plugin_manager
from followme_plugins.metrics import gaussian_mixture
from followme_plugins.metrics.amd_amv import amd, amv
from followme_plugins.metrics.kde_nll import kde_nll


class PeakMemory:
    """Samples this process's resident memory every few milliseconds while in a ``with`` block."""

    def __init__(self) -> None:
        self.baseline = self.peak = _rss()
        self._stop = threading.Event()

    def __enter__(self) -> PeakMemory:
        self.baseline = self.peak = _rss()
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _watch(self) -> None:
        while not self._stop.wait(0.005):
            self.peak = max(self.peak, _rss())

    @property
    def extra_gib(self) -> float:
        return (self.peak - self.baseline) / 2**30


def _rss() -> int:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def timed(function: Callable[[], Any]) -> tuple[Any, float, float, PeakMemory]:
    """The result, wall seconds, CPU seconds (all threads: robust to other load on a shared machine) and memory."""
    with PeakMemory() as memory:
        start, start_cpu = time.perf_counter(), time.process_time()
        result = function()
        elapsed, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    return result, elapsed, cpu, memory


def sklearn_best_gmm(points: np.ndarray, seed: int = 0) -> GaussianMixture:
    """The Social-Implicit reference's get_best_gmm2, seeded: 1, 2, ... 4 components until BIC stops improving."""
    best, lowest = None, np.inf
    for n in range(1, 5):
        gmm = GaussianMixture(n_components=n, covariance_type="full", random_state=seed).fit(points)
        bic = gmm.bic(points)
        if bic >= lowest:
            break
        best, lowest = gmm, bic
    return best


def sklearn_amd_amv(points: np.ndarray, truth: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Per-point (AMD, AMV) ``[n, 2]`` and component counts ``[n]`` from a per-point scikit-learn loop."""
    gmms = [sklearn_best_gmm(p, seed) for p in points]
    return np.array([reference_amd_amv(g, y) for g, y in zip(gmms, truth)]), np.array([g.n_components for g in gmms])


def reference_amd_amv(gmm: GaussianMixture, truth: np.ndarray) -> tuple[float, float]:
    """Social-Implicit's mahalanobis_d and the mixture covariance's largest eigenvalue, for one point."""
    centre = gmm.weights_ @ gmm.means_
    spread = gmm.means_ - centre
    covariance = np.einsum("m,mij->ij", gmm.weights_, gmm.covariances_ + spread[:, :, None] * spread[:, None, :])
    v = centre - truth
    numerator, denominator = np.zeros((2, 2)), 0.0
    for weight, mean, cov in zip(gmm.weights_, gmm.means_, gmm.covariances_):
        precision = np.linalg.pinv(cov)
        u = mean - truth
        b2 = 1 / (v @ precision @ v)
        a = b2 * v @ precision @ u
        z = u @ precision @ u - b2 * (v @ precision @ u) ** 2
        mass = np.sqrt(np.pi * b2 / 2) * np.exp(-z / 2) * (scipy_erf((1 - a) / np.sqrt(2 * b2)) - scipy_erf(-a / np.sqrt(2 * b2)))
        numerator += weight * mass * precision
        denominator += weight * mass
    return float(np.sqrt(v @ (numerator / denominator) @ v)), float(np.linalg.eigvalsh(covariance).max())


def reference_kde_nll(points: np.ndarray, truth: np.ndarray) -> float:
    return float(-max(gaussian_kde(points.T).logpdf(truth)[0], -20.0))


def separated_bic_agreement(count: int, rng: np.random.Generator) -> float:
    """Fraction of clearly bimodal points (two clusters of 100, 60 ft apart) where both choose the same component count."""
    points = rng.standard_normal((count, 200, 2)) + np.where(np.arange(200)[:, None] < 100, [0.0, 0.0], [60.0, 25.0])
    ours = gaussian_mixture.fit_best_mixture(points).n_components
    theirs = np.array([sklearn_best_gmm(p).n_components for p in points])
    return float((ours == theirs).mean())


def unimodal_agreement(count: int, k: int, rng: np.random.Generator) -> tuple[float, float]:
    """Relative difference of mean AMD and mean AMV, ours vs scikit-learn, on draws from one Gaussian (K = k)."""
    factor = np.linalg.cholesky([[9.0, 4.0], [4.0, 3.0]])
    samples = rng.standard_normal((count, k, 1, 2)) @ factor.T + 500.0
    truth = rng.standard_normal((count, 1, 2)) @ factor.T + 500.0
    theirs, _ = sklearn_amd_amv(samples[:, :, 0], truth[:, 0])
    ours_amd, ours_amv = amd(samples, truth).value.mean(), amv(samples).value.mean()
    return ours_amd / theirs[:, 0].mean() - 1, ours_amv / theirs[:, 1].mean() - 1


def row(cells: list[object], widths: list[int]) -> str:
    return "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sample", type=int, default=300, help="points scored by the per-point loops (default 300)")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", category=UserWarning)

    manager = get_plugin_manager()
    windows = manager.create("dataset", "followme").windows("test", "8s").batch
    samples = evaluate(manager.create("predictor", "kalman"), windows, {}, keep_samples=True).samples
    truth = windows.future
    b, k, t, _ = samples.shape
    n_points = b * t
    print(f"FollowMe test split, 8 s: {b} windows x {t} steps = {n_points} points, K = {k}, {os.cpu_count()} CPUs")

    (ours_amd, ours_amv), t_gmm, cpu_gmm, mem_gmm = timed(lambda: (amd(samples, truth), amv(samples)))
    ours_kde, t_kde, cpu_kde, mem_kde = timed(lambda: kde_nll(samples, truth))

    rng = np.random.default_rng(0)
    chosen = rng.choice(n_points, size=min(args.sample, n_points), replace=False)
    windows_of, steps_of = np.divmod(chosen, t)
    point_samples = samples[windows_of, :, steps_of].astype(np.float64)
    point_truth = truth[windows_of, steps_of]
    with threadpool_limits(1):
        start = time.perf_counter()
        reference, their_counts = sklearn_amd_amv(point_samples, point_truth)
        t_sklearn = time.perf_counter() - start
        start = time.perf_counter()
        reference_kde = np.array([reference_kde_nll(p, y) for p, y in zip(point_samples, point_truth)])
        t_scipy = time.perf_counter() - start
        reseeded, reseeded_counts = sklearn_amd_amv(point_samples, point_truth, seed=1)
        unimodal = unimodal_agreement(200, 100, rng)
        bimodal = separated_bic_agreement(40, rng)

    ours_gmm_rate, ref_gmm_rate = n_points / t_gmm, len(chosen) / t_sklearn
    ours_kde_rate, ref_kde_rate = n_points / t_kde, len(chosen) / t_scipy
    widths = [20, 8, 8, 8, 11, 24, 10, 9, 9]
    print()
    print(row(["metric", "points", "ours s", "CPU s", "ours pts/s", "per-point loop", "loop pts/s", "speed-up", "extra GiB"], widths))
    print(row(["-" * w for w in widths], widths))
    print(
        row(
            [
                "AMD+AMV (GMM fits)",
                n_points,
                f"{t_gmm:.2f}",
                f"{cpu_gmm:.2f}",
                f"{ours_gmm_rate:,.0f}",
                f"sklearn {len(chosen)} pts {t_sklearn:.1f}s",
                f"{ref_gmm_rate:,.0f}",
                f"{ours_gmm_rate / ref_gmm_rate:,.0f}x",
                f"{mem_gmm.extra_gib:.2f}",
            ],
            widths,
        )
    )
    print(
        row(
            [
                "KDE NLL",
                n_points,
                f"{t_kde:.2f}",
                f"{cpu_kde:.2f}",
                f"{ours_kde_rate:,.0f}",
                f"scipy {len(chosen)} pts {t_scipy:.1f}s",
                f"{ref_kde_rate:,.0f}",
                f"{ours_kde_rate / ref_kde_rate:,.0f}x",
                f"{mem_kde.extra_gib:.2f}",
            ],
            widths,
        )
    )
    loop_minutes = n_points / ref_gmm_rate / 60 + n_points / ref_kde_rate / 60
    print(
        f"\nwhole split, all three metrics: {t_gmm + t_kde:.2f} s wall, {cpu_gmm + cpu_kde:.2f} s CPU, load average {os.getloadavg()[0]:.1f} (the per-point loops: about {loop_minutes:.0f} min); "
        f"peak RSS {max(mem_gmm.peak, mem_kde.peak) / 2**30:.2f} GiB"
    )

    ours_point = np.stack([ours_amd.value.ravel()[chosen], ours_amv.value.ravel()[chosen]], axis=1)
    ours_counts = gaussian_mixture.fit_best_mixture(point_samples).n_components
    single = (ours_counts == 1) & (their_counts == 1)
    print(f"\nagreement with scikit-learn on the {len(chosen)} sampled Kalman points (K = {k}):")
    print(
        f"  same component count: ours vs sklearn seed 0 {(ours_counts == their_counts).mean():.1%}, sklearn seed 1 vs seed 0 "
        f"{(reseeded_counts == their_counts).mean():.1%}; both chose 1 for {single.mean():.1%}, where AMD differs by at most "
        f"{_max_relative(ours_point[single, 0], reference[single, 0]):.1e} and AMV by {_max_relative(ours_point[single, 1], reference[single, 1]):.1e}"
    )
    print(
        f"  mean AMD: ours {ours_point[:, 0].mean():.4f}, sklearn seed 0 {reference[:, 0].mean():.4f}, sklearn seed 1 {reseeded[:, 0].mean():.4f} "
        f"(ours vs seed 0 {_percent(ours_point[:, 0].mean(), reference[:, 0].mean())}; seed 1 vs seed 0 {_percent(reseeded[:, 0].mean(), reference[:, 0].mean())})"
    )
    print(
        f"  mean AMV: ours {ours_point[:, 1].mean():.3f}, sklearn {reference[:, 1].mean():.3f} ({_percent(ours_point[:, 1].mean(), reference[:, 1].mean())})"
    )
    print(f"  KDE NLL vs scipy: max abs diff {np.abs(ours_kde.value.ravel()[chosen] - reference_kde).max():.1e}")
    print(
        f"unimodal Gaussian draws (200 points, K = 100): mean AMD {100 * unimodal[0]:+.2f}%, mean AMV {100 * unimodal[1]:+.2f}% vs sklearn"
    )
    print(f"clearly bimodal points (40, K = 200): same BIC choice for {bimodal:.0%}")
    amd_summary, kde_summary = ours_amd.summary(), ours_kde.summary()
    print(
        f"\nwhole split: AMD {amd_summary['value']:.4f} (fit success {amd_summary['fit_success']:.1%}, mean components "
        f"{amd_summary['mean_components']:.2f}), AMV {ours_amv.summary()['value']:.3f} ft^2, KDE NLL {kde_summary['value']:.4f} "
        f"(fit success {kde_summary['fit_success']:.1%})"
    )


def _max_relative(ours: np.ndarray, theirs: np.ndarray) -> float:
    return float(np.max(np.abs(ours - theirs) / np.abs(theirs), initial=0.0))


def _percent(ours: float, theirs: float) -> str:
    return f"{100 * (ours - theirs) / theirs:+.2f}%"


if __name__ == "__main__":
    main()
