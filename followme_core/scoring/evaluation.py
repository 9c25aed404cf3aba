"""Evaluating a predictor on a set of windows: the core of ``followme eval``."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from followme_core.errors import FollowMeError, ShapeError, ValueCheckError
from followme_core.interfaces import Metric, Predictor
from followme_core.scene import Batch
from followme_core.validation import check_shape


@dataclass
class EvalResult:
    """Scores (float, or named floats per metric), the window count and optionally the samples.

    ``samples`` is ``[B, K, T_pred, 2]`` absolute positions in feet when kept.
    """

    metrics: dict[str, float | dict[str, float]]
    n_windows: int
    samples: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def predict_checked(predictor: Predictor, batch: Batch, num_samples: int, seed: int) -> np.ndarray:
    """Run ``predictor`` and check that it returned finite ``[B, K, T_pred, 2]``."""
    samples = np.asarray(predictor.predict(batch, num_samples=num_samples, seed=seed))
    try:
        check_shape(f"{predictor.name} output", samples, (len(batch), num_samples, batch.pred_len, 2))
    except ShapeError as exc:
        raise FollowMeError(f"predictor {predictor.name!r} broke its contract: {exc}") from None
    if not np.isfinite(samples).all():
        raise ValueCheckError(f"predictor {predictor.name!r} returned NaN or inf samples")
    return samples


def evaluate(
    predictor: Predictor,
    windows: Batch,
    metrics: Mapping[str, Metric],
    num_samples: int = 20,
    seed: int = 0,
    batch_size: int = 512,
    keep_samples: bool = False,
    progress: Callable[[int], None] | None = None,
) -> EvalResult:
    """Score ``predictor`` on ``windows`` (which must carry futures) with every metric.

    ``progress`` is called with the number of windows finished after each batch.
    """
    if windows.future is None:
        raise FollowMeError("windows: the ego's future is needed for evaluation")
    if num_samples < 1:
        raise FollowMeError(f"samples: must be at least 1, got {num_samples}")
    for metric in metrics.values():
        metric.reset()
    kept = []
    for batch in windows.batches(batch_size):
        samples = predict_checked(predictor, batch, num_samples, seed)
        for metric in metrics.values():
            metric(samples, batch.future)
        if keep_samples:
            kept.append(samples)
        if progress is not None:
            progress(len(batch))
    scores = {}
    for name, metric in metrics.items():
        value = metric.compute()
        scores[name] = float(value) if not isinstance(value, Mapping) else {k: float(v) for k, v in value.items()}
    return EvalResult(scores, len(windows), np.concatenate(kept) if kept else None)
