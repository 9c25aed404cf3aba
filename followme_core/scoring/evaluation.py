"""Evaluating a predictor on a set of windows: the core of ``followme eval``."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from followme_core.errors import FollowMeError, OptionError, ShapeError, ValueCheckError
from followme_core.interfaces import Metric, Predictor
from followme_core.memory import MEMORY_ENV, check_memory, memory_limit_bytes
from followme_core.metric_context import MetricContext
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


#: How far a sample's first predicted step may lie from the last observed position: this many
#: times the ego's largest observed step (at least the batch's median of it, as learnt models move
#: a stopped ego a few feet), plus ``FIRST_STEP_SLACK`` length units. Generous, so that a model
#: early in training (seen 7x its largest step) is scored, not refused; displacements or relative
#: positions instead of positions (thousands of feet off in map coordinates), or K and T swapped
#: (a sample's first step then lies K - 1 steps along the trajectory), land far outside it.
FIRST_STEP_STEPS = 15.0
FIRST_STEP_SLACK = 10.0


def predict_checked(predictor: Predictor, batch: Batch, num_samples: int, seed: int) -> np.ndarray:
    """Run ``predictor`` and check its output contract: a float ndarray ``[B, K, T_pred, 2]``,
    finite, each sample starting near the window's last observed ego position."""
    return check_predictions(predictor.name, predictor.predict(batch, num_samples=num_samples, seed=seed), batch, num_samples)


def check_predictions(name: str, samples: object, batch: Batch, num_samples: int) -> np.ndarray:
    """``samples`` if they keep the predictor contract for ``batch``; else an error naming the breach and the window."""
    broke = f"predictor {name!r} broke its contract"
    if not isinstance(samples, np.ndarray):
        raise ShapeError(f"{broke}: it returned a {type(samples).__name__}, not a numpy array [B, K, T, 2]")
    if not np.issubdtype(samples.dtype, np.floating):
        raise ShapeError(f"{broke}: it returned dtype {samples.dtype}; positions are floats")
    try:
        check_shape(f"{name} output", samples, (len(batch), num_samples, batch.pred_len, 2))
    except ShapeError as exc:
        raise ShapeError(f"{broke}: {exc}") from None
    bad = ~np.isfinite(samples)
    if bad.any():
        b, k, t, _ = np.argwhere(bad)[0]
        raise ValueCheckError(f"predictor {name!r} returned NaN or inf for window {_window_name(batch, b)} (sample {k}, step {t})")
    last = batch.last_ego_position  # [B, 2]
    ego = batch.obs[:, :, 0]  # [B, T_obs, 2]
    largest_step = np.linalg.norm(np.diff(ego, axis=1), axis=-1).max(axis=1) if ego.shape[1] > 1 else np.zeros(len(batch))
    largest_step = np.maximum(largest_step, np.median(largest_step))
    first_step = np.linalg.norm(samples[:, :, 0] - last[:, None], axis=-1).max(axis=1)  # [B], the farthest sample
    limit = FIRST_STEP_STEPS * largest_step + FIRST_STEP_SLACK
    # A far first step alone may be a poor model (an untrained one, say); it is a broken contract when
    # the samples read as displacements or as [B, T, K, 2] do start near the last observed position.
    readings = {
        "displacements or positions relative to the last observed one": np.linalg.norm(samples[:, :, 0], axis=-1).max(axis=1),
        "[B, T, K, 2] (K and T swapped)": np.linalg.norm(samples[:, 0] - last[:, None], axis=-1).max(axis=1),
    }
    for b in np.flatnonzero(first_step > limit):
        for reading, distance in readings.items():
            if distance[b] <= limit[b]:
                raise ValueCheckError(
                    f"{broke}: in window {_window_name(batch, int(b))} a sample's first step lies {first_step[b]:.4g} from the last "
                    f"observed position (the ego's largest observed step is {largest_step[b]:.3g}) but they read as {reading}; "
                    f"samples must be absolute positions [B, K, T, 2]"
                )
    return samples


