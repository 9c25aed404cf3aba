"""Sample spread: widening a model's K samples about their mean, by a factor chosen on validation.

IMLE trains each window's closest sample only, so its samples come out tighter than the errors
they make: widening the shipped ``stgcnn`` / ``stgcnn-plan`` samples by the factors chosen on
FollowMe validation (1.15-1.55) lowers their test best-of-20 ADE by 3-6% and KDE NLL by 11-22%
(README, "Sample spread"). The factor is a property
of a trained model, stored with it and applied inside its forward pass (so the ONNX export
carries it), chosen by ``choose_spread`` on the validation split. A model that reads the lead's
plan (``stgcnn-plan``) also has a route snap, the fraction by which its samples' offset across the
lead's path is pulled towards the line route-follow drives (``stgcnn_variants/plan.py``), chosen
after the spread, at that spread, by the same rule.

Works on numpy arrays and torch tensors alike (``widen`` uses only what both share).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from followme_core.errors import OptionError
from followme_core.scoring.displacement import best_of_k_ade, best_of_k_fde

if TYPE_CHECKING:
    from followme_core.interfaces import Predictor
    from followme_core.scene import Batch

#: Factors ``choose_spread`` tries by default: 1 (the model as trained) to 3 in steps of 0.05.
SPREAD_GRID: tuple[float, ...] = tuple(round(1.0 + 0.05 * i, 2) for i in range(41))
#: Route snaps ``calibrate`` tries, after the spread, for a model that has one: 0 (as trained) to 1 in steps of 0.05.
ROUTE_SNAP_GRID: tuple[float, ...] = tuple(round(0.05 * i, 2) for i in range(21))

Samples = TypeVar("Samples")


def widen(samples: Samples, spread: float, axis: int = 1) -> Samples:
    """``samples [B, K, T, 2]`` (positions or per-step displacements; numpy or torch; the K samples
    along ``axis``) moved away from their mean over the K samples by the factor ``spread`` (1:
    unchanged, the same object). Affine in the samples, so widening displacements widens the
    positions they sum to."""
    if spread == 1.0:
        return samples
    centre: Any = samples.mean(axis=axis, keepdims=True)  # type: ignore[attr-defined]
    return centre + spread * (samples - centre)  # type: ignore[operator]


def check_spread(spread: float) -> float:
    """``spread`` as a float; OptionError unless it is finite and positive."""
    value = float(spread)
    if not np.isfinite(value) or value <= 0:
        raise OptionError(f"sample spread: must be a finite number above 0, got {spread!r}")
    return value


def checked_grid(grid: Sequence[float]) -> list[float]:
    """The distinct factors of ``grid``, each checked by ``check_spread``; OptionError when there are none."""
    factors = sorted({check_spread(s) for s in grid})
    if not factors:
        raise OptionError("sample spread: the grid of factors to try is empty")
    return factors


def check_route_snap(snap: float) -> float:
    """``snap`` as a float; OptionError unless it is between 0 and 1."""
    value = float(snap)
    if not 0.0 <= value <= 1.0:
        raise OptionError(f"route snap: must be a number from 0 to 1, got {snap!r}")
    return value


def _scores(samples: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    return {"ade": float(best_of_k_ade(samples, truth).mean()), "fde": float(best_of_k_fde(samples, truth).mean())}


@dataclass(frozen=True)
class SpreadChoice:
    """What ``choose_spread`` found: the factor with the lowest best-of-K ADE and, per factor
    tried, that ADE and FDE (feet) on the windows it was chosen on."""

    spread: float
    tried: list[dict[str, float]]

    def to_json(self) -> dict[str, Any]:
        return {"spread": self.spread, "chosen_by": "lowest best-of-K ADE", "tried": self.tried}


@dataclass(frozen=True)
class Calibration:
    """What ``calibrate`` set: the sample spread and, for a model that has one, the route snap with, per
    snap tried (at the chosen spread), the best-of-K ADE and FDE (feet)."""

    spread: SpreadChoice
    route_snap: float | None = None
    route_snap_tried: list[dict[str, float]] | None = None

    def to_json(self) -> dict[str, Any]:
        record = self.spread.to_json()
        if self.route_snap is not None:
            record["route_snap"] = {
                "snap": self.route_snap,
                "chosen_by": "lowest best-of-K ADE at the chosen spread",
                "tried": self.route_snap_tried,
            }
        return record


def choose_spread(samples: np.ndarray, truth: np.ndarray, grid: Sequence[float] = SPREAD_GRID) -> SpreadChoice:
    """The factor of ``grid`` whose widened ``samples [B, K, T, 2]`` have the lowest mean
    best-of-K ADE against ``truth [B, T, 2]`` (feet); ties go to the factor nearest 1."""
    factors = checked_grid(grid)
    if samples.shape[1] < 2:
        raise OptionError(f"sample spread: needs at least 2 samples per window to widen, got {samples.shape[1]}")
    tried = [{"spread": spread, **_scores(widen(samples, spread), truth)} for spread in sorted(factors, key=lambda s: (abs(s - 1.0), s))]
    best = min(tried, key=lambda row: row["ade"])
    return SpreadChoice(best["spread"], sorted(tried, key=lambda row: row["spread"]))


def calibrate(
    predictor: Predictor,
    windows: Batch,
    num_samples: int = 20,
    seed: int = 0,
    grid: Sequence[float] = SPREAD_GRID,
    batch_size: int = 512,
    route_snap_grid: Sequence[float] = ROUTE_SNAP_GRID,
) -> Calibration:
    """Set the ``sample_spread`` of ``predictor`` (a model that has one) to the factor ``choose_spread``
    picks for its ``num_samples`` samples of ``windows`` (validation windows, with futures); then, for a
    model with a ``route_snap`` (``stgcnn-plan``), that of ``route_snap_grid`` with the lowest best-of-K
    ADE at that spread (ties to the smallest). Returns what it set."""
    from followme_core.scoring.evaluation import predict_checked

    if not hasattr(predictor, "sample_spread"):
        raise OptionError(f"predictor {predictor.name!r} has no sample spread to calibrate (only models that widen their samples do)")
    if windows.future is None:
        raise OptionError("sample spread: the windows it is chosen on need the ego's future")
    grid = checked_grid(grid)
    snaps = sorted({check_route_snap(snap) for snap in route_snap_grid})
    if hasattr(predictor, "route_snap") and not snaps:
        raise OptionError("route snap: the grid of snaps to try is empty")

    def samples() -> np.ndarray:
        return np.concatenate([predict_checked(predictor, part, num_samples, seed) for part in windows.batches(batch_size)])

    predictor.sample_spread = 1.0
    if hasattr(predictor, "route_snap"):
        predictor.route_snap = 0.0
    choice = choose_spread(samples(), windows.future, grid)
    predictor.sample_spread = choice.spread
    if not hasattr(predictor, "route_snap"):
        return Calibration(choice)
    tried = []
    for snap in snaps:
        predictor.route_snap = snap
        tried.append({"snap": snap, **_scores(samples(), windows.future)})
    best = min(tried, key=lambda row: row["ade"])
    predictor.route_snap = best["snap"]
    return Calibration(choice, best["snap"], tried)
