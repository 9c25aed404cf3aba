"""Kinematic realism: whether sampled futures are trajectories a car can drive. Best-of-K ADE cannot see a
sample whose frames jitter back and forth around a good mean path; every measure taken along a sample
(speed, time gap, lane exits) and every closed-loop rollout inherits it. Numpy only."""

from __future__ import annotations

import numpy as np

from followme_core import Metric, MetricContext, ShapeError, check_samples, hookimpl
from followme_core.validation import check_shape

from .following import feet_in_unit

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


def kinematic_realism(
    samples: np.ndarray, truth: np.ndarray, obs: np.ndarray, frame_rate: float, length_unit: str = "ft"
) -> dict[str, dict[str, np.ndarray]]:
    """``kinematics`` of ``samples [B, K, T, 2]`` and of ``truth [B, T, 2]``, each continuing from the ego's last two
    observed positions in ``obs [B, T_obs, N, 2]`` (row 0 the ego), lengths converted to feet:
    ``{"samples": {name: [B, K, ...]}, "truth": {name: [B, ...]}}``."""
    check_samples(samples, truth)
    check_shape("obs", obs, (len(truth), None, None, 2))
    if obs.shape[1] < 2:
        raise ShapeError(f"obs: kinematic realism needs the last two observed frames, got {obs.shape[1]}")
    if truth.shape[1] < MIN_FRAMES:
        raise ShapeError(f"truth: kinematic realism needs at least {MIN_FRAMES} predicted frames, got {truth.shape[1]}")
    feet = 1.0 / feet_in_unit(1.0, length_unit)
    previous = obs[:, -2:, 0]  # [B, 2, 2]
    still = feet_in_unit(STILL_STEP_FT, length_unit)
    scored = {
        "samples": kinematics(samples, previous[:, None], frame_rate, still),
        "truth": kinematics(truth, previous, frame_rate, still),
    }
    for values in scored.values():
        for name in ("accel", "accel_forward", "jerk"):
            values[name] = values[name] * feet
    return scored


class KinematicRealism(Metric):
    """Mean |dv/dt| (ft/s^2) of the samples' speed by central differences, beside the true futures', with the
    forward-difference |dv/dt|, the mean |jerk| (ft/s^3) and the fraction of steps that reverse direction.

    ``compute()`` returns ``value`` and ``accel_ft_s2`` (the samples' mean |dv/dt|, over windows, samples and
    frames), ``true_accel_ft_s2`` (the true futures'), ``accel_ratio`` (their ratio: 1 for samples as smooth
    as real driving), ``accel_forward_ft_s2`` / ``true_accel_forward_ft_s2``, ``jerk_ft_s3`` / ``true_jerk_ft_s3``
    and ``reversal_fraction`` / ``true_reversal_fraction``. Lengths in feet whatever the data's unit. Closer to
    the truth is better; ``value`` itself is not a lower-is-better score (a frozen sample has zero).
    """

    name = "kinematic-realism"
    unit = "ft/s^2"
    lower_is_better = False
    context_fields = ("obs", "frame_rate", "length_unit")
    #: compute() key -> (source, kinematics name).
    KEYS = {
        "accel_ft_s2": ("samples", "accel"),
        "true_accel_ft_s2": ("truth", "accel"),
        "accel_forward_ft_s2": ("samples", "accel_forward"),
        "true_accel_forward_ft_s2": ("truth", "accel_forward"),
        "jerk_ft_s3": ("samples", "jerk"),
        "true_jerk_ft_s3": ("truth", "jerk"),
        "reversal_fraction": ("samples", "reversal"),
        "true_reversal_fraction": ("truth", "reversal"),
    }

    def __init__(self) -> None:
        super().__init__()
        self.add_state("totals", dict.fromkeys(self.KEYS, 0.0))
        self.add_state("counts", dict.fromkeys(self.KEYS, 0))

    def update(self, samples: np.ndarray, truth: np.ndarray, context: MetricContext) -> None:
        scored = kinematic_realism(samples, truth, context.obs, float(context.frame_rate), context.length_unit)
        for key, (source, name) in self.KEYS.items():
            values = scored[source][name]
            self.totals[key] += float(values.sum())
            self.counts[key] += values.size

    def compute(self) -> dict[str, float]:
        result = {key: self.totals[key] / self.counts[key] if self.counts[key] else float("nan") for key in self.KEYS}
        truth = result["true_accel_ft_s2"]
        result["accel_ratio"] = result["accel_ft_s2"] / truth if truth > 0 else float("nan")
        return {"value": result["accel_ft_s2"], **result}


@hookimpl
def register_metrics(register):
    register(
        "kinematic-realism",
        KinematicRealism,
        description="samples' mean |dv/dt| (central differences), jerk and direction reversals beside the true futures' (ft/s^2)",
    )
