"""Conformance checks for plugin authors: run them against your predictor, sampler or metric.

Each ``check_*`` function raises AssertionError with a message naming what broke, so it reads
well inside any test runner::

    from followme_core.testing import check_predictor
    def test_my_predictor_conforms():
        check_predictor(MyPredictor())

``plugins_for_test(my_plugin)`` registers a plugin in-process for the length of a ``with`` block.
The built-in plugins run the same checks (tests/test_conformance.py).
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

import numpy as np

from followme_core.errors import FollowMeError
from followme_core.interfaces import AnalysablePredictor, CandidatePlansPredictor, ExportablePredictor, Metric, Predictor, Sampler
from followme_core.lead_plan import LeadPlan
from followme_core.metric_context import CONTEXT_FIELDS, MetricContext
from followme_core.plugin_system import manager as _plugins
from followme_core.scene import Batch, Scene, VehicleClass


@contextmanager
def plugins_for_test(*plugins: object, builtins: bool = True) -> Iterator[_plugins.FollowMePlugins]:
    """A plugin manager holding ``plugins`` (modules or objects with ``@hookimpl`` functions), for tests.

    It loads no entry points, includes the built-in plugins unless ``builtins=False``, and is
    strict: a plugin that fails to register raises. Inside the ``with`` block it is the
    process-wide manager, so ``followme_core.api`` and the CLI (click's ``CliRunner``) see the
    plugins; the previous manager is restored afterwards. Create things with
    ``manager.create(kind, name, **options)``, kind one of ``predictor``, ``sampler``, ``trainer``,
    ``metric``, ``dataset``.
    """
    manager = _plugins.FollowMePlugins(load_entrypoints=False, builtins=_plugins.BUILTIN_PLUGINS if builtins else (), strict=True)
    for plugin in plugins:
        manager.register(plugin, getattr(plugin, "__name__", type(plugin).__name__))
    previous = _plugins._manager
    _plugins.set_plugin_manager(manager)
    try:
        yield manager
    finally:
        _plugins.set_plugin_manager(previous)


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


def following_batch(
    num_windows: int = 6, pred_len: int = 12, obs_len: int = 10, seed: int = 0, frame_rate: float = 10.0, first_frame: int | None = None
) -> Batch:
    """Windows of an ego following its lead along one arc (curvature up to 1/250 ft) at 30-60 ft/s, 40-120 ft
    behind, 0-3 ft off the lead's path, with 0-2 parked vehicles; with the lead's true future and plan
    (from ``first_frame``, by default 4 s back). Feet, ``frame_rate`` Hz. Every ``MetricContext`` field is
    there, so context metrics can be checked, and predictors whose ``plan_form`` is set get their plan."""
    rng = np.random.default_rng(seed)
    first_frame = -round(4 * frame_rate) if first_frame is None else first_frame
    frames = np.arange(first_frame, pred_len + 1)  # relative to the ego's last observed frame
    scenes = []
    for i in range(num_windows):
        kappa, heading = rng.uniform(-1 / 250, 1 / 250), rng.uniform(-np.pi, np.pi)
        start = rng.uniform(-500, 500, 2)
        speed, gap, offset = rng.uniform(30, 60), rng.uniform(40, 120), rng.uniform(-3, 3)
        ego_speed = speed * rng.uniform(0.9, 1.1)
        lead = _arc(gap + speed * frames / frame_rate, kappa, heading, start)
        ego_frames = np.arange(-obs_len + 1, pred_len + 1)
        ego = _arc(ego_speed * ego_frames / frame_rate, kappa, heading, start, offset)
        parked = start + rng.uniform(-300, 300, (i % 3, 2))
        obs = np.concatenate([ego[:obs_len, None], lead[frames <= 0][-obs_len:, None], np.repeat(parked[None], obs_len, 0)], axis=1)
        classes = np.array([VehicleClass.EGO, VehicleClass.LEAD] + [VehicleClass.OTHER] * len(parked))
        # The plan starts where the lead passed nearest the ego's last observed position.
        passed = np.argmin(np.linalg.norm(lead - ego[obs_len - 1], axis=-1))
        valid = np.arange(len(frames)) >= passed
        plan = LeadPlan(lead[None], valid[None], first_frame, frame_rate)
        scenes.append(Scene(obs, classes, ego[obs_len:], f"following-{i}", 10 * i, plan, lead[frames > 0]))
    return Batch.from_scenes(scenes)


def _arc(s: np.ndarray, kappa: float, heading: float, start: np.ndarray, lateral: float = 0.0) -> np.ndarray:
    """``[len(s), 2]`` points at arc lengths ``s`` (feet) along a circle of curvature ``kappa`` from ``start``, ``lateral`` ft to its left."""
    angle = heading + kappa * s
    x = (np.sin(angle) - np.sin(heading)) / kappa
    y = (np.cos(heading) - np.cos(angle)) / kappa
    normal = np.stack([-np.sin(angle), np.cos(angle)], axis=-1)
    return start + np.stack([x, y], axis=-1) + lateral * normal


def with_extra_padding(batch: Batch, columns: int = 2) -> Batch:
    """``batch`` with ``columns`` more padded vehicle rows (zeros, masked out)."""
    pad = ((0, 0), (0, columns))
    return replace(
        batch,
        obs=np.pad(batch.obs, ((0, 0), (0, 0), (0, columns), (0, 0))),
        classes=np.pad(batch.classes, pad, constant_values=VehicleClass.OTHER),
        mask=np.pad(batch.mask, pad, constant_values=False),
    )


def check_samples_contract(name: str, samples: np.ndarray, batch: Batch, num_samples: int) -> None:
    """AssertionError unless ``samples`` is a finite float numpy array ``[B, K, T_pred, 2]``."""
    assert isinstance(samples, np.ndarray), f"{name}: returned a {type(samples).__name__}, expected a numpy array [B, K, T_pred, 2]"
    expected = (len(batch), num_samples, batch.pred_len, 2)
    assert samples.shape == expected, f"{name}: returned shape {samples.shape}, expected [B, K, T_pred, 2] = {expected}"
    assert np.issubdtype(samples.dtype, np.floating), f"{name}: returned dtype {samples.dtype}, expected float"
    assert np.isfinite(samples).all(), f"{name}: returned NaN or inf"


def check_predictor(predictor: Predictor, batch: Batch | None = None, num_samples: int = 5, atol: float = 1e-4) -> None:
    """Output type, shape and dtype, units (absolute feet), seeding, padding and batching invariance."""
    batch = example_batch() if batch is None else batch
    name = f"predictor {getattr(predictor, 'name', type(predictor).__name__)!r}"
    assert isinstance(getattr(predictor, "name", None), str), f"{name}: needs a class attribute `name`"

    def predict(windows: Batch) -> np.ndarray:
        samples = predictor.predict(windows, num_samples=num_samples, seed=7)
        check_samples_contract(name, samples, windows, num_samples)
        return samples

    samples = predict(batch)
    np.testing.assert_allclose(predict(batch), samples, atol=atol, err_msg=f"{name}: the same seed gave different samples")
    np.testing.assert_allclose(
        predict(with_extra_padding(batch)),
        samples,
        atol=atol,
        err_msg=f"{name}: padded (masked) vehicle rows changed the prediction; ignore rows where batch.mask is False",
    )
    # Padded back to the full batch's vehicle count, so that only the neighbouring windows differ.
    pair = batch[1:3]
    pair = with_extra_padding(pair, batch.obs.shape[2] - pair.obs.shape[2])
    np.testing.assert_allclose(
        predict(pair), samples[1:3], atol=atol, err_msg=f"{name}: a window's samples depend on the other windows in its batch"
    )
    last = batch.last_ego_position[:, None]
    reach = 3 * np.linalg.norm(np.diff(batch.obs[:, :, 0], axis=1), axis=-1).max() + 1.0
    assert (np.linalg.norm(samples[:, :, 0] - last, axis=-1) < reach).all(), (
        f"{name}: the first predicted position is far from the last observed one; "
        "predictions must be absolute positions in feet, not displacements"
    )
    if isinstance(predictor, ExportablePredictor):
        dims = predictor.noise_dims(batch.pred_len)
        assert isinstance(dims, tuple) and all(isinstance(d, int) and d > 0 for d in dims), (
            f"{name}: noise_dims must be a tuple of positive ints (ExportablePredictor), got {dims!r}"
        )
    if isinstance(predictor, AnalysablePredictor):
        check_analysable(predictor, batch, num_samples, atol)
    if isinstance(predictor, CandidatePlansPredictor) and getattr(predictor, "plan_form", None) and batch.lead_plan is not None:
        check_candidate_plans(predictor, batch, num_samples, atol)


def check_candidate_plans(predictor: Predictor, batch: Batch, num_samples: int = 5, atol: float = 1e-4) -> None:
    """``predict_plans`` of window 0 on every window's plan equal to ``predict`` of that window repeated with each plan."""
    name = f"predictor {predictor.name!r}"
    assert isinstance(predictor, CandidatePlansPredictor) and batch.lead_plan is not None, f"{name}: no predict_plans or no plans"
    scene = batch.scene(0)
    together = predictor.predict_plans(scene, batch.lead_plan, num_samples, seed=7)
    one_by_one = predictor.predict(Batch.for_plans(scene, batch.lead_plan), num_samples, seed=7)
    np.testing.assert_allclose(
        together, one_by_one, atol=atol, err_msg=f"{name}: predict_plans is not predict of the scene repeated once per plan"
    )


def check_analysable(predictor: AnalysablePredictor, batch: Batch, num_samples: int = 5, atol: float = 1e-4) -> None:
    """``fusion_breakdown``'s keys and shapes, and ``predict_with_contributors`` with every vehicle equal to ``predict``."""
    name = f"predictor {predictor.name!r}"
    parts = predictor.fusion_breakdown(batch, seed=7)
    shapes = {"weights": batch.mask.shape, **dict.fromkeys(("own", "fusion", "lead", "others"), (len(batch), batch.pred_len))}
    got = {key: np.shape(value) for key, value in parts.items()}
    assert got == shapes, f"{name}: fusion_breakdown gave {got}, expected {shapes} (AnalysablePredictor)"
    everyone = predictor.predict_with_contributors(batch, np.ones(batch.mask.shape, bool), num_samples, seed=7)
    np.testing.assert_allclose(
        everyone,
        predictor.predict(batch, num_samples=num_samples, seed=7),
        atol=atol,
        err_msg=f"{name}: predict_with_contributors with every vehicle is not predict",
    )


def check_sampler(sampler: Sampler, distribution: object, batch: Batch, num_samples: int = 5) -> None:
    """Shapes and seeding of ``sampler`` drawing from ``distribution`` for ``batch``."""
    name = f"sampler {getattr(sampler, 'name', type(sampler).__name__)!r}"
    assert isinstance(distribution, sampler.distribution_type), (
        f"{name}: draws from {sampler.distribution_type.__name__}, given {type(distribution).__name__}"
    )
    samples = sampler.sample(distribution, batch, num_samples, seed=3)
    check_samples_contract(name, samples, batch, num_samples)
    np.testing.assert_array_equal(
        sampler.sample(distribution, batch, num_samples, seed=3), samples, err_msg=f"{name}: the same seed gave different samples"
    )
    assert not np.array_equal(sampler.sample(distribution, batch, num_samples, seed=4), samples), f"{name}: the seed changes nothing"


def _values(result: float | Mapping[str, float]) -> dict[str, float]:
    return {"value": float(result)} if not isinstance(result, Mapping) else {k: float(v) for k, v in result.items()}


def check_metric(make_metric: Callable[[], Metric], batch: Batch | None = None, num_samples: int = 8, frame_rate: float = 10.0) -> None:
    """Metadata, state declared with ``add_state``, accumulation over uneven batches equals one update,
    ``reset``, and one-line errors from ``update`` itself for truth of another length or batch size.

    ``batch`` (default ``following_batch()``) supplies the truth and, for metrics with
    ``context_fields``, the ``MetricContext``; samples are the truth plus 3 ft noise.
    """
    metric = make_metric()
    name = f"metric {getattr(metric, 'name', type(metric).__name__)!r}"
    assert isinstance(getattr(metric, "name", None), str), f"{name}: needs a class attribute `name`"
    assert isinstance(metric.unit, str) and isinstance(metric.lower_is_better, bool), (
        f"{name}: needs `unit` (str) and `lower_is_better` (bool)"
    )
    unknown = [field for field in metric.context_fields if field not in CONTEXT_FIELDS]
    assert not unknown, f"{name}: context_fields names {unknown}, not fields of MetricContext ({', '.join(CONTEXT_FIELDS)})"
    batch = following_batch(frame_rate=frame_rate) if batch is None else batch
    count = len(batch)
    assert count >= 3 and batch.future is not None, f"{name}: check_metric needs a batch of at least 3 windows with futures"
    truth = batch.future
    samples = truth[:, None] + np.random.default_rng(0).normal(0, 3.0, (count, num_samples, *truth.shape[1:]))
    context = MetricContext.from_batch(batch, frame_rate, source="check_metric's batch")

    def score(target: Metric, rows: slice) -> None:
        target(samples[rows], truth[rows], context[rows])

    before = _snapshot(metric)
    score(metric, slice(None))
    hidden = [attr for attr, value in vars(metric).items() if attr not in metric._defaults and not _same(before.get(attr), value)]
    assert not hidden, (
        f"{name}: update() changed attribute {hidden[0]!r}, which it keeps outside add_state, so reset() does not clear it; "
        "declare accumulators with self.add_state(name, default)"
    )
    whole = _values(metric.compute())
    assert all(np.isfinite(v) for v in whole.values()), f"{name}: compute() gave a non-finite value {whole}"

    metric.reset()
    score(metric, slice(0, 2))
    fresh = make_metric()
    score(fresh, slice(0, 2))
    _assert_same(
        name,
        _values(metric.compute()),
        _values(fresh.compute()),
        "after reset() it scored {0} where a fresh metric scored {1}: reset() misses some state",
    )

    metric.reset()
    score(metric, slice(0, 1))
    score(metric, slice(1, None))
    _assert_same(
        name,
        _values(metric.compute()),
        whole,
        f"updates of 1 and {count - 1} windows gave {{0}}, one update of all {count} gave {{1}}: "
        "it averages per-batch means; accumulate sums and counts instead",
    )

    # Checks added in 0.2.0, which metrics written to 0.1's docs do not pass: a DeprecationWarning for one
    # minor release (docs/versions.md), an AssertionError from 0.3.0.
    for what, bad in (("length", truth[:, :-2]), ("batch size", truth[:-1])):
        try:
            metric.update(samples, bad, context) if metric.context_fields else metric.update(samples, bad)
        except FollowMeError:
            continue
        except Exception as exc:
            problem = f"raised {type(exc).__name__} ({exc}), not a one-line FollowMeError"
        else:
            problem = f"accepted it ({bad.shape} against samples {samples.shape})"
        warnings.warn(
            f"{name}: update() given truth of another {what} {problem}; check inputs with followme_core.check_samples "
            "(check_metric fails here from followme 0.3.0)",
            DeprecationWarning,
            stacklevel=2,
        )


def _assert_same(name: str, got: dict[str, float], expected: dict[str, float], message: str) -> None:
    same = got.keys() == expected.keys() and all(np.isclose(got[k], expected[k], rtol=1e-6, equal_nan=True) for k in got)
    assert same, f"{name}: " + message.format(got, expected)


def _snapshot(metric: Metric) -> dict[str, Any]:
    return {attr: copy.deepcopy(value) for attr, value in vars(metric).items()}


def _same(a: Any, b: Any) -> bool:
    """Equality for state values: arrays, containers of them, numbers."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    try:
        return bool(a == b)
    except (TypeError, ValueError):
        return a is b
