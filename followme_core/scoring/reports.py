"""What ``followme eval``, ``score`` and ``analyze`` compute, as JSON-ready reports; reached through ``followme_core.api``."""

from __future__ import annotations

import io
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from followme_core.data.numpy_files import read_npz
from followme_core.errors import FollowMeError
from followme_core.interfaces import Dataset, Metric, Predictor, Windows, metric_unit
from followme_core.paths import atomic_write_bytes
from followme_core.scene import Batch
from followme_core.scoring.evaluation import evaluate, predict_checked
from followme_core.validation import as_float_array

#: Windows per metric update when scoring a file: bounds memory on large files without changing any score.
SCORE_BATCH_WINDOWS = 2048


@dataclass
class Evaluation:
    """A predictor's scores on one split: ``report`` is what ``followme eval --json`` prints.

    ``samples`` (``[B, K, T_pred, 2]``, the data's unit) are kept when asked for.
    """

    report: dict[str, Any]
    windows: Windows
    samples: np.ndarray | None = None

    def save_samples(self, path: str | Path) -> None:
        """Write ``gt`` ``[B, T, 2]``, ``samples`` ``[B, K, T, 2]``, ``obs``, ``mask``, ``sources`` and
        ``start_frames`` to the ``.npz`` file ``path`` (what ``followme score`` reads)."""
        if self.samples is None:
            raise FollowMeError("samples: evaluate with keep_samples=True to save them")
        batch = self.windows.batch
        buffer = io.BytesIO()
        np.savez_compressed(buffer, gt=batch.future, samples=self.samples, obs=batch.obs, mask=batch.mask,
                            sources=np.array(batch.sources, dtype=str), start_frames=batch.start_frames)
        atomic_write_bytes(Path(path), buffer.getvalue())


def evaluation(predictor: Predictor, dataset: Dataset, metrics: Mapping[str, Metric], split: str = "test", horizon: str = "3s",
               num_samples: int = 20, seed: int = 0, batch_size: int = 512, keep_samples: bool = False,
               progress: Callable[[int, int], None] | None = None, checkpoint: str | None = None) -> Evaluation:
    """Score ``predictor`` on ``dataset``'s ``split`` at ``horizon`` with every metric; ``progress(done, total)``
    is called after each batch with the windows it finished and the split's total."""
    windows = dataset.windows(split, horizon)
    total = len(windows.batch)
    result = evaluate(predictor, windows.batch, metrics, num_samples, seed, batch_size, keep_samples=keep_samples,
                      progress=None if progress is None else lambda done: progress(done, total))
    report = {
        "predictor": predictor.describe(),
        "checkpoint": checkpoint,
        "dataset": dataset.name,
        "split": split,
        "horizon": horizon,
        "num_samples": num_samples,
        "seed": seed,
        "n_windows": result.n_windows,
        "protocol": windows.protocol,
        "windows_report": windows.report.to_dict(),
        "metrics": result.metrics,
        "units": {name: metric_unit(metric, dataset.length_unit) for name, metric in metrics.items()},
    }
    return Evaluation(report, windows, result.samples)


def load_predictions(file: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``gt [B, T, 2]`` and ``samples [B, K, T, 2]`` from the ``.npz`` file ``file`` (no pickle), checked;
    FollowMeError says what is wrong."""
    arrays = read_npz(Path(file), ("gt", "samples"))
    sizes: dict[str, int] = {}
    samples = as_float_array("samples", arrays["samples"], ("B", "K", "T", 2), sizes)
    gt = as_float_array("gt", arrays["gt"], ("B", "T", 2), sizes)
    if 0 in samples.shape[:3]:
        raise FollowMeError(f"{file}: samples of shape {samples.shape} hold no windows, samples or steps")
    return gt, samples


def score_predictions(truth: np.ndarray, samples: np.ndarray, metrics: Mapping[str, Metric], length_unit: str = "ft") -> dict[str, Any]:
    """Every metric of ``samples [B, K, T, 2]`` against ``truth [B, T, 2]``: what ``followme score --json`` prints, less the file."""
    for metric in metrics.values():
        metric.reset()
    for start in range(0, len(truth), SCORE_BATCH_WINDOWS):
        for metric in metrics.values():
            metric(samples[start : start + SCORE_BATCH_WINDOWS], truth[start : start + SCORE_BATCH_WINDOWS])
    b, k, t, _ = samples.shape
    return {"n_windows": b, "num_samples": k, "pred_len": t, "metrics": {name: _plain(m.compute()) for name, m in metrics.items()},
            "units": {name: metric_unit(m, length_unit) for name, m in metrics.items()}}


def _plain(value: float | Mapping[str, float]) -> float | dict[str, float]:
    return float(value) if not isinstance(value, Mapping) else {key: float(v) for key, v in value.items()}


def predictions(predictor: Predictor, batch: Batch, num_samples: int, seed: int, batch_size: int = 512) -> np.ndarray:
    """``[B, K, T_pred, 2]`` checked samples of ``predictor`` for every window of ``batch``."""
    return np.concatenate([predict_checked(predictor, part, num_samples, seed) for part in batch.batches(batch_size)])


def error_analysis(predictors: Mapping[str, Predictor], dataset: Dataset, split: str = "test", horizon: str = "3s",
                   num_samples: int = 20, seed: int = 0, progress: Callable[[str, int], None] | None = None) -> dict[str, Any]:
    """Best-of-K ADE/FDE by manoeuvre, traffic and lead speed, and the best sample's longitudinal and
    lateral error: label -> grouping -> group -> numbers (what ``followme analyze errors --json`` prints under ``errors``)."""
    from followme_core.scoring.analysis import conditions_from_name, error_breakdown, manoeuvres

    batch = dataset.windows(split, horizon).batch
    conditions = [conditions_from_name(s) for s in batch.sources]
    groups = {
        "manoeuvre": manoeuvres(batch, dataset.recordings(split)),
        "traffic": np.array([c["traffic"] for c in conditions]),
        "lead speed": np.array([c["lead speed"] for c in conditions]),
    }
    numbers = {}
    for label, predictor in predictors.items():
        if progress is not None:
            progress(label, len(batch))
        breakdown = error_breakdown(predictions(predictor, batch, num_samples, seed), batch, groups)
        numbers[label] = {grouping: {value: asdict(e) for value, e in values.items()} for grouping, values in breakdown.items()}
    return numbers


def fusion_analysis(predictor: Any, dataset: Dataset, split: str, horizon: str, num_samples: int = 20, seed: int = 0) -> dict[str, Any]:
    """The paper's behaviour analysis of a predictor with a fusion block (weights, the fusion's size
    against the ego's own embedding, the ablation): what ``followme analyze fusion --json`` prints."""
    from followme_core.scoring.analysis import fusion_ablation, fusion_summary

    batch = dataset.windows(split, horizon).batch
    parts = [predictor.fusion_breakdown(b, seed) for b in batch.batches(256)]
    width = max(p["weights"].shape[1] for p in parts)
    breakdown = {key: np.concatenate([p[key] for p in parts]) for key in ("own", "fusion", "lead", "others")}
    breakdown["weights"] = np.concatenate([np.pad(p["weights"], ((0, 0), (0, width - p["weights"].shape[1])), constant_values=np.nan) for p in parts])
    return {"split": split, "horizon": horizon, "n_windows": len(batch), "seed": seed, **fusion_summary(breakdown, dataset.frame_rate),
            "num_samples": num_samples, "ablation": fusion_ablation(predictor, batch, num_samples, seed)}
