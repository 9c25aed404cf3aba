"""AMD/AMV and KDE NLL: known answers, numerical stability, determinism and honest failure reporting."""

import math

import numpy as np
import pytest

from followme_core import ShapeError, ValueCheckError
from followme_core.plugin_system.manager import get_plugin_manager
from followme_plugins.metrics.amd_amv import amd, amv, erf, erfcx, log_segment_integral, mixture_mahalanobis
from followme_plugins.metrics.gaussian_mixture import fit_best_mixture
from followme_plugins.metrics.kde_nll import kde_log_density, kde_nll

COV = np.array([[4.0, 1.5], [1.5, 2.0]])


def gaussian_samples(rng, windows, k, steps, cov=COV, offset=(1000.0, -300.0)):
    """``[windows, k, steps, 2]`` draws from one Gaussian, and ``[windows, steps, 2]`` truths from the same one."""
    factor = np.linalg.cholesky(cov)
    samples = rng.standard_normal((windows, k, steps, 2)) @ factor.T + offset
    truth = rng.standard_normal((windows, steps, 2)) @ factor.T + offset
    return samples, truth


def test_erf_and_erfcx_match_the_standard_library():
    x = np.linspace(-6, 6, 1201)
    assert np.abs(erf(x) - np.array([math.erf(v) for v in x])).max() < 1.2e-7
    x = np.linspace(0, 26, 1301)
    exact = np.array([math.exp(v * v) * math.erfc(v) for v in x])
    assert (np.abs(erfcx(x) - exact) / exact).max() < 1.2e-7
    far = np.array([1e3, 1e8, 1e150])
    assert np.allclose(erfcx(far), 1 / (far * math.sqrt(math.pi)), rtol=1e-6)


def test_segment_integral_matches_high_precision_in_every_regime():
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 60

    def exact(zv, zu):
        s, c, w = (mp.mpf(float(a @ b)) for a, b in ((zv, zv), (zv, zu), (zu, zu)))
        if s == 0:
            return float(-w / 2)
        a, half = c / s, mp.sqrt(s / 2)
        lo, hi = -half * a, half * (1 - a)
        diff = mp.erfc(lo) - mp.erfc(hi) if lo >= 0 else (mp.erfc(-hi) - mp.erfc(-lo) if hi <= 0 else mp.erf(hi) - mp.erf(lo))
        return float(-(w - c * c / s) / 2 + mp.log(mp.sqrt(mp.pi / (2 * s)) * diff))

    rng = np.random.default_rng(3)
    for scale in (0.0, 1e-9, 1e-3, 0.3, 1.0, 3.0, 30.0, 1e4, 1e6):
        zv, zu = rng.standard_normal((2, 2, 40)) * scale * rng.choice([0.01, 1.0, 100.0], size=(2, 1, 40))
        got = log_segment_integral((zv[0], zv[1]), (zu[0], zu[1]))
        want = np.array([exact(zv[:, i], zu[:, i]) for i in range(40)])
        assert np.isfinite(got).all()
        assert np.all(np.abs(got - want) <= 3e-7 * np.maximum(1.0, np.abs(want))), scale


def test_many_gaussian_samples_give_the_known_amd_and_amv():
    # 1200 truths: the mean of their chi(2) distances has a standard error of 1.6%.
    samples, truth = gaussian_samples(np.random.default_rng(0), windows=600, k=200, steps=2)
    distances, variances = amd(samples, truth), amv(samples)
    assert distances.summary()["fit_success"] == 1.0
    # The distance of a draw from its own 2-D Gaussian follows a chi distribution with 2 degrees of freedom.
    assert distances.summary()["value"] == pytest.approx(math.sqrt(math.pi / 2), rel=0.05)
    assert variances.summary()["value"] == pytest.approx(np.linalg.eigvalsh(COV).max(), rel=0.02)
    assert (distances.diagnostics["mean_components"] == 1).mean() > 0.9


def test_two_separated_clusters_select_two_components():
    rng = np.random.default_rng(1)
    # Enough samples that no component can win BIC by collapsing onto two nearby samples (as with scikit-learn).
    points = rng.standard_normal((100, 200, 2)) + np.where(np.arange(200)[:, None] < 100, [0.0, 0.0], [60.0, 25.0])
    fit = fit_best_mixture(points)
    assert (fit.n_components == 2).all()
    assert np.allclose(np.sort(fit.weights[:, :2], axis=1), 0.5)


