"""Sample spread: widening a model's K samples about their mean, by a factor chosen on validation.

IMLE trains each window's closest sample only, so its samples come out tighter than the errors
they make: widening the shipped ``stgcnn`` / ``stgcnn-plan`` samples by the factors chosen on
FollowMe validation (1.15-1.55) lowers their test best-of-20 ADE by 3-6% and KDE NLL by 11-22%
(README, "Sample spread"). The factor is a property
of a trained model, stored with it and applied inside its forward pass (so the ONNX export
carries it), chosen by ``choose_spread`` on the validation split. A model that reads the lead's
plan (``stgcnn-plan``) is then calibrated across the lead's path (``across_correction``, applied
in its forward pass like the spread): its samples' mean offset from the line route-follow keeps
(``stgcnn_variants/plan.py``; moved by the model's lateral head where it has one) is pulled ``route_snap`` of the way onto it, and their spread across
it scaled by ``lateral_scale``, the pair chosen at that spread by ``choose_across``: lowest ADE
among the pairs that do not raise the KDE NLL.

Works on numpy arrays and torch tensors alike (``widen`` and ``across_correction`` use only what both share).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from followme_core.errors import OptionError
from followme_core.scoring.displacement import best_of_k_ade, best_of_k_fde
from followme_core.smoothing import SmoothingChoice, choose_smoothing

if TYPE_CHECKING:
    from followme_core.interfaces import Predictor
    from followme_core.scene import Batch

#: Factors ``choose_spread`` tries by default: 1 (the model as trained) to 3 in steps of 0.05.
SPREAD_GRID: tuple[float, ...] = tuple(round(1.0 + 0.05 * i, 2) for i in range(41))
#: Route snaps and lateral scales ``calibrate`` tries (every pair), after the spread, for a model that
#: reads the lead's plan: 0 (as trained) to 1 in steps of 0.1, and 0.5 to 2 in steps of 0.1.
ROUTE_SNAP_GRID: tuple[float, ...] = tuple(round(0.1 * i, 1) for i in range(11))
LATERAL_SCALE_GRID: tuple[float, ...] = tuple(round(0.5 + 0.1 * i, 1) for i in range(16))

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


def check_lateral_scale(scale: float) -> float:
    """``scale`` as a float; OptionError unless it is finite and positive."""
    value = float(scale)
    if not np.isfinite(value) or value <= 0:
        raise OptionError(f"lateral scale: must be a finite number above 0, got {scale!r}")
    return value


def across_correction(
    samples: Samples, line: Any, normal: Any, snap: float, lateral_scale: float, axis: int = 1
) -> tuple[Samples, Samples]:
    """The x and y parts (``[B, K, T, 1]`` each, feet) of what to add to ``samples [B, K, T, 2]`` (positions;
    numpy or torch) so that their offsets across a line, through points ``line`` with unit normals
    ``normal`` (both ``[B, 1, T, 2]``, broadcast over the K samples on ``axis``), change: their mean
    over the samples moves ``snap`` of the way onto the line (0: stays, 1: on it), and each sample's
    offset from that mean is scaled by ``lateral_scale``. Nothing moves along the line.

    Worked one coordinate at a time on ``[B, K, T]`` parts (``axis`` counted from the front), so that
    nothing broadcasts along a last axis of 1 or 2: ONNX Runtime does that element by element (at 100
    candidate plans, two such products took 4.7 ms of a 29 ms graph, and a product by a number 4.3 ms)."""
    normal_x, normal_y = normal[..., 0], normal[..., 1]  # type: ignore[index]
    offset: Any = (samples[..., 0] - line[..., 0]) * normal_x + (samples[..., 1] - line[..., 1]) * normal_y  # type: ignore[index]
    mean = offset.mean(axis=axis, keepdims=True)
    move = -snap * mean if lateral_scale == 1.0 else (lateral_scale - 1.0) * (offset - mean) - snap * mean
    return (move * normal_x)[..., None], (move * normal_y)[..., None]


def _scores(samples: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    return {"ade": float(best_of_k_ade(samples, truth).mean()), "fde": float(best_of_k_fde(samples, truth).mean())}


def mean_kde_nll(samples: np.ndarray, truth: np.ndarray) -> float:
    """The registered ``kde-nll`` metric's value (nats) for ``samples [B, K, T, 2]`` against ``truth [B, T, 2]``."""
    from followme_core.plugin_system.manager import get_plugin_manager

    metric = get_plugin_manager().create("metric", "kde-nll")
    metric.update(samples, truth)
    value = metric.compute()
    return float(value["value"] if isinstance(value, dict) else value)


