"""Constant velocity: the ego's last observed velocity held over the horizon; deterministic."""

from __future__ import annotations

import numpy as np

from followme_core import Batch, Predictor, hookimpl


class ConstantVelocityPredictor(Predictor):
    """Extrapolates the ego's last observed per-frame displacement; all K samples are equal.

    Args:
        velocity_frames: the velocity is the mean displacement over the last this many frames.
    """

    name = "constant-velocity"

    def __init__(self, velocity_frames: int = 1) -> None:
        self.velocity_frames = velocity_frames

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        ego = batch.obs[:, :, 0]  # [B, T_obs, 2]
        frames = min(self.velocity_frames, batch.obs_len - 1)
        step = (ego[:, -1] - ego[:, -1 - frames]) / frames if frames > 0 else np.zeros_like(ego[:, -1])
        ahead = np.arange(1, batch.pred_len + 1)[None, :, None]
        future = ego[:, -1, None] + ahead * step[:, None]  # [B, T_pred, 2]
        return np.repeat(future[:, None], num_samples, axis=1)

    def describe(self) -> dict:
        return {"name": self.name, "velocity_frames": self.velocity_frames}


@hookimpl
def register_predictors(register):
    register(
        "constant-velocity", ConstantVelocityPredictor, aliases=("cv",), description="the ego's last observed velocity held (deterministic)"
    )