def _reference_distance(weights, means, covariances, truth):
    """Social-Implicit's mahalanobis_d for one point, evaluated in 60-digit arithmetic."""
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 60
    centre = mp.matrix([sum(mp.mpf(w) * m[i] for w, m in zip(weights, means)) for i in range(2)])
    y = mp.matrix(list(truth))
    v = centre - y
    numerator, denominator = mp.zeros(2, 2), mp.mpf(0)
    for w, m, cov in zip(weights, means, covariances):
        precision = mp.inverse(mp.matrix(cov.tolist()))
        u = mp.matrix(list(m)) - y
        b2 = 1 / (v.T * precision * v)[0]
        a = b2 * (v.T * precision * u)[0]
        z = (u.T * precision * u)[0] - b2 * (v.T * precision * u)[0] ** 2
        lo, hi = -a / mp.sqrt(2 * b2), (1 - a) / mp.sqrt(2 * b2)
        diff = mp.erfc(lo) - mp.erfc(hi) if lo >= 0 else (mp.erfc(-hi) - mp.erfc(-lo) if hi <= 0 else mp.erf(hi) - mp.erf(lo))
        mass = mp.sqrt(mp.pi * b2 / 2) * mp.exp(-z / 2) * diff
        numerator += precision * (w * mass)
        denominator += w * mass
    return float(mp.sqrt((v.T * (numerator / denominator) * v)[0]))


@pytest.mark.parametrize("spread, distance", [(1.0, 3.0), (1e-3, 50.0), (1e-3, 5000.0), (5.0, 1e-6)])
def test_amd_is_finite_and_exact_for_far_truths_and_tight_mixtures(spread, distance):
    rng = np.random.default_rng(2)
    # Two tight clusters: the closed form underflows to 0/0 here without log-space evaluation.
    points = rng.standard_normal((5, 30, 2)) * spread + np.where(np.arange(30)[:, None] < 15, [0.0, 0.0], [40.0 * spread, 10.0 * spread])
    truth = points.mean(axis=1) + [distance, -0.5 * distance]
    fit = fit_best_mixture(points)
    got = mixture_mahalanobis(fit, truth)
    assert np.isfinite(got).all()
    for i in range(len(points)):
        used = fit.weights[i] > 0
        want = _reference_distance(fit.weights[i][used], fit.means[i][used], fit.covariances[i][used], truth[i])
        assert got[i] == pytest.approx(want, rel=1e-6)


def test_identical_samples_are_failed_points_not_a_large_distance():
    samples = np.full((3, 20, 4, 2), 7.0)
    truth = np.full((3, 4, 2), 9.0)
    distances = amd(samples, truth).summary()
    assert distances["fit_success"] == 0.0 and distances["failed_degenerate_samples"] == 1.0
    assert math.isnan(distances["value"])  # not 2.8 ft over a reg_covar-wide mixture, i.e. thousands
    spreads = amv(samples).summary()
    assert spreads["fit_success"] == 0.0 and math.isnan(spreads["value"])
    density = kde_nll(samples, truth).summary()
    assert density["fit_success"] == 0.0 and density["failed_singular_covariance"] == 1.0
    assert math.isnan(density["value"])


def test_degenerate_points_are_excluded_from_the_mean_and_counted_as_failed():
    rng = np.random.default_rng(3)
    samples = rng.normal(size=(4, 20, 5, 2)) * 3
    truth = rng.normal(size=(4, 5, 2))
    spread = amd(samples[2:], truth[2:]).summary()
    samples[:2] = samples[:2, :1]  # two deterministic windows
    mixed = amd(samples, truth).summary()
    assert mixed["fit_success"] == 0.5 and mixed["failed_degenerate_samples"] == 0.5
    assert mixed["value"] == pytest.approx(spread["value"])


def test_one_sample_per_window_gives_no_amd():
    rng = np.random.default_rng(4)
    result = amd(rng.normal(size=(3, 1, 4, 2)), rng.normal(size=(3, 4, 2))).summary()
    assert math.isnan(result["value"]) and result["failed_degenerate_samples"] == 1.0


def test_failed_points_are_reported_and_left_out_not_counted_as_zero():
    rng = np.random.default_rng(4)
    samples, truth = gaussian_samples(rng, windows=4, k=20, steps=5)
    samples[0, :, 2] = samples[0, 0, 2]  # identical: no 2-D KDE at this point
    samples[1, :, 3, 1] = 2 * samples[1, :, 3, 0]  # collinear
    scores = kde_nll(samples, truth)
    summary = scores.summary()
    assert summary["fit_success"] == pytest.approx(18 / 20)
    assert summary["failed_singular_covariance"] == pytest.approx(2 / 20)
    assert summary["value"] == pytest.approx(np.nanmean(scores.value))
    assert np.isnan(scores.value[0, 2]) and np.isnan(scores.value[1, 3])


