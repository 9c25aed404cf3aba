"""A Kalman filter on the ego's observed positions with a constant-velocity motion model.

Constant velocity rather than constant acceleration: one second of observation gives a noisy
acceleration estimate, and extrapolated quadratically over 3-8 s it dominates the forecast;
the acceleration is instead absorbed by the process noise (white-noise acceleration model).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from followme_core import Batch, hookimpl
from followme_core.interfaces import ExportablePredictor, SamplingPredictor
from followme_plugins.predictors.parameter_file import ParameterFilePredictor
from followme_plugins.samplers.linear_gaussian import LinearGaussianForecast, cholesky

PARAMS_FILE = "kalman.json"


@dataclass(frozen=True)
class ConstantVelocityModel:
    """State ``[x, y, vx, vy]`` (feet, feet per second); white-noise acceleration of spectral
    density ``accel_psd`` (ft^2/s^3); isotropic position noise of std ``position_std`` (ft)."""

    dt: float
    accel_psd: float
    position_std: float

    @property
    def transition(self) -> np.ndarray:
        f = np.eye(4)
        f[0, 2] = f[1, 3] = self.dt
        return f

    @property
    def process_cov(self) -> np.ndarray:
        dt, i = self.dt, np.eye(2)
        return self.accel_psd * np.block([[dt**3 / 3 * i, dt**2 / 2 * i], [dt**2 / 2 * i, dt * i]])

    @property
    def observation(self) -> np.ndarray:
        return np.eye(2, 4)

    def filter(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Filter ``[B, T_obs, 2]`` positions; returns the last state ``[B, 4]`` and its covariance ``[4, 4]``.

        Starts from the first two frames (position, finite-difference velocity). The covariance
        and gain do not depend on the data, so they are computed once for all windows.
        """
        dt, r = self.dt, self.position_std**2
        f, q, h = self.transition, self.process_cov, self.observation
        state = np.concatenate([positions[:, 1], (positions[:, 1] - positions[:, 0]) / dt], axis=1)
        i2 = np.eye(2)
        cov = np.block([[r * i2, r / dt * i2], [r / dt * i2, 2 * r / dt**2 * i2]])
        for t in range(2, positions.shape[1]):
            state = state @ f.T
            cov = f @ cov @ f.T + q
            innovation_cov = h @ cov @ h.T + r * i2
            gain = cov @ h.T @ np.linalg.inv(innovation_cov)
            state = state + (positions[:, t] - state @ h.T) @ gain.T
            cov = (np.eye(4) - gain @ h) @ cov
        return state, cov

    def forecast(self, positions: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean ``[B, steps, 2]`` and covariance ``[steps, 2, 2]`` of future positions."""
        state, cov = self.filter(positions)
        f, q, h = self.transition, self.process_cov, self.observation
        means, covs = [], []
        for _ in range(steps):
            state, cov = state @ f.T, f @ cov @ f.T + q
            means.append(state @ h.T)
            covs.append(h @ cov @ h.T)
        return np.stack(means, axis=1), np.stack(covs)


class KalmanPredictor(ParameterFilePredictor, SamplingPredictor, ExportablePredictor):
    """Constant-velocity Kalman filter on the ego; K samples drawn from its predictive distribution.

    Args:
        accel_psd: process noise, spectral density of the white acceleration (ft^2/s^3). The
            defaults (5, 0.01) are the train-split fit of `followme train --predictor kalman
            --horizon 3s` on its first grid; the finer grid now picks (5, 0.001), 0.01 ft better in test ADE.
        position_std: measurement noise std of observed positions (ft).
        frame_rate: frames per second of the observations (10 Hz for FollowMe).
    """

    name = "kalman"
    parameter_file = PARAMS_FILE
    parameter_kind = "Kalman"
    how_to_make = "train them with `followme train --predictor kalman`"
    sampler_name = "linear-gaussian"
    default_trainer = "kalman-noise"

    def __init__(self, accel_psd: float = 5.0, position_std: float = 0.01, frame_rate: float = 10.0) -> None:
        self.model = ConstantVelocityModel(1.0 / frame_rate, accel_psd, position_std)
        self.frame_rate = frame_rate

    def set_noise(self, accel_psd: float, position_std: float) -> None:
        self.model = ConstantVelocityModel(self.model.dt, accel_psd, position_std)

    def forecast(self, batch: Batch) -> LinearGaussianForecast:
        m = self.model
        state, cov = m.filter(batch.obs[:, :, 0])
        return LinearGaussianForecast(state, cov, m.transition, m.process_cov, m.observation)

    def noise_dims(self, pred_len: int) -> tuple[int, ...]:
        """Per-sample noise the linear-gaussian sampler draws: the initial state and each step's process noise."""
        return (pred_len + 1, 4)

    def export_module(self, obs_len: int, pred_len: int) -> Any:
        """A torch module ``(obs, noise) -> future`` equal to filtering then sampling (see followme_core.runtime).

        The filter's gain does not depend on the data, so the filtered state is a fixed linear map of
        the observed ego positions, and each sample a fixed linear map of the state and the noise.
        """
        from followme_plugins.predictors.kalman_export import LinearKalmanModule

        m = self.model
        basis = np.eye(obs_len * 2).reshape(obs_len * 2, obs_len, 2)
        state_from_obs = m.filter(basis)[0].T  # [4, T_obs*2]
        _, cov = m.filter(basis[:1])
        f, h = m.transition, m.observation
        powers = [np.linalg.matrix_power(f, p) for p in range(pred_len + 1)]
        init, process = cholesky(cov), cholesky(m.process_cov)
        mean_from_state = np.concatenate([h @ powers[t + 1] for t in range(pred_len)])  # [T*2, 4]
        from_noise = np.zeros((pred_len, 2, pred_len + 1, 4))
        for t in range(pred_len):
            from_noise[t, :, 0] = h @ powers[t + 1] @ init
            for j in range(1, t + 2):
                from_noise[t, :, j] = h @ powers[t + 1 - j] @ process
        return LinearKalmanModule(state_from_obs, mean_from_state, from_noise.reshape(pred_len * 2, -1), pred_len)

    def describe(self) -> dict:
        return {
            "name": self.name,
            "accel_psd": self.model.accel_psd,
            "position_std": self.model.position_std,
            "frame_rate": self.frame_rate,
        }

    @classmethod
    def from_parameters(cls, params: dict[str, Any]) -> KalmanPredictor:
        return cls(float(params["accel_psd"]), float(params["position_std"]), float(params["frame_rate"]))


@hookimpl
def register_predictors(register):
    register("kalman", KalmanPredictor, description="constant-velocity Kalman filter, samples from its predictive Gaussian")