@dataclass(frozen=True)
class SpreadChoice:
    """What ``choose_spread`` found: the factor with the lowest best-of-K ADE and, per factor
    tried, that ADE and FDE (feet) on the windows it was chosen on."""

    spread: float
    tried: list[dict[str, float]]

    def to_json(self) -> dict[str, Any]:
        return {"spread": self.spread, "chosen_by": "lowest best-of-K ADE", "tried": self.tried}


@dataclass(frozen=True)
class AcrossChoice:
    """What ``choose_across`` found: the route snap and lateral scale it set and, per pair tried,
    the best-of-K ADE and FDE (feet), with the KDE NLL (nats) of the pairs it checked."""

    route_snap: float
    lateral_scale: float
    baseline_kde_nll: float
    tried: list[dict[str, float]]

    def to_json(self) -> dict[str, Any]:
        return {
            "route_snap": self.route_snap,
            "lateral_scale": self.lateral_scale,
            "chosen_by": "lowest best-of-K ADE among the pairs whose KDE NLL is no higher than with neither (route snap 0, lateral scale 1)",
            "kde_nll_with_neither": self.baseline_kde_nll,
            "tried": self.tried,
        }


@dataclass(frozen=True)
class Calibration:
    """What ``calibrate`` set: the sample spread, for a model that reads the lead's plan the route snap and
    lateral scale, and for a model that smooths its samples the degree (``followme_core.smoothing``)."""

    spread: SpreadChoice
    across: AcrossChoice | None = None
    smoothing: SmoothingChoice | None = None

    def to_json(self) -> dict[str, Any]:
        record = self.spread.to_json()
        if self.across is not None:
            record["across_path"] = self.across.to_json()
        if self.smoothing is not None:
            record["smoothing"] = self.smoothing.to_json()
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


def checked_pairs(snaps: Sequence[float], scales: Sequence[float]) -> list[tuple[float, float]]:
    """Every (route snap, lateral scale) of ``snaps`` x ``scales``, each checked, and (0, 1), neither, which
    ``choose_across`` measures against; OptionError when there are none."""
    pairs = [(check_route_snap(a), check_lateral_scale(b)) for a in sorted(set(snaps)) for b in sorted(set(scales))]
    if not pairs:
        raise OptionError("route snap / lateral scale: the grid of pairs to try is empty")
    return pairs if (0.0, 1.0) in pairs else [*pairs, (0.0, 1.0)]


