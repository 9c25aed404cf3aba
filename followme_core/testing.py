"""Conformance checks for plugin authors: run them against your predictor, sampler or metric.

Each ``check_*`` function raises AssertionError with a message naming what broke, so it reads
well inside any test runner::

    from followme_core.testing import check_predictor
    def test_my_predictor_conforms():
        check_predictor(MyPredictor())

The built-in plugins run the same checks (tests/test_conformance.py).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from followme_core.errors import FollowMeError
from followme_core.interfaces import Metric, Predictor, Sampler
from followme_core.scene import Batch, Scene, VehicleClass


def example_batch(num_windows: int = 6, pred_len: int = 12, obs_len: int = 10, seed: int = 0) -> Batch:
    """Windows of ego, lead and 0-3 other vehicles driving smooth curves at 30-60 ft/s; feet, 10 Hz."""
    rng = np.random.default_rng(seed)
    scenes = []
    for i in range(num_windows):
        num = 2 + i % 4
        t = np.arange(obs_len + pred_len)[:, None] * 0.1
        heading = rng.uniform(-np.pi, np.pi, num) + rng.uniform(-0.2, 0.2, num) * t
        speed = rng.uniform(30, 60, num)
        step = 0.1 * speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)  # [T, N, 2]
        start = rng.uniform(-500, 500, (num, 2))
        start[1:] = start[0] + rng.uniform(-300, 300, (num - 1, 2))
        track = start + np.cumsum(step, axis=0)
        classes = np.array([VehicleClass.EGO, VehicleClass.LEAD] + [VehicleClass.OTHER] * (num - 2))
        scenes.append(Scene(track[:obs_len], classes, track[obs_len:, 0], f"example-{i}", 10 * i))
    return Batch.from_scenes(scenes)


def with_extra_padding(batch: Batch, columns: int = 2) -> Batch:
    """``batch`` with ``columns`` more padded vehicle rows (zeros, masked out)."""
    pad = ((0, 0), (0, columns))
    return Batch(
        np.pad(batch.obs, ((0, 0), (0, 0), (0, columns), (0, 0))),
        np.pad(batch.classes, pad, constant_values=VehicleClass.OTHER),
        np.pad(batch.mask, pad, constant_values=False),
        batch.pred_len, batch.future, batch.sources, batch.start_frames,
    )


def check_samples_contract(name: str, samples: np.ndarray, batch: Batch, num_samples: int) -> None:
    samples = np.asarray(samples)
    expected = (len(batch), num_samples, batch.pred_len, 2)
    assert samples.shape == expected, f"{name}: returned shape {samples.shape}, expected [B, K, T_pred, 2] = {expected}"
    assert np.issubdtype(samples.dtype, np.floating), f"{name}: returned dtype {samples.dtype}, expected float"
    assert np.isfinite(samples).all(), f"{name}: returned NaN or inf"


def check_predictor(predictor: Predictor, batch: Batch | None = None, num_samples: int = 5, atol: float = 1e-4) -> None:
    """Shapes, dtype, units (absolute feet), seeding, batching and padding invariance."""
    batch = example_batch() if batch is None else batch
    name = f"predictor {getattr(predictor, 'name', type(predictor).__name__)!r}"
    assert isinstance(getattr(predictor, "name", None), str), f"{name}: needs a class attribute `name`"
    samples = predictor.predict(batch, num_samples=num_samples, seed=7)
    check_samples_contract(name, samples, batch, num_samples)
    np.testing.assert_allclose(predictor.predict(batch, num_samples=num_samples, seed=7), samples, atol=atol,
                               err_msg=f"{name}: the same seed gave different samples")
    np.testing.assert_allclose(predictor.predict(batch[1:3], num_samples=num_samples, seed=7), samples[1:3], atol=atol,
                               err_msg=f"{name}: a window's samples depend on the other windows in its batch")
    np.testing.assert_allclose(predictor.predict(with_extra_padding(batch), num_samples=num_samples, seed=7), samples, atol=atol,
                               err_msg=f"{name}: padded (masked) vehicle rows changed the prediction")
    last = batch.last_ego_position[:, None]
    reach = 3 * np.linalg.norm(np.diff(batch.obs[:, :, 0], axis=1), axis=-1).max() + 1.0
    assert (np.linalg.norm(samples[:, :, 0] - last, axis=-1) < reach).all(), (
        f"{name}: the first predicted position is far from the last observed one; "
        "predictions must be absolute positions in feet, not displacements"
    )


def check_sampler(sampler: Sampler, distribution: object, batch: Batch, num_samples: int = 5) -> None:
    """Shapes and seeding of ``sampler`` drawing from ``distribution`` for ``batch``."""
    name = f"sampler {getattr(sampler, 'name', type(sampler).__name__)!r}"
    samples = sampler.sample(distribution, batch, num_samples, seed=3)
    check_samples_contract(name, samples, batch, num_samples)
    np.testing.assert_array_equal(sampler.sample(distribution, batch, num_samples, seed=3), samples,
                                  err_msg=f"{name}: the same seed gave different samples")
    assert not np.array_equal(sampler.sample(distribution, batch, num_samples, seed=4), samples), f"{name}: the seed changes nothing"


def _values(result: float | Mapping[str, float]) -> dict[str, float]:
    return {"value": float(result)} if not isinstance(result, Mapping) else {k: float(v) for k, v in result.items()}


def check_metric(make_metric: Callable[[], Metric], num_windows: int = 6, num_samples: int = 8) -> None:
    """Metadata, accumulation over batches equals one update, reset, and clear errors on bad input."""
    metric = make_metric()
    name = f"metric {getattr(metric, 'name', type(metric).__name__)!r}"
    assert isinstance(getattr(metric, "name", None), str), f"{name}: needs a class attribute `name`"
    assert isinstance(metric.unit, str) and isinstance(metric.lower_is_better, bool), f"{name}: needs `unit` (str) and `lower_is_better` (bool)"
    rng = np.random.default_rng(0)
    truth = np.cumsum(rng.normal(4.0, 1.0, (num_windows, 12, 2)), axis=1)
    samples = truth[:, None] + rng.normal(0, 3.0, (num_windows, num_samples, 12, 2))
    metric(samples, truth)
    whole = _values(metric.compute())
    assert all(np.isfinite(v) for v in whole.values()), f"{name}: compute() gave a non-finite value {whole}"
    metric.reset()
    half = num_windows // 2
    metric(samples[:half], truth[:half])
    metric(samples[half:], truth[half:])
    split = _values(metric.compute())
    assert whole.keys() == split.keys() and all(np.isclose(whole[k], split[k], rtol=1e-6) for k in whole), (
        f"{name}: two updates gave {split}, one update of the same windows gave {whole}"
    )
    try:
        metric(samples, truth[:, :5])
    except FollowMeError:
        pass
    else:
        raise AssertionError(f"{name}: accepted samples and truth of different lengths")
