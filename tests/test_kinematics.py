"""``kinematic-realism``: hand cases of the samples' acceleration, jerk and direction reversals."""

from __future__ import annotations

import numpy as np
import pytest

from followme_core import MetricContext, OptionError, ShapeError
from followme_core.api import create_metrics
from followme_core.testing import check_metric
from followme_plugins.metrics.kinematics import KinematicRealism, kinematic_realism, kinematics


def straight(speed_ft_s: float, frames: int = 30, accel: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``[frames + 2, 2]`` along x from frame -1 at ``speed_ft_s`` (at frame 0) and ``accel`` ft/s^2, 10 Hz:
    the two observed ones, then the predicted ones."""
    t = np.arange(-1, frames + 1) / 10.0
    return np.stack([speed_ft_s * t + accel * t * t / 2, np.zeros_like(t)], axis=-1)[:2], np.stack(
        [speed_ft_s * t + accel * t * t / 2, np.zeros_like(t)], axis=-1
    )[2:]


def test_constant_velocity_has_no_acceleration_jerk_or_reversal():
    previous, future = straight(44.0)
    values = kinematics(future, previous, 10.0)
    assert np.allclose(values["accel"], 0.0, atol=1e-9) and np.allclose(values["accel_forward"], 0.0, atol=1e-9)
    assert np.allclose(values["jerk"], 0.0, atol=1e-9) and not values["reversal"].any()
    assert values["accel"].shape == (28,) and values["accel_forward"].shape == (29,) and values["jerk"].shape == (26,)


def test_constant_acceleration_is_measured_and_has_no_jerk():
    previous, future = straight(30.0, accel=3.0)
    values = kinematics(future, previous, 10.0)
    assert values["accel"] == pytest.approx(np.full(28, 3.0)) and values["accel_forward"] == pytest.approx(np.full(29, 3.0))
    assert np.allclose(values["jerk"], 0.0, atol=1e-9)


def test_a_zig_zag_reverses_and_a_jump_from_the_observation_counts():
    previous, future = straight(40.0, frames=10)
    back_and_forth = future.copy()
    back_and_forth[1::2, 0] -= 8.0  # every other frame 8 ft back: 4 ft forward, 8 back, 12 forward, ...
    values = kinematics(back_and_forth, previous, 10.0)
    assert values["reversal"][1:].all() and not values["reversal"][0]
    assert values["accel_forward"].mean() > 100.0
    # The first predicted step counts: a prediction 9 ft behind steps 5 ft back from the last observed position,
    # then forward again: two reversals.
    jumped = kinematics(future - [9.0, 0.0], previous, 10.0)
    assert jumped["reversal"][:2].all() and not jumped["reversal"][2:].any() and jumped["accel_forward"][0] == pytest.approx(100.0)
    # A car standing still jitters by less than STILL_STEP_FT: no reversal.
    still = np.zeros((10, 2))
    still[::2] = 0.001
    assert not kinematics(still, np.zeros((2, 2)), 10.0)["reversal"].any()


def context_of(previous: np.ndarray, windows: int, unit: str = "ft") -> MetricContext:
    obs = np.zeros((windows, 10, 2, 2))
    obs[:, -2:, 0] = previous
    obs[:, :, 1] = [500.0, 0.0]
    return MetricContext(obs=obs, frame_rate=10.0, length_unit=unit, source="test")


def test_the_metric_reports_samples_beside_the_truth_in_feet():
    previous, future = straight(40.0)
    truth = np.stack([future, future])
    jittered = truth[:, None].repeat(3, axis=1) + np.random.default_rng(0).normal(0, 1.0, (2, 3, 30, 2))
    metric = create_metrics(["kinematic-realism"])["kinematic-realism"]
    metric(jittered, truth, context_of(previous, 2))
    result = metric.compute()
    assert result["true_accel_ft_s2"] == pytest.approx(0.0, abs=1e-9) and result["true_reversal_fraction"] == 0.0
    assert result["value"] == result["accel_ft_s2"] > 10.0 and result["reversal_fraction"] > 0.01
    assert result["accel_forward_ft_s2"] > result["accel_ft_s2"] and np.isnan(result["accel_ratio"])
    # On metre data the same motion reads the same in feet.
    metres = KinematicRealism()
    metres(jittered * 0.3048, truth * 0.3048, context_of(previous * 0.3048, 2, "m"))
    assert metres.compute()["accel_ft_s2"] == pytest.approx(result["accel_ft_s2"])


def test_bad_input_is_one_line():
    previous, future = straight(40.0, frames=4)
    with pytest.raises(ShapeError, match="at least 5 predicted frames"):
        kinematic_realism(future[None, None], future[None], context_of(previous, 1).obs, 10.0)
    metric = KinematicRealism()
    with pytest.raises(OptionError, match="needs the observed positions"):
        metric(np.zeros((1, 1, 30, 2)), np.zeros((1, 30, 2)), MetricContext(frame_rate=10.0, source="test"))
    with pytest.raises(OptionError, match="length unit"):
        kinematic_realism(np.zeros((1, 1, 30, 2)), np.zeros((1, 30, 2)), np.zeros((1, 10, 1, 2)), 10.0, "yd")


def test_it_conforms():
    check_metric(KinematicRealism)


def test_followme_eval_shows_it_beside_ade():
    import json

    from click.testing import CliRunner

    from followme_cli.main import cli

    args = ["eval", "--predictor", "constant-velocity", "--dataset", "synthetic", "--horizon", "3s", "--samples", "2"]
    result = CliRunner().invoke(cli, [*args, "--metrics", "ade,fde,kinematic-realism", "--json"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    scores = json.loads(result.stdout)["metrics"]["kinematic-realism"]
    # Constant velocity from the last observed step: no acceleration at all; the simulated drivers do accelerate.
    assert scores["accel_ft_s2"] == pytest.approx(0.0, abs=1e-6) and scores["true_accel_ft_s2"] > 0.1
    assert scores["reversal_fraction"] == 0.0 and "ade" in json.loads(result.stdout)["metrics"]
