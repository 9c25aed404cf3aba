"""Within a car length: the fraction of sampled futures that come within one car length of the lead (a safety check)."""

from __future__ import annotations

import numpy as np

from followme_core import Metric, MetricContext, check_samples, hookimpl
from followme_core.validation import check_shape

from .following import feet_in_unit

#: One car length: a mid-size car is 15-16 ft long, so centres closer than this mean the cars touch.
CAR_LENGTH_FT = 15.0


def within_car_length(samples: np.ndarray, lead_future: np.ndarray, car_length: float = CAR_LENGTH_FT) -> np.ndarray:
    """``[B, K]`` True where sample k of ``samples [B, K, T, 2]`` comes closer than ``car_length`` (the data's
    length unit, feet by default) to the lead's true position ``lead_future [B, T, 2]`` at the same step."""
    check_samples(samples, lead_future)
    return np.linalg.norm(samples - lead_future[:, None], axis=-1).min(-1) < car_length


class WithinCarLength(Metric):
    """Fraction of samples that come within ``car_length_ft`` (15 ft; 4.57 m on metre data) of the lead's true
    position at some step, centre to centre.

    ``compute()`` returns ``value`` (that fraction over all windows' samples) and ``truth`` (the
    fraction of windows whose true future does so: the rate a predictor should not exceed).
    """

    name = "within-car-length"
    unit = "fraction"
    context_fields = ("lead_future", "length_unit")

    def __init__(self, car_length_ft: float = CAR_LENGTH_FT) -> None:
        super().__init__()
        self.car_length_ft = car_length_ft
        self.add_state("close_samples", 0)
        self.add_state("samples", 0)
        self.add_state("close_truths", 0)
        self.add_state("windows", 0)

    def update(self, samples: np.ndarray, truth: np.ndarray, context: MetricContext) -> None:
        check_samples(samples, truth)
        check_shape("lead_future", context.lead_future, (len(truth), truth.shape[1], 2))
        car_length = feet_in_unit(self.car_length_ft, context.length_unit)
        close = within_car_length(samples, context.lead_future, car_length)
        self.close_samples += int(close.sum())
        self.samples += close.size
        self.close_truths += int(within_car_length(truth[:, None], context.lead_future, car_length).sum())
        self.windows += len(truth)

    def compute(self) -> dict[str, float]:
        if not self.windows:
            return {"value": float("nan"), "truth": float("nan")}
        return {"value": self.close_samples / self.samples, "truth": self.close_truths / self.windows}


@hookimpl
def register_metrics(register):
    register("within-car-length", WithinCarLength, description="fraction of samples within 15 ft of the lead's true position at some step")
