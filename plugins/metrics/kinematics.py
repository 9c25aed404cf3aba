"""Kinematic realism: whether sampled futures are trajectories a car can drive. Best-of-K ADE cannot see a
sample whose frames jitter back and forth around a good mean path; every measure taken along a sample
(speed, time gap, lane exits) and every closed-loop rollout inherits it. Numpy only."""

from __future__ import annotations

import numpy as np

from followme_core import Metric, MetricContext, ShapeError, check_samples, hookimpl
from followme_core.scoring.kinematics import MIN_FRAMES, STILL_STEP_FT, kinematics
from followme_core.validation import check_shape

from .following import feet_in_unit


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