def test_points_that_cannot_be_fitted_are_failures_not_zeros():
    samples, truth = gaussian_samples(np.random.default_rng(11), windows=2, k=20, steps=3)
    samples[0] *= 1e200  # squares overflow: no mixture can be fitted at these points
    for scores in (amd(samples, truth), amv(samples)):
        summary = scores.summary()
        assert summary["fit_success"] == 0.5 and summary["failed_non_finite_parameters"] == 0.5
        assert np.isnan(scores.value[0]).all() and summary["value"] == pytest.approx(np.nanmean(scores.value[1]))


def test_results_are_deterministic_and_independent_of_batching_and_order():
    samples, truth = gaussian_samples(np.random.default_rng(5), windows=30, k=20, steps=6)
    first, again = amd(samples, truth), amd(samples.copy(), truth.copy())
    assert np.array_equal(first.value, again.value)
    order = np.random.default_rng(0).permutation(30)
    assert np.array_equal(amd(samples[order], truth[order]).value, first.value[order])
    assert np.array_equal(amv(samples[:7]).value, amv(samples).value[:7])
    assert np.array_equal(amd(samples, truth, seed=1).value, amd(samples, truth, seed=1).value)


def test_kde_matches_its_definition():
    rng = np.random.default_rng(6)
    samples, truth = gaussian_samples(rng, windows=2, k=12, steps=3)
    got, singular = kde_log_density(samples, truth)
    assert not singular.any()
    for b in range(2):
        for t in range(3):
            points = samples[b, :, t]
            bandwidth = np.cov(points.T) * len(points) ** (-1 / 3)
            diff = truth[b, t] - points
            maha = np.einsum("ki,ij,kj->k", diff, np.linalg.inv(bandwidth), diff)
            density = np.mean(np.exp(-maha / 2)) / (2 * np.pi * np.sqrt(np.linalg.det(bandwidth)))
            assert got[b, t] == pytest.approx(np.log(density), rel=1e-9)


def test_kde_nll_clips_the_log_density_of_far_truths():
    samples, truth = gaussian_samples(np.random.default_rng(7), windows=2, k=20, steps=2)
    scores = kde_nll(samples, truth + 1e4)
    assert np.allclose(scores.value, 20.0)


def test_metrics_are_registered_and_report_fit_success():
    manager = get_plugin_manager()
    samples, truth = gaussian_samples(np.random.default_rng(8), windows=6, k=20, steps=4)
    for name in ("amd", "amv", "kde-nll"):
        metric = manager.create("metric", name)
        metric(samples[:3], truth[:3])
        metric(samples[3:], truth[3:])
        result = metric.compute()
        assert result["fit_success"] == 1.0 and np.isfinite(result["value"])
        assert not any(key.startswith("failed_") and value for key, value in result.items())


@pytest.mark.parametrize("function", [amd, kde_nll])
def test_bad_inputs_raise_one_line_errors(function):
    samples, truth = gaussian_samples(np.random.default_rng(9), windows=2, k=5, steps=3)
    with pytest.raises(ShapeError):
        function(samples, truth[:, :2])
    samples[0, 0, 0, 0] = np.nan
    with pytest.raises(ValueCheckError):
        function(samples, truth)


def _sklearn_lowest_bic(mixture, points):
    """1, 2, ... 4 components until the BIC stops improving, as the Social-Implicit reference fits them."""
    best = mixture.GaussianMixture(1, covariance_type="full", random_state=0).fit(points)
    for n in range(2, 5):
        candidate = mixture.GaussianMixture(n, covariance_type="full", random_state=0).fit(points)
        if candidate.bic(points) >= best.bic(points):
            break
        best = candidate
    return best


def test_agrees_with_scikit_learn_on_unimodal_inputs():
    mixture = pytest.importorskip("sklearn.mixture")
    threadpoolctl = pytest.importorskip("threadpoolctl")
    samples, truth = gaussian_samples(np.random.default_rng(10), windows=30, k=100, steps=1)
    with threadpoolctl.threadpool_limits(1):
        theirs = [_sklearn_lowest_bic(mixture, points) for points in samples[:, :, 0]]
    their_amd = [_reference_distance(g.weights_, g.means_, g.covariances_, y) for g, y in zip(theirs, truth[:, 0])]
    their_amv = []
    for g in theirs:
        spread = g.means_ - g.weights_ @ g.means_
        their_amv.append(
            np.linalg.eigvalsh(np.einsum("m,mij->ij", g.weights_, g.covariances_ + spread[:, :, None] * spread[:, None, :])).max()
        )
    assert amd(samples, truth).value.mean() == pytest.approx(np.mean(their_amd), rel=0.01)
    assert amv(samples).value.mean() == pytest.approx(np.mean(their_amv), rel=0.01)
