"""The base of metrics that are a plain mean of per-item values (per window, per step, per sample)."""

from __future__ import annotations

import numpy as np

from followme_core import Metric


class MeanMetric(Metric):
    """Mean of every value passed to ``accumulate``, over all batches: a sum and a count in
    ``add_state``, so how the windows are batched changes nothing."""

    def __init__(self) -> None:
        super().__init__()
        self.add_state("total", 0.0)
        self.add_state("count", 0)

    def accumulate(self, values: np.ndarray) -> None:
        self.total += float(values.sum())
        self.count += values.size

    def compute(self) -> float:
        return self.total / self.count if self.count else float("nan")