def choose_across(
    samples: np.ndarray,
    truth: np.ndarray,
    line: np.ndarray,
    normal: np.ndarray,
    snaps: Sequence[float] = ROUTE_SNAP_GRID,
    scales: Sequence[float] = LATERAL_SCALE_GRID,
    likelihood: Callable[[np.ndarray, np.ndarray], float] = mean_kde_nll,
) -> AcrossChoice:
    """The route snap of ``snaps`` and lateral scale of ``scales`` (``across_correction`` about the line
    ``line``/``normal [B, 1, T, 2]``) with the lowest best-of-K ADE of ``samples [B, K, T, 2]`` against
    ``truth [B, T, 2]`` (feet) among the pairs whose KDE NLL (``likelihood``) is no higher than with neither: a tighter
    spread across the path always helps the one sample best-of-K scores, and would otherwise be
    bought with samples less likely than before. Pairs are checked for KDE NLL in order of ADE until
    one passes (ties in ADE go to the pair nearest (0, 1)); (0, 1) itself always passes."""
    pairs = checked_pairs(snaps, scales)

    def corrected(snap: float, scale: float) -> np.ndarray:
        return samples + np.concatenate(across_correction(samples, line, normal, snap, scale), axis=-1)

    tried = [{"route_snap": a, "lateral_scale": b, **_scores(corrected(a, b), truth)} for a, b in pairs]
    baseline = likelihood(samples, truth)
    for row in sorted(tried, key=lambda r: (r["ade"], r["route_snap"] + abs(r["lateral_scale"] - 1.0))):
        row["kde_nll"] = (
            baseline
            if (row["route_snap"], row["lateral_scale"]) == (0.0, 1.0)
            else likelihood(corrected(row["route_snap"], row["lateral_scale"]), truth)
        )
        if row["kde_nll"] <= baseline:
            return AcrossChoice(row["route_snap"], row["lateral_scale"], baseline, tried)
    raise AssertionError("unreachable: the pair (0, 1) has the baseline KDE NLL")


def calibrate(
    predictor: Predictor,
    windows: Batch,
    num_samples: int = 20,
    seed: int = 0,
    grid: Sequence[float] = SPREAD_GRID,
    batch_size: int = 512,
    route_snap_grid: Sequence[float] = ROUTE_SNAP_GRID,
    lateral_scale_grid: Sequence[float] = LATERAL_SCALE_GRID,
) -> Calibration:
    """Set the ``sample_spread`` of ``predictor`` (a model that has one) to the factor ``choose_spread``
    picks for its ``num_samples`` samples of ``windows`` (validation windows, with futures); then, for a
    model that reads the lead's plan (it has ``route_snap``, ``lateral_scale`` and ``samples_and_route_lines``),
    the pair ``choose_across`` picks at that spread; last, for a model that smooths its samples (it has
    ``smoothing``), the degree ``followme_core.smoothing.choose_smoothing`` picks for the samples as set so far.
    Returns what it set."""
    from followme_core.scoring.evaluation import predict_checked

    if not hasattr(predictor, "sample_spread"):
        raise OptionError(f"predictor {predictor.name!r} has no sample spread to calibrate (only models that widen their samples do)")
    if windows.future is None:
        raise OptionError("sample spread: the windows it is chosen on need the ego's future")
    grid = checked_grid(grid)
    across = hasattr(predictor, "route_snap")
    if across:
        checked_pairs(route_snap_grid, lateral_scale_grid)  # refused before any prediction runs
    smooths = hasattr(predictor, "smoothing")

    def predicted() -> np.ndarray:
        return np.concatenate([predict_checked(predictor, part, num_samples, seed) for part in windows.batches(batch_size)])

    predictor.sample_spread = 1.0
    if across:
        predictor.route_snap, predictor.lateral_scale = 0.0, 1.0
    if smooths:
        predictor.smoothing = 0
    choice = choose_spread(predicted(), windows.future, grid)
    predictor.sample_spread = choice.spread
    pair = None
    if across:
        parts = [predictor.samples_and_route_lines(part, num_samples, seed) for part in windows.batches(batch_size)]  # type: ignore[attr-defined]
        plain, line, normal = (np.concatenate([part[i] for part in parts]) for i in range(3))
        pair = choose_across(plain, windows.future, line[:, None], normal[:, None], route_snap_grid, lateral_scale_grid)
        predictor.route_snap, predictor.lateral_scale = pair.route_snap, pair.lateral_scale
    smoothing = None
    if smooths:
        smoothing = choose_smoothing(predicted(), windows.future, windows.obs[:, -2:, 0])
        predictor.smoothing = smoothing.degree
    return Calibration(choice, pair, smoothing)
