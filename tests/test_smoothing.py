"""Smooth samples (followme_core.smoothing): the projection in time, its choice on validation, and a
network that smooths in its forward pass, its checkpoint and its ONNX export."""

from __future__ import annotations

import json

import numpy as np
import pytest

from followme_core import OptionError
from followme_core.scoring.kinematics import mean_abs_accel
from followme_core.smoothing import KINEMATIC_LIMIT, choose_smoothing, projection, smooth_positions, smooth_steps


def test_the_projection_is_symmetric_idempotent_and_keeps_the_polynomials_it_projects_onto():
    matrix = projection(30, 3)
    np.testing.assert_allclose(matrix, matrix.T, atol=1e-12)
    np.testing.assert_allclose(matrix @ matrix, matrix, atol=1e-12)
    t = np.arange(1, 31) / 30
    cubic = 2 * t - 5 * t**2 + 0.5 * t**3
    np.testing.assert_allclose(matrix @ cubic, cubic, atol=1e-12)
    assert abs(matrix @ (t**4)).max() > 0  # a higher degree is not kept whole
    assert not projection(30, 3).flags.writeable  # cached, so shared: nobody may change it


def test_smoothing_keeps_the_last_observed_step_and_removes_frame_to_frame_jitter():
    rng = np.random.default_rng(0)
    anchor = np.array([[[[4.0, 1.0]]]])  # [1, 1, 1, 2]: the last observed step, ft per frame
    jitter = rng.normal(scale=1.5, size=(1, 4, 30, 2))
    smoothed = smooth_steps(anchor + jitter, anchor, 2)
    assert np.abs(smoothed - anchor).mean() < 0.3 * np.abs(jitter).mean()
    # A sample already on a polynomial from the anchor comes back unchanged.
    t = (np.arange(1, 31) / 30)[:, None]
    smooth = anchor + 0.8 * t - 0.3 * t**2
    np.testing.assert_allclose(smooth_steps(smooth, anchor, 2), smooth, atol=1e-12)
    assert smooth_steps(jitter, anchor, 0) is jitter


def test_smoothing_gives_the_same_on_torch_tensors():
    torch = pytest.importorskip("torch")
    steps = np.random.default_rng(1).normal(size=(2, 3, 20, 2))
    anchor = np.random.default_rng(2).normal(size=(2, 1, 1, 2))
    np.testing.assert_allclose(smooth_steps(torch.from_numpy(steps), torch.from_numpy(anchor), 4).numpy(), smooth_steps(steps, anchor, 4))


@pytest.mark.parametrize("degree", [-1, 2.5, 17, float("nan")])
def test_a_bad_degree_is_refused_in_one_line(degree):
    from followme_core.smoothing import check_smoothing

    with pytest.raises(OptionError, match="whole number from 0 to 16"):
        check_smoothing(degree)


def _jittery_windows(windows: int = 40, frames: int = 30, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Truth that brakes smoothly from 5 ft per frame, and 6 samples of it with frame-to-frame jitter of 0.8 ft."""
    rng = np.random.default_rng(seed)
    obs_ego = np.stack([np.zeros((windows, 2)), np.tile([5.0, 0.0], (windows, 1))], axis=1)  # [B, 2, 2]
    braking = rng.uniform(0.0, 1.5, size=(windows, 1))
    speed = 5.0 - braking * (np.arange(1, frames + 1) / frames) ** 2  # ft per frame
    truth = np.stack([5.0 + np.cumsum(speed, axis=1), np.zeros((windows, frames))], axis=-1)
    samples = truth[:, None] + np.cumsum(rng.normal(scale=0.8, size=(windows, 6, frames, 2)), axis=2) * 0.2
    return samples, truth, obs_ego


def test_choose_smoothing_makes_jittery_samples_drivable_and_closer_to_the_truth():
    samples, truth, obs_ego = _jittery_windows()
    choice = choose_smoothing(samples, truth, obs_ego)
    by_degree = {row["degree"]: row for row in choice.tried}
    assert by_degree[0]["accel_ratio"] > KINEMATIC_LIMIT  # as they came, the samples jitter
    assert choice.degree > 0
    chosen = by_degree[choice.degree]
    assert 1 / KINEMATIC_LIMIT <= chosen["accel_ratio"] <= KINEMATIC_LIMIT
    assert chosen["ade"] < by_degree[0]["ade"]
    assert chosen["ade"] == min(row["ade"] for row in choice.tried if 1 / KINEMATIC_LIMIT <= row["accel_ratio"] <= KINEMATIC_LIMIT)
    ratio = mean_abs_accel(smooth_positions(samples, obs_ego, choice.degree), obs_ego, 10.0) / mean_abs_accel(truth[:, None], obs_ego, 10.0)
    assert ratio == pytest.approx(chosen["accel_ratio"])


def test_choose_smoothing_keeps_samples_that_are_already_drivable():
    _, truth, obs_ego = _jittery_windows()
    assert choose_smoothing(np.repeat(truth[:, None], 3, axis=1), truth, obs_ego).degree == 0


@pytest.fixture
def trained_run(calibrated_stgcnn_run):
    return calibrated_stgcnn_run


def test_the_network_smooths_in_its_forward_pass_as_the_map_frame_projection_does(trained_run):
    from followme_core.api import open_dataset
    from followme_plugins.predictors.stgcnn import StgcnnPredictor

    out, report = trained_run
    assert "smoothing" in report.summary["sample_spread"]
    windows = open_dataset("synthetic").windows("val", "3s").batch[:8]
    model = StgcnnPredictor.load(out)
    model.smoothing = 0
    plain = model.predict(windows, 6, seed=3)
    model.smoothing = 3
    np.testing.assert_allclose(model.predict(windows, 6, seed=3), smooth_positions(plain, windows.obs[:, -2:, 0], 3), atol=1e-4)
    with pytest.raises(OptionError, match="whole number"):
        model.smoothing = 1.5


def test_the_checkpoint_and_the_onnx_export_carry_the_smoothing(trained_run, tmp_path):
    pytest.importorskip("onnx", reason="export needs the train extra: pip install -e '.[train]'")
    import shutil

    from followme_core.api import open_dataset
    from followme_core.runtime import OnnxPredictor
    from followme_core.runtime.export import export_onnx
    from followme_plugins.predictors.stgcnn import StgcnnPredictor

    out, _ = trained_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    model = StgcnnPredictor.load(run)
    model.smoothing = 4
    model.save(run)
    assert json.loads((run / "stgcnn.json").read_text())["smoothing"] == 4
    loaded = StgcnnPredictor.load(run)
    assert loaded.smoothing == 4
    windows = open_dataset("synthetic").windows("test", "3s").batch[:8]
    export_onnx(loaded, tmp_path / "m.onnx", "3s", windows.obs_len, windows.pred_len, 10.0)
    np.testing.assert_allclose(
        OnnxPredictor(tmp_path / "m.onnx").predict(windows, 20, seed=1), loaded.predict(windows, 20, seed=1), atol=1e-4
    )
