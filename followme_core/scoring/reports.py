"""What ``followme eval`` returns (``Evaluation``) and what ``score`` and ``analyze fusion`` compute, as JSON-ready
reports; reached through ``followme_core.api``."""

from __future__ import annotations

import io
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from followme_core.data.numpy_files import READ_ERRORS, check_npz_memory, read_npz
from followme_core.errors import FollowMeError
from followme_core.interfaces import Dataset, Metric, Predictor, Windows, metric_unit
from followme_core.metric_context import CONTEXT_ARRAYS, MetricContext
from followme_core.paths import atomic_write_bytes
from followme_core.scene import Batch
from followme_core.scoring.evaluation import predict_checked, split_by_context
from followme_core.validation import as_float_array, check_real_float

#: Windows per metric update when scoring a file: bounds memory on large files without changing any score.
SCORE_BATCH_WINDOWS = 2048


@dataclass
class Evaluation:
    """A predictor's scores on one split: ``report`` is what ``followme eval --json`` prints.

    ``samples`` (``[B, K, T_pred, 2]``, the data's unit) are kept when asked for.
    """

    report: dict[str, Any]
    windows: Windows
    context: MetricContext
    samples: np.ndarray | None = None

    def save_samples(self, path: str | Path) -> None:
        """Write ``gt`` ``[B, T, 2]``, ``samples`` ``[B, K, T, 2]``, ``sources``, ``start_frames`` and the
        metric context (obs, classes, mask, lead plan, ...) to the ``.npz`` file ``path`` (what ``followme score`` reads)."""
        if self.samples is None:
            raise FollowMeError("samples: evaluate with keep_samples=True to save them")
        batch = self.windows.batch
        buffer = io.BytesIO()
        np.savez_compressed(
            buffer,
            gt=batch.future,
            samples=self.samples,
            sources=np.array(batch.sources, dtype=str),
            start_frames=batch.start_frames,
            **self.context.to_arrays(),
        )
        atomic_write_bytes(Path(path), buffer.getvalue())


def load_predictions(file: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``gt [B, T, 2]`` and ``samples [B, K, T, 2]`` from the ``.npz`` file ``file`` (no pickle), checked;
    FollowMeError says what is wrong."""
    arrays = read_npz(Path(file), ("gt", "samples"))
    sizes: dict[str, int] = {}
    for key in ("samples", "gt"):
        check_real_float(f"{file}: {key}", arrays[key])
    samples = as_float_array("samples", arrays["samples"], ("B", "K", "T", 2), sizes)
    gt = as_float_array("gt", arrays["gt"], ("B", "T", 2), sizes)
    if 0 in samples.shape[:3]:
        raise FollowMeError(f"{file}: samples of shape {samples.shape} hold no windows, samples or steps")
    return gt, samples


def load_context(file: str | Path, length_unit: str | None, keys: tuple[str, ...] = CONTEXT_ARRAYS) -> MetricContext:
    """The metric context saved in ``file`` from whichever of the arrays ``keys`` it holds, checked; FollowMeError says what is wrong."""
    check_npz_memory(Path(file), keys)
    try:
        with np.load(file, allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in keys if key in archive}
    except READ_ERRORS as exc:
        raise FollowMeError(f"{file}: truncated or corrupt ({type(exc).__name__}: {exc})") from None
    return MetricContext.from_arrays(arrays, f"file {file}", length_unit)


def score_file(
    file: str | Path,
    metrics: Mapping[str, Metric],
    length_unit: str | None = None,
    every_metric: bool = False,
    warn: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Every metric of the ``gt``/``samples`` arrays saved in ``file``; metrics that need the batch context
    read the context arrays ``followme eval --save-samples`` saves beside them. With ``every_metric`` those
    the file lacks the context for (or whose context arrays are unusable) are left out with a line to ``warn``.
    What ``followme score --json`` prints."""
    truth, samples = load_predictions(file)
    # Only the arrays some metric needs, so that other tools' files with arrays of the same names still score.
    needed = {field for metric in metrics.values() for field in metric.context_fields}
    try:
        context = load_context(
            file, length_unit, tuple(key for key in CONTEXT_ARRAYS if key.startswith(tuple(needed)) or key == "length_unit")
        )
    except FollowMeError as exc:
        if not every_metric:
            raise
        if warn is not None:
            warn(f"the file's context arrays are unusable ({exc}); scoring without them")
        context = load_context(file, length_unit, ("length_unit",))
    if every_metric:
        metrics, skipped = split_by_context(metrics, context)
        for problem in skipped:
            if warn is not None:
                warn(f"skipped: {problem}")
    for metric in metrics.values():
        context.require(metric.context_fields, metric.name)
        metric.reset()
    for start in range(0, len(truth), SCORE_BATCH_WINDOWS):
        rows = slice(start, start + SCORE_BATCH_WINDOWS)
        for metric in metrics.values():
            metric(samples[rows], truth[rows], context[rows])
    b, k, t, _ = samples.shape
    return {
        "file": str(file),
        "n_windows": b,
        "num_samples": k,
        "pred_len": t,
        "metrics": {name: _plain(m.compute()) for name, m in metrics.items()},
        "units": {name: metric_unit(m, context.length_unit) for name, m in metrics.items()},
    }


def _plain(value: float | Mapping[str, float]) -> float | dict[str, float]:
    return float(value) if not isinstance(value, Mapping) else {key: float(v) for key, v in value.items()}


def predictions(predictor: Predictor, batch: Batch, num_samples: int, seed: int, batch_size: int = 512) -> np.ndarray:
    """``[B, K, T_pred, 2]`` checked samples of ``predictor`` for every window of ``batch``."""
    return np.concatenate([predict_checked(predictor, part, num_samples, seed) for part in batch.batches(batch_size)])


def fusion_analysis(predictor: Any, dataset: Dataset, split: str, horizon: str, num_samples: int = 20, seed: int = 0) -> dict[str, Any]:
    """The paper's behaviour analysis of a predictor with a fusion block (weights, the fusion's size
    against the ego's own embedding, the ablation): what ``followme analyze fusion --json`` prints."""
    from followme_core.scoring.analysis import fusion_ablation, fusion_summary

    batch = dataset.windows(split, horizon).batch
    parts = [predictor.fusion_breakdown(b, seed) for b in batch.batches(256)]
    width = max(p["weights"].shape[1] for p in parts)
    breakdown = {key: np.concatenate([p[key] for p in parts]) for key in ("own", "fusion", "lead", "others")}
    breakdown["weights"] = np.concatenate(
        [np.pad(p["weights"], ((0, 0), (0, width - p["weights"].shape[1])), constant_values=np.nan) for p in parts]
    )
    return {
        "split": split,
        "horizon": horizon,
        "n_windows": len(batch),
        "seed": seed,
        **fusion_summary(breakdown, dataset.frame_rate),
        "num_samples": num_samples,
        "ablation": fusion_ablation(predictor, batch, num_samples, seed),
    }
