"""Fits a Kalman filter's noise parameters by maximum likelihood of the ego's future on the train split."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from followme_core import Batch, Trainer, TrainReport, hookimpl
from followme_core.interfaces import TrainConfig
from followme_plugins.predictors.kalman import KalmanPredictor
from followme_plugins.trainers.grid_search import grid_points, searched


#: accel_psd: five points a decade, from pedestrians (~1e-3, in m^2/s^3) to hard-braking cars
#: (500 ft^2/s^3); position_std in feet (or metres).
NOISE_GRID: dict[str, tuple[float, ...]] = {
    "accel_psd": tuple(0.5 * 10 ** (np.arange(-15, 16) / 5)),
    "position_std": (0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0),
}


def forecast_nll(predictor: KalmanPredictor, windows: Batch) -> float:
    """Mean negative log-likelihood (nats per future position) of the true future under the forecast's per-step marginals."""
    mean, cov = predictor.model.forecast(windows.obs[:, :, 0], windows.pred_len)
    error = windows.future - mean  # [B, T, 2]
    inverse = np.linalg.inv(cov)  # [T, 2, 2]
    mahalanobis = np.einsum("bti,tij,btj->bt", error, inverse, error)
    _, logdet = np.linalg.slogdet(cov)
    return float((0.5 * (mahalanobis + logdet[None]) + np.log(2 * np.pi)).mean())


class KalmanNoiseTrainer(Trainer):
    """Grid search over (accel_psd, position_std) for the lowest forecast NLL on ``train``.

    The validation NLL of the chosen pair is reported, not used for the choice, so it stays an
    honest held-out figure. Deterministic, so ``config`` (seed, epochs) changes nothing.
    Args: ``grid``, values of accel_psd (ft^2/s^3) and position_std (ft) to search (``NOISE_GRID``).
    """

    name = "kalman-noise"

    def __init__(self, config: TrainConfig | None = None, grid: Mapping[str, Sequence[float]] = NOISE_GRID) -> None:
        self.points = grid_points(self.name, grid)

    def fit(self, predictor: KalmanPredictor, train: Batch, val: Batch) -> TrainReport:
        scores = []
        for point in searched(self.name, "noise grid", self.points):
            predictor.set_noise(**point)
            scores.append(forecast_nll(predictor, train))
        best = int(np.argmin(scores))  # the first of equals, as the grid orders them
        predictor.set_noise(**self.points[best])
        return TrainReport(
            self.name,
            {**self.points[best], "train_nll": scores[best], "val_nll": forecast_nll(predictor, val), "grid_points": len(scores)},
        )


@hookimpl
def register_trainers(register):
    register("kalman-noise", KalmanNoiseTrainer, description="maximum-likelihood noise parameters of the Kalman filter")
