"""Fits the IDM predictor: the car-following law by nominal ADE on train, chosen on val; where the plans name
their lane, how far the ego keeps to it by nominal ADE on train; its noise by KDE NLL on train."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from followme_core import Batch, OptionError, Trainer, TrainReport, hookimpl
from followme_core.interfaces import TrainConfig
from followme_core.seeding import standard_normal
from followme_plugins.metrics.kde_nll import kde_nll
from followme_plugins.predictors.idm import IDMParameters, IDMPredictor
from followme_plugins.trainers.grid_search import grid_points, searched

#: The law's grid (IDMParameters fields): desired time gap (s), maximum acceleration (ft/s^2),
#: free-road speed / lead's planned speed.
LAW_GRID: dict[str, tuple[float, ...]] = {
    "headway_s": (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0),
    "accel": (0.1, 0.25, 0.5, 1.0, 2.0, 4.0),
    "desired_ratio": (1.0, 1.1, 1.25),
}
#: The noise grid: initial speed spread (relative), acceleration offset (ft/s^2), lateral offset (ft).
NOISE_GRID: dict[str, tuple[float, ...]] = {
    "speed_spread": (0.02, 0.05, 0.1),
    "accel_std": (0.3, 0.6, 1.0, 1.5, 2.5),
    "lateral_std": (0.5, 1.0, 2.0),
}

#: How much of the lead's moves in its lane the ego does not follow (``IDMParameters.lane_keeping``); searched
#: only where the training plans name their lane (``LeadPlan.lane``), as the synthetic ones do.
LANE_KEEPING_GRID: tuple[float, ...] = tuple(round(0.1 * i, 1) for i in range(11))


def nominal_ade(predictor: IDMPredictor, state: Any, windows: Batch, parameters: IDMParameters) -> float:
    """Mean displacement (ft) of the noise-free trajectory from the true future."""
    positions = predictor.positions(state, parameters, np.zeros((len(windows), 1, 3)))[:, 0]
    return float(np.linalg.norm(positions - windows.future, axis=-1).mean())


class IDMFitTrainer(Trainer):
    """Grid search: the ``candidates`` laws of lowest nominal ADE on train, of which the lowest on val
    is kept; then, where the train windows' plans name their lane, the ``lane_keeping`` of lowest nominal
    ADE on train (elsewhere it has no effect and keeps its value); then the noise of lowest KDE NLL
    (K = ``num_samples``) on up to ``noise_windows`` train windows.

    Deterministic (the noise draws use ``config.seed``). Args: the grids, feet and seconds.
    """

    name = "idm-fit"

    def __init__(
        self,
        config: TrainConfig | None = None,
        law_grid: Mapping[str, Sequence[float]] = LAW_GRID,
        noise_grid: Mapping[str, Sequence[float]] = NOISE_GRID,
        lane_keeping_grid: Sequence[float] = LANE_KEEPING_GRID,
        candidates: int = 5,
        num_samples: int = 20,
        noise_windows: int = 1000,
    ) -> None:
        if candidates < 1 or num_samples < 2:
            raise OptionError("idm-fit: candidates must be at least 1 and num_samples at least 2")
        self.laws = grid_points(self.name, law_grid)
        self.noise_points = grid_points(self.name, noise_grid)
        self.lane_points = grid_points(self.name, {"lane_keeping": lane_keeping_grid})
        self.candidates = candidates
        self.num_samples = num_samples
        self.noise_windows = noise_windows
        self.seed = 0 if config is None else config.seed

    def fit(self, predictor: IDMPredictor, train: Batch, val: Batch) -> TrainReport:
        train_state, val_state = predictor.route_state(train, with_lane=True), predictor.route_state(val)
        laws = [replace(predictor.parameters, **law) for law in self.laws]
        train_ade = [nominal_ade(predictor, train_state, train, p) for p in searched(self.name, "law grid", laws)]
        shortlist = sorted(range(len(laws)), key=train_ade.__getitem__)[: self.candidates]
        val_ade = {i: nominal_ade(predictor, val_state, val, laws[i]) for i in shortlist}
        law = min(val_ade, key=val_ade.get)
        chosen, lane_ade = laws[law], None
        if train.lead_plan is not None and train.lead_plan.lane is not None:
            keeping = [replace(chosen, **point) for point in self.lane_points]
            lane_ade = [nominal_ade(predictor, train_state, train, p) for p in searched(self.name, "lane keeping", keeping)]
            chosen = keeping[int(np.argmin(lane_ade))]
        rows = np.linspace(0, len(train) - 1, min(self.noise_windows, len(train))).astype(int)
        subset = train[rows]
        subset_state = predictor.route_state(subset, with_lane=True)
        noise = standard_normal(self.seed, subset, (self.num_samples, 3))
        nll = []
        for point in searched(self.name, "noise grid", self.noise_points):
            samples = predictor.positions(subset_state, replace(chosen, **point), noise)
            nll.append(float(np.nanmean(kde_nll(samples, subset.future).value)))
        best = int(np.argmin(nll))  # the first of equals, as the grid orders them
        predictor.set_parameters(replace(chosen, **self.noise_points[best]))
        return TrainReport(
            self.name,
            {
                **self.laws[law],
                "train_nominal_ade": train_ade[law],
                "val_nominal_ade": val_ade[law],
                "lane_keeping": chosen.lane_keeping,
                "lane_keeping_fit": lane_ade is not None,
                **({} if lane_ade is None else {"train_nominal_ade_lane_kept": min(lane_ade)}),
                **self.noise_points[best],
                "train_kde_nll": nll[best],
                "laws_searched": len(laws),
                "noise_points": len(nll),
                "noise_windows": len(subset),
            },
        )


@hookimpl
def register_trainers(register):
    register(
        "idm-fit",
        IDMFitTrainer,
        description="IDM law by nominal ADE on train (chosen on val), lane keeping where plans name their lane, noise by KDE NLL on train",
    )
