"""Fits a Kalman filter's noise parameters by maximum likelihood of the ego's future on the train split."""

from __future__ import annotations

import itertools

import numpy as np

from followme_core import Batch, OptionError, Trainer, TrainReport, hookimpl
from followme_core.interfaces import TrainConfig
from followme_plugins.predictors.kalman import KalmanPredictor


#: Five points a decade, from pedestrians (~1e-3, in m^2/s^3) to hard-braking cars (500 ft^2/s^3).
ACCEL_PSD_GRID = tuple(0.5 * 10 ** (np.arange(-15, 16) / 5))
POSITION_STD_GRID = (0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0)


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
    Args: the grids (ft^2/s^3 and ft).
    """

    name = "kalman-noise"

    def __init__(
        self,
        config: TrainConfig | None = None,
        accel_psd_grid: tuple[float, ...] = ACCEL_PSD_GRID,
        position_std_grid: tuple[float, ...] = POSITION_STD_GRID,
    ) -> None:
        if not accel_psd_grid or not position_std_grid:
            raise OptionError("kalman-noise: the search grids must not be empty")
        self.accel_psd_grid = tuple(float(a) for a in accel_psd_grid)
        self.position_std_grid = tuple(float(s) for s in position_std_grid)

    def fit(self, predictor: KalmanPredictor, train: Batch, val: Batch) -> TrainReport:
        scores = {}
        for accel_psd, position_std in itertools.product(self.accel_psd_grid, self.position_std_grid):
            predictor.set_noise(accel_psd, position_std)
            scores[accel_psd, position_std] = forecast_nll(predictor, train)
        best = min(scores, key=scores.get)
        predictor.set_noise(*best)
        return TrainReport(
            self.name,
            {
                "accel_psd": best[0],
                "position_std": best[1],
                "train_nll": scores[best],
                "val_nll": forecast_nll(predictor, val),
                "grid_points": len(scores),
            },
        )


@hookimpl
def register_trainers(register):
    register("kalman-noise", KalmanNoiseTrainer, description="maximum-likelihood noise parameters of the Kalman filter")