def split_by_context(metrics: Mapping[str, Metric], context: MetricContext) -> tuple[dict[str, Metric], list[str]]:
    """The metrics that can score with ``context``, and one line for each that cannot (what it lacks).

    Commands use it for their default metric set ("every registered metric"), so that data without a
    lead still gets the metrics it can; a metric asked for by name is refused instead.
    """
    kept, skipped = {}, []
    for name, metric in metrics.items():
        problem = context.missing(metric.context_fields, metric.name)
        if problem is None:
            kept[name] = metric
        else:
            skipped.append(problem)
    return kept, skipped


def _window_name(batch: Batch, index: int) -> str:
    source = batch.sources[index]
    return f"{source}:{batch.start_frames[index]}" if source and batch.start_frames is not None else f"{index} of its batch"


#: Copies of a batch's samples ``[B, K, T, 2]`` float64 that predicting and scoring it hold at once (the prediction, the
#: predictor's noise and output, the metrics' temporaries).
SAMPLE_COPIES = 4


def batch_size_within_memory(windows: int, num_samples: int, pred_len: int, batch_size: int, keep_samples: bool) -> int:
    """``batch_size``, made smaller where a batch's samples would pass the memory limit; MemoryLimitError where even
    one window's, or (``keep_samples``) all windows' samples, would."""
    window_bytes = num_samples * pred_len * 2 * 8
    advice = f"use fewer --samples (best-of-K metrics settle by K = 20-100), or raise {MEMORY_ENV}"
    if keep_samples:
        check_memory(f"--save-samples: keeping {num_samples:,} samples of {windows:,} windows", windows * window_bytes, advice)
    check_memory(f"{num_samples:,} samples of one window", SAMPLE_COPIES * window_bytes, advice)
    return max(1, min(batch_size, memory_limit_bytes() // 2 // (SAMPLE_COPIES * window_bytes)))


def evaluate(
    predictor: Predictor,
    windows: Batch,
    metrics: Mapping[str, Metric],
    num_samples: int = 20,
    seed: int = 0,
    batch_size: int = 512,
    keep_samples: bool = False,
    progress: Callable[[int], None] | None = None,
    frame_rate: float | None = None,
    length_unit: str = "ft",
    source: str = "these windows",
) -> EvalResult:
    """Score ``predictor`` on ``windows`` (which must carry futures) with every metric.

    Metrics with ``context_fields`` get each batch's ``MetricContext`` (windows recorded at
    ``frame_rate`` Hz in ``length_unit``; ``source`` names them in errors); one that needs what the
    windows lack is refused before anything is predicted. ``progress`` is called with the number
    of windows finished after each batch.
    """
    if windows.future is None:
        raise FollowMeError("windows: the ego's future is needed for evaluation")
    if len(windows) == 0:
        raise FollowMeError("windows: none to evaluate (an empty split, or every window filtered out; see `followme data info`)")
    if num_samples < 1:
        raise FollowMeError(f"samples: must be at least 1, got {num_samples}")
    if predictor.plan_form is not None and windows.lead_plan is None:
        raise OptionError(f"predictor {predictor.name!r} needs the lead's plan ({predictor.plan_form}), which these windows do not carry")
    whole = MetricContext.from_batch(windows, frame_rate, length_unit, source)
    for metric in metrics.values():
        whole.require(metric.context_fields, metric.name)
        metric.reset()
    batch_size = batch_size_within_memory(len(windows), num_samples, windows.pred_len, batch_size, keep_samples)
    kept = []
    for batch in windows.batches(batch_size):
        samples = predict_checked(predictor, batch, num_samples, seed)
        context = MetricContext.from_batch(batch, frame_rate, length_unit, source)
        for metric in metrics.values():
            metric(samples, batch.future, context)
        if keep_samples:
            kept.append(samples)
        if progress is not None:
            progress(len(batch))
    scores = {}
    for name, metric in metrics.items():
        value = metric.compute()
        scores[name] = float(value) if not isinstance(value, Mapping) else {k: float(v) for k, v in value.items()}
    return EvalResult(scores, len(windows), np.concatenate(kept) if kept else None)
