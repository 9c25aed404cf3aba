"""Kinematics of trajectories: speed changes, jerk and direction reversals by finite differences, numpy only.

What the ``kinematic-realism`` metric reports and what ``followme calibrate`` holds a model's samples to
(``followme_core.smoothing``): whether sampled futures are trajectories a car can drive."""

from __future__ import annotations

import numpy as np

#: Steps shorter than this (ft) have no direction: a standing car's jitter is not a reversal.
STILL_STEP_FT = 0.01
#: The fewest predicted frames the central-difference jerk needs (frames 2 .. T - 3 of the speeds).
MIN_FRAMES = 5


def kinematics(
    trajectories: np.ndarray, previous: np.ndarray, frame_rate: float, still_step: float = STILL_STEP_FT
) -> dict[str, np.ndarray]:
    """Per-step kinematics of ``trajectories [..., T, 2]`` (the predicted frames 1..T) continuing from
    ``previous [..., 2, 2]`` (the last two observed positions, broadcast over the leading axes), at
    ``frame_rate`` Hz; lengths in their unit.

    The speed along the path is each step's length per frame, the first predicted step's from the last
    observed position (the move from the observation into the prediction is where an open-loop model may
    jump). Returns:

    - ``accel [..., T - 2]``: |dv/dt| at frames 1..T-2 (between steps), by central differences of the
      step speeds (v[t+1] - v[t-1]) / 2 dt: the issue's (and the Done-when target's) definition;
    - ``accel_forward [..., T - 1]``: |dv/dt| by forward differences, (v[t+1] - v[t]) / dt: larger where
      frames jitter, since it smooths nothing;
    - ``jerk [..., T - 4]``: |d(dv/dt)/dt| by central differences of the signed central ``accel``;
    - ``reversal [..., T]``: True where a step (the first from the last observed position, compared with the
      last observed step) points more than 90 degrees away from the step before it, both at least
      ``still_step`` long.
    """
    previous = np.broadcast_to(previous, (*trajectories.shape[:-2], 2, 2))
    path = np.concatenate([previous, trajectories], axis=-2)  # [..., T + 2, 2]: frames -1, 0, 1..T
    steps = np.diff(path, axis=-2)  # [..., T + 1, 2]: into frames 0..T
    step_length = np.linalg.norm(steps, axis=-1)
    speed = step_length[..., 1:] * frame_rate  # [..., T]: the predicted steps
    signed_accel = (speed[..., 2:] - speed[..., :-2]) * frame_rate / 2  # [..., T - 2]
    moving = (step_length[..., 1:] >= still_step) & (step_length[..., :-1] >= still_step)
    return {
        "accel": np.abs(signed_accel),
        "accel_forward": np.abs(np.diff(speed, axis=-1)) * frame_rate,
        "jerk": np.abs(signed_accel[..., 2:] - signed_accel[..., :-2]) * frame_rate / 2,
        "reversal": moving & ((steps[..., 1:, :] * steps[..., :-1, :]).sum(-1) < 0),
    }


def mean_abs_accel(trajectories: np.ndarray, obs_ego: np.ndarray, frame_rate: float) -> float:
    """The mean |dv/dt| (central differences, units of ``trajectories`` per s^2) of ``trajectories [B, K, T, 2]``
    continuing from the ego's last two observed positions ``obs_ego [B, 2, 2]``, over windows, samples and frames."""
    return float(kinematics(trajectories, obs_ego[:, None], frame_rate)["accel"].mean())
