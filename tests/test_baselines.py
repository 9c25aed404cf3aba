import numpy as np
import pytest

from followme_core import Batch, CheckpointError, Scene
from followme_plugins.predictors.constant_velocity import ConstantVelocityPredictor
from followme_plugins.predictors.kalman import KalmanPredictor
from followme_plugins.trainers.kalman_noise import KalmanNoiseTrainer
from followme_core.data.windows import WindowProtocol, windows_from_recordings
from tests.helpers import straight_recording


def straight_batch(pred_len=30):
    recording = straight_recording(frames=200, speed=4.4)
    return windows_from_recordings([("straight", recording)], WindowProtocol(pred_len=pred_len)).batch


@pytest.mark.parametrize("pred_len", [30, 80])
def test_constant_velocity_reproduces_a_straight_constant_speed_trajectory(pred_len):
    batch = straight_batch(pred_len)
    samples = ConstantVelocityPredictor().predict(batch, num_samples=3)
    assert samples.shape == (len(batch), 3, pred_len, 2)
    np.testing.assert_allclose(samples, np.broadcast_to(batch.future[:, None], samples.shape), atol=1e-9)


@pytest.mark.parametrize("pred_len", [30, 80])
def test_kalman_forecast_reproduces_a_straight_constant_speed_trajectory(pred_len):
    batch = straight_batch(pred_len)
    kalman = KalmanPredictor()
    mean, cov = kalman.model.forecast(batch.obs[:, :, 0], pred_len)
    np.testing.assert_allclose(mean, batch.future, atol=1e-9)
    assert cov.shape == (pred_len, 2, 2) and (np.diff(cov[:, 0, 0]) > 0).all()
    samples = kalman.predict(batch, num_samples=200, seed=3)
    # The samples are centred on the exact trajectory; their spread is the predictive covariance.
    np.testing.assert_allclose(samples.mean(1)[:, -1], batch.future[:, -1], atol=4 * np.sqrt(cov[-1, 0, 0] / 200))
    np.testing.assert_allclose(samples[:, :, -1, 0].var(1).mean(), cov[-1, 0, 0], rtol=0.1)


def test_kalman_samples_depend_on_the_seed_and_window_only():
    batch = straight_batch()
    kalman = KalmanPredictor()
    first = kalman.predict(batch, 20, seed=1)
    np.testing.assert_array_equal(first, kalman.predict(batch, 20, seed=1))
    assert not np.allclose(first, kalman.predict(batch, 20, seed=2))
    np.testing.assert_array_equal(first[2:4], kalman.predict(batch[2:4], 20, seed=1))


def test_kalman_save_load_roundtrip(tmp_path):
    kalman = KalmanPredictor(accel_psd=12.5, position_std=0.3)
    kalman.save(tmp_path)
    loaded = KalmanPredictor.load(tmp_path)
    assert loaded.describe() == kalman.describe()
    (tmp_path / "kalman.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not a valid Kalman parameter file"):
        KalmanPredictor.load(tmp_path)
    with pytest.raises(CheckpointError, match="no Kalman parameters"):
        KalmanPredictor.load(tmp_path / "empty")


def test_kalman_noise_fit_finds_the_simulated_noise():
    rng = np.random.default_rng(0)
    dt, steps = 0.1, 120
    velocity = 40 + np.cumsum(rng.normal(0, np.sqrt(8.0 * dt), (30, steps, 2)), axis=1)  # accel_psd 8 ft^2/s^3
    positions = np.cumsum(velocity * dt, axis=1)
    scenes = []
    for track in positions:
        for start in range(0, steps - 40, 10):
            obs = np.stack([track[start : start + 10], track[start : start + 10] + 50], axis=1)
            scenes.append(Scene(obs, np.array([0, 1]), track[start + 10 : start + 40], "sim", start))
    batch = Batch.from_scenes(scenes)
    kalman = KalmanPredictor()
    report = KalmanNoiseTrainer(grid={"accel_psd": (0.5, 2.0, 8.0, 32.0, 128.0), "position_std": (0.01, 0.1, 1.0)}).fit(
        kalman, batch, batch
    )
    assert report.summary["accel_psd"] == 8.0
