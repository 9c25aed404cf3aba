"""Drivable samples: a model's per-frame displacements made smooth in time, anchored to the last observed step.

An open-loop network predicts each future frame's displacement on its own, so its samples jitter
from frame to frame: the shipped STGCNN models' samples had a mean |dv/dt| of 17-59 ft/s^2 against
the true futures' 1.7 (``kinematic-realism``), and steps even went backwards. A car's speed changes
smoothly, so each sample's displacements are projected (least squares, per coordinate) onto

    d(t) = d_obs + sum_{k=1..n} c_k (t / T)^k,   t = 1..T,

a polynomial of degree ``n`` in time that starts from the last observed displacement ``d_obs``
(the velocity carries on from the observation, as a car's does). The projection is one fixed
``[T, T]`` matrix, linear in the samples, applied inside the model's forward pass (so the ONNX
export carries it) after the sample spread and any move across the lead's path. Degree 0 leaves the
samples as trained. ``followme calibrate`` chooses the degree on validation (``choose_smoothing``):
the lowest best-of-K ADE among the degrees whose samples' mean |dv/dt| is within ``KINEMATIC_LIMIT``
times the true futures' either way (neither jittering nor frozen).

Works on numpy arrays and torch tensors alike; feet.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any, TypeVar

import numpy as np

from followme_core.errors import OptionError
from followme_core.scoring.displacement import best_of_k_ade, best_of_k_fde
from followme_core.scoring.kinematics import mean_abs_accel

#: Degrees ``choose_smoothing`` tries by default: 0 (as trained) to 8.
SMOOTHING_GRID: tuple[int, ...] = tuple(range(9))
#: The highest degree a model may be given (beyond it the basis is no smoother than the frames).
MAX_DEGREE = 16
#: How far (a factor, either way) a model's samples' mean |dv/dt| may be from the true futures' for a degree to be chosen.
KINEMATIC_LIMIT = 1.5

Steps = TypeVar("Steps")


def check_smoothing(degree: float) -> int:
    """``degree`` as an int; OptionError unless it is a whole number from 0 to ``MAX_DEGREE``."""
    value = float(degree)
    if not (value.is_integer() and 0 <= value <= MAX_DEGREE):
        raise OptionError(f"smoothing: the degree must be a whole number from 0 to {MAX_DEGREE}, got {degree!r}")
    return int(value)


@lru_cache(maxsize=64)
def projection(frames: int, degree: int) -> np.ndarray:
    """The ``[frames, frames]`` float64 least-squares projection onto the polynomials ``(t / T)^k``, k = 1..degree, t = 1..T."""
    if not 1 <= degree < frames:
        raise OptionError(f"smoothing: degree {degree} needs more than {degree} predicted frames and at least 1, got {frames}")
    t = np.arange(1, frames + 1) / frames
    basis, _ = np.linalg.qr(np.stack([t**k for k in range(1, degree + 1)], axis=1))
    matrix = basis @ basis.T
    matrix.flags.writeable = False
    return matrix


def smooth_steps(steps: Steps, anchor: Any, degree: int, frames: int | None = None) -> Steps:
    """``steps [..., T, 2]`` (per-frame displacements, feet; numpy or torch) projected onto the polynomials of
    ``degree`` in time that start from ``anchor [..., 1, 2]`` (the last observed displacement, broadcast
    over the leading axes); degree 0 returns ``steps`` itself. ``frames`` is T where the caller knows it
    (a network its horizon, so a traced graph holds a constant), else read from ``steps``."""
    if degree == 0:
        return steps
    matrix: Any = projection(int(steps.shape[-2]) if frames is None else frames, degree)  # type: ignore[attr-defined]
    if hasattr(steps, "new_tensor"):  # torch: a constant of the graph, in the steps' dtype
        matrix = steps.new_tensor(matrix)  # type: ignore[attr-defined]
    else:
        matrix = matrix.astype(steps.dtype, copy=False)  # type: ignore[attr-defined]
    return anchor + matrix @ (steps - anchor)  # type: ignore[operator]


def smooth_positions(samples: np.ndarray, obs_ego: np.ndarray, degree: int) -> np.ndarray:
    """``samples [B, K, T, 2]`` (positions, feet) smoothed as a model with ``degree`` smooths them, given the ego's
    last two observed positions ``obs_ego [B, 2, 2]``: the projection acts on displacements, and commutes with
    the rotation into a model's frame, so smoothing the map-frame samples gives what the model would."""
    last = obs_ego[:, None, 1:2]  # [B, 1, 1, 2]
    anchor = (obs_ego[:, 1] - obs_ego[:, 0])[:, None, None]  # [B, 1, 1, 2]
    steps = np.diff(np.concatenate([np.broadcast_to(last, (*samples.shape[:2], 1, 2)), samples], axis=2), axis=2)
    return last + np.cumsum(smooth_steps(steps, anchor, degree), axis=2)


@dataclass(frozen=True)
class SmoothingChoice:
    """What ``choose_smoothing`` found: the degree, and per degree tried its best-of-K ADE and FDE (feet) and
    ``accel_ratio``, its samples' mean |dv/dt| over the true futures' (a ratio, whatever the frame rate)."""

    degree: int
    tried: list[dict[str, float]]

    def to_json(self) -> dict[str, Any]:
        return {
            "degree": self.degree,
            "chosen_by": f"lowest best-of-K ADE among the degrees whose samples' mean |dv/dt| is within {KINEMATIC_LIMIT:g} x the true futures' either way",
            "tried": self.tried,
        }


def choose_smoothing(
    samples: np.ndarray, truth: np.ndarray, obs_ego: np.ndarray, grid: tuple[int, ...] = SMOOTHING_GRID
) -> SmoothingChoice:
    """The degree of ``grid`` with the lowest best-of-K ADE of ``samples [B, K, T, 2]`` (unsmoothed, feet) against
    ``truth [B, T, 2]`` among those whose mean |dv/dt| is within ``KINEMATIC_LIMIT`` times the truth's either way, given
    the ego's last two observed positions ``obs_ego [B, 2, 2]``; where none is, the degree whose ratio is nearest 1.
    Ties in ADE go to the lower degree. The ratio of two accelerations at one frame rate does not depend on it."""
    degrees = sorted({check_smoothing(d) for d in grid})
    usable = [d for d in degrees if d < truth.shape[1]]
    if not usable:
        raise OptionError(
            f"smoothing: the grid of degrees to try is empty, or every degree needs more than the {truth.shape[1]} predicted frames"
        )
    true_accel = mean_abs_accel(truth[:, None], obs_ego, 1.0)
    tried = []
    for degree in usable:
        smoothed = smooth_positions(samples, obs_ego, degree)
        tried.append(
            {
                "degree": degree,
                "ade": float(best_of_k_ade(smoothed, truth).mean()),
                "fde": float(best_of_k_fde(smoothed, truth).mean()),
                "accel_ratio": mean_abs_accel(smoothed, obs_ego, 1.0) / true_accel if true_accel > 0 else float("inf"),
            }
        )
    drivable = [row for row in tried if 1 / KINEMATIC_LIMIT <= row["accel_ratio"] <= KINEMATIC_LIMIT]
    if drivable:
        best = min(drivable, key=lambda row: (row["ade"], row["degree"]))
    else:
        best = min(tried, key=lambda row: abs(np.log(row["accel_ratio"])) if row["accel_ratio"] > 0 else np.inf)
    return SmoothingChoice(int(best["degree"]), tried)
