"""Fits the IDM predictor: the car-following law by nominal ADE on train, chosen on val; its noise by KDE NLL on train."""

from __future__ import annotations

import itertools
from dataclasses import replace
from typing import Any

import numpy as np

from followme_core import Batch, OptionError, Trainer, TrainReport, hookimpl
from followme_core.interfaces import TrainConfig
from followme_core.seeding import standard_normal
from followme_plugins.metrics.kde_nll import kde_nll
from followme_plugins.predictors.idm import IDMParameters, IDMPredictor

#: The law's grid: desired time gap (s), maximum acceleration (ft/s^2), free-road speed / lead's planned speed.
HEADWAY_GRID = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)
ACCEL_GRID = (0.1, 0.25, 0.5, 1.0, 2.0, 4.0)
DESIRED_RATIO_GRID = (1.0, 1.1, 1.25)
#: The noise grid: initial speed spread (relative), acceleration offset (ft/s^2), lateral offset (ft).
SPEED_SPREAD_GRID = (0.02, 0.05, 0.1)
ACCEL_STD_GRID = (0.3, 0.6, 1.0, 1.5, 2.5)
LATERAL_STD_GRID = (0.5, 1.0, 2.0)


def nominal_ade(predictor: IDMPredictor, state: Any, windows: Batch, parameters: IDMParameters) -> float:
    """Mean displacement (ft) of the noise-free trajectory from the true future."""
    positions = predictor.positions(state, parameters, np.zeros((len(windows), 1, 3)))[:, 0]
    return float(np.linalg.norm(positions - windows.future, axis=-1).mean())


class IDMFitTrainer(Trainer):
    """Grid search: the ``candidates`` laws of lowest nominal ADE on train, of which the lowest on val
    is kept; then the noise of lowest KDE NLL (K = ``num_samples``) on up to ``noise_windows`` train windows.

    Deterministic (the noise draws use ``config.seed``). Args: the grids, feet and seconds.
    """

    name = "idm-fit"

    def __init__(
        self,
        config: TrainConfig | None = None,
        headway_grid: tuple[float, ...] = HEADWAY_GRID,
        accel_grid: tuple[float, ...] = ACCEL_GRID,
        desired_ratio_grid: tuple[float, ...] = DESIRED_RATIO_GRID,
        candidates: int = 5,
        num_samples: int = 20,
        noise_windows: int = 1000,
    ) -> None:
        if not (headway_grid and accel_grid and desired_ratio_grid) or candidates < 1 or num_samples < 2:
            raise OptionError("idm-fit: the grids must not be empty, candidates at least 1 and num_samples at least 2")
        self.laws = [(float(h), float(a), float(r)) for h, a, r in itertools.product(headway_grid, accel_grid, desired_ratio_grid)]
        self.candidates = candidates
        self.num_samples = num_samples
        self.noise_windows = noise_windows
        self.seed = 0 if config is None else config.seed

    def fit(self, predictor: IDMPredictor, train: Batch, val: Batch) -> TrainReport:
        train_state, val_state = predictor.route_state(train), predictor.route_state(val)
        base = predictor.parameters
        laws = {law: replace(base, headway_s=law[0], accel=law[1], desired_ratio=law[2]) for law in self.laws}
        train_ade = {law: nominal_ade(predictor, train_state, train, p) for law, p in laws.items()}
        shortlist = sorted(train_ade, key=train_ade.get)[: self.candidates]
        val_ade = {law: nominal_ade(predictor, val_state, val, laws[law]) for law in shortlist}
        law = min(val_ade, key=val_ade.get)
        rows = np.linspace(0, len(train) - 1, min(self.noise_windows, len(train))).astype(int)
        subset = train[rows]
        subset_state = predictor.route_state(subset)
        noise = standard_normal(self.seed, subset, (self.num_samples, 3))
        nll = {}
        for spread, accel_std, lateral_std in itertools.product(SPEED_SPREAD_GRID, ACCEL_STD_GRID, LATERAL_STD_GRID):
            parameters = replace(laws[law], speed_spread=spread, accel_std=accel_std, lateral_std=lateral_std)
            samples = predictor.positions(subset_state, parameters, noise)
            nll[spread, accel_std, lateral_std] = float(np.nanmean(kde_nll(samples, subset.future).value))
        best = min(nll, key=nll.get)
        predictor.set_parameters(replace(laws[law], speed_spread=best[0], accel_std=best[1], lateral_std=best[2]))
        return TrainReport(
            self.name,
            {
                "headway_s": law[0],
                "accel": law[1],
                "desired_ratio": law[2],
                "train_nominal_ade": train_ade[law],
                "val_nominal_ade": val_ade[law],
                "speed_spread": best[0],
                "accel_std": best[1],
                "lateral_std": best[2],
                "train_kde_nll": nll[best],
                "laws_searched": len(laws),
                "noise_points": len(nll),
                "noise_windows": len(subset),
            },
        )


@hookimpl
def register_trainers(register):
    register("idm-fit", IDMFitTrainer, description="IDM law by nominal ADE on train (chosen on val), noise by KDE NLL on train")
