"""The numbers behind ``followme analyze``: errors per group of windows (the labels a data set
attaches as ``Batch.metadata``, e.g. FollowMe's manoeuvre, traffic and lead speed), split into
longitudinal and lateral components, and the fusion block's weights, sizes and ablation.
numpy only; feet throughout."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from followme_core.interfaces import AnalysablePredictor
from followme_core.scene import Batch
from followme_core.scoring.displacement import best_of_k_ade, best_of_k_fde, best_sample

#: A lead heading change beyond this many degrees over a window is a turn.
TURN_DEGREES = 30.0


def heading_change_degrees(track: np.ndarray) -> float:
    """Signed change (left positive) between the first and last moving direction of ``track [T, 2]``."""
    steps = np.diff(track, axis=0)
    moving = steps[np.linalg.norm(steps, axis=-1) > 0.05]
    if len(moving) < 2:
        return 0.0
    first, last = moving[0], moving[-1]
    return float(np.degrees(np.arctan2(first[0] * last[1] - first[1] * last[0], first @ last)))


def lead_manoeuvres(batch: Batch) -> np.ndarray:
    """``[B]`` "left turn", "right turn" or "straight" from the lead's (row 1) heading change over each
    window's observed and predicted frames (``batch.lead_future``): a label data sets attach as metadata."""
    lead = np.concatenate([batch.obs[:, :, 1], batch.lead_future], axis=1)  # [B, T_obs + T_pred, 2]
    change = np.array([heading_change_degrees(track) for track in lead])
    return np.where(change > TURN_DEGREES, "left turn", np.where(change < -TURN_DEGREES, "right turn", "straight"))


def along_across(error: np.ndarray, truth: np.ndarray, last_observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split ``error [B, T, 2]`` into components along and across the true heading at each step.

    The heading at step t is the direction from the true position before it (the last observed
    position for t = 0) to the true position at t. Returns two ``[B, T]`` arrays, feet.
    """
    previous = np.concatenate([last_observed[:, None], truth[:, :-1]], axis=1)
    direction = truth - previous
    norm = np.linalg.norm(direction, axis=-1, keepdims=True)
    direction = np.where(norm > 1e-6, direction / np.maximum(norm, 1e-6), np.array([1.0, 0.0]))
    along = (error * direction).sum(-1)
    across = error[..., 1] * direction[..., 0] - error[..., 0] * direction[..., 1]
    return along, across


@dataclass(frozen=True)
class GroupErrors:
    """Mean errors of one group of windows, feet."""

    n_windows: int
    ade: float
    fde: float
    longitudinal: float
    lateral: float


def error_breakdown(samples: np.ndarray, batch: Batch, groups: Mapping[str, np.ndarray] | None = None) -> dict[str, dict[str, GroupErrors]]:
    """Best-of-K ADE/FDE and the best sample's mean absolute longitudinal and lateral error,
    for all windows and per value of each grouping (``groups``: name -> ``[B]`` labels; default ``batch.metadata``)."""
    groups = batch.metadata if groups is None else groups
    truth = batch.future
    ade, fde = best_of_k_ade(samples, truth), best_of_k_fde(samples, truth)
    along, across = along_across(best_sample(samples, truth) - truth, truth, batch.last_ego_position)
    longitudinal, lateral = np.abs(along).mean(-1), np.abs(across).mean(-1)

    def summary(rows: np.ndarray) -> GroupErrors:
        return GroupErrors(
            int(rows.sum()), float(ade[rows].mean()), float(fde[rows].mean()), float(longitudinal[rows].mean()), float(lateral[rows].mean())
        )

    result = {"all": {"all": summary(np.ones(len(batch), bool))}}
    for name, labels in groups.items():
        result[name] = {str(value): summary(labels == value) for value in sorted(set(labels.tolist()))}
    return result


def fusion_summary(breakdown: Mapping[str, np.ndarray], frame_rate: float, bins: int = 20) -> dict[str, object]:
    """JSON-ready numbers behind the fusion figure from a predictor's ``fusion_breakdown``:
    weight histograms (fractions) of the lead and the other vehicles, their means and medians,
    and the mean norms per predicted frame."""
    weights = breakdown["weights"]
    groups = {"lead": weights[:, 1], "others": weights[:, 2:].ravel()}
    groups = {name: values[np.isfinite(values)] for name, values in groups.items()}
    edges = np.linspace(0.0, 1.0, bins + 1)
    steps = breakdown["own"].shape[1]
    return {
        "histogram_edges": edges.tolist(),
        "histogram": {name: (np.histogram(v, edges)[0] / max(len(v), 1)).tolist() for name, v in groups.items()},
        "count": {name: int(len(v)) for name, v in groups.items()},
        "mean_weight": {name: float(v.mean()) if len(v) else None for name, v in groups.items()},
        "median_weight": {name: float(np.median(v)) if len(v) else None for name, v in groups.items()},
        "seconds": (np.arange(1, steps + 1) / frame_rate).tolist(),
        "mean_norm": {name: breakdown[name].mean(0).tolist() for name in ("own", "fusion", "lead", "others")},
        "fusion_to_own_ratio": float(breakdown["fusion"].mean() / max(breakdown["own"].mean(), 1e-12)),
    }


#: The fusion ablation: whose contributions the fusion block adds, by class (1 lead, 2 other).
FUSION_ABLATIONS: dict[str, tuple[int, ...]] = {"all": (1, 2), "lead only": (1,), "others only": (2,), "none": ()}


def fusion_ablation(
    predictor: AnalysablePredictor, batch: Batch, num_samples: int = 20, seed: int = 0, batch_size: int = 256
) -> dict[str, dict[str, float]]:
    """Best-of-K ADE and FDE (feet) of ``predictor`` over ``batch`` when its fusion block adds the
    contributions of only some vehicles (``FUSION_ABLATIONS``), the trained weights unchanged.

    ``predictor`` has ``predict_with_contributors(batch, contributors [B, N] bool, num_samples, seed)``
    (stgcnn); the same seed gives every variant the same noise.
    """
    result = {}
    for name, classes in FUSION_ABLATIONS.items():
        ade, fde = [], []
        for part in batch.batches(batch_size):
            samples = predictor.predict_with_contributors(part, np.isin(part.classes, classes) & part.mask, num_samples, seed)
            ade.append(best_of_k_ade(samples, part.future))
            fde.append(best_of_k_fde(samples, part.future))
        result[name] = {"ade": float(np.concatenate(ade).mean()), "fde": float(np.concatenate(fde).mean())}
    return result
