"""``simulator-fit``: the simulator's per-driver styles, fit on each training recording, and their Gaussian.

Each training recording r gets its own style vector (``simulator.STYLE``), fit by gradient
descent (Adam, full batch) on the recording's windows: every window is a 3 s shooting segment that
starts from the recorded state (the ego's position and speed, the lead's plan) and is scored by the
squared distance of the law's trajectory from the recorded one, plus a steady-state term: where the
ego follows at a steady speed (within ``steady_ft_s`` of the lead's, above ``min_speed_ft_s``), the
law's equilibrium gap at the ego's speed against the recorded gap along the path, so the closed loop
keeps the gaps the driver kept. A small ridge towards the untrained style keeps recordings with few
such windows in range. The drivers' style distribution is then the mean and covariance of the
per-recording styles (log space for the positive ones), its covariance shrunk by ``shrinkage`` towards
its diagonal and floored at ``min_spread``.

Recipes choose the recordings (``conditions``: ``speed_mph``, ``route``, ``traffic`` as the FollowMe names
say, e.g. only the 30 mph ones for the held-out speed study); the validation windows are filtered the
same way (select on what the model may see). Importing this module does not import torch.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from followme_core import Batch, OptionError, TrainReport, hookimpl
from followme_core.seeding import standard_normal
from followme_core.train.network_predictor import RecipeTrainer
from followme_core.train.recipe import LoopSettings, Recipe
from followme_plugins.predictors.simulator import PRIOR_SPREAD, PRIOR_STYLE, SimulatorPredictor, law_inputs, style_names

if TYPE_CHECKING:
    import torch


#: The drifts the recipes set (``SimulatorRecipe.drift_ft_s2``, ``drift_s``, ``lateral_drift_ft``).
DRIFT_FT_S2 = 5.0
DRIFT_S = 1.5
LATERAL_DRIFT_FT = 0.0


@dataclass(frozen=True)
class SimulatorRecipe(Recipe):
    """A way to fit the simulator: ``loop.epochs`` Adam steps at ``loop.lr`` over all windows at once, and

    Attributes:
        conditions: keep only recordings whose name says these (``recording_conditions``: ``speed_mph`` 30/40,
            ``route`` LR/RL, ``traffic`` YES/NO); empty keeps every one.
        equilibrium_weight: weight (1/ft^2 x ft^2 of position error) of the steady-state gap term.
        ridge: weight of the squared distance (in prior standard deviations) of each style from ``PRIOR_STYLE``.
        steady_ft_s, min_speed_ft_s: which windows the steady-state term uses (ft/s).
        shrinkage: share of the off-diagonal covariance removed (0: the sample covariance).
        min_spread: floor of each style dimension's standard deviation (its units: log or ft).
        accel_ft_s2: the drivers' median IDM maximum acceleration, set after the fit (the fitted spread kept;
            None: as fit). 3 s shooting fits about 1.5 ft/s^2, with which simulated drivers fall ever further
            behind after each turn at 40 mph (training recordings' closed loop, law with a 5 ft/s free-road
            floor: median time gap 6.25 s, real 4.85 s); 4 ft/s^2 keeps up (4.54 s). Holding it at 4 during the fit instead shortened the gaps at both
            speeds (30 mph 4.78 s against 5.06 s, real 5.93). Chosen on the training recordings' closed loop,
            see docs/simulator-model.md.
        drift_ft_s2, drift_s: each driver's acceleration drift about the law (``simulator_network``), set after the
            fit (which runs the law without it): its scale (ft/s^2; 0: none) and time constant (s). Chosen by the
            validation split's closed-loop realism (``followme realism``) over a grid, docs/simulator-model.md.
        lateral_drift_ft: the scale (ft) of each driver's wander about its own line (0: none), chosen the same way.
    """

    conditions: dict[str, Any] = field(default_factory=dict)
    equilibrium_weight: float = 0.01
    ridge: float = 10.0
    steady_ft_s: float = 2.0
    min_speed_ft_s: float = 15.0
    shrinkage: float = 0.3
    min_spread: float = 0.05
    accel_ft_s2: float | None = 4.0
    drift_ft_s2: float = DRIFT_FT_S2
    drift_s: float = DRIFT_S
    lateral_drift_ft: float = LATERAL_DRIFT_FT


FIT_LOOP = LoopSettings(epochs=150, batch_size=1, optimizer="adam", lr=0.05)
RECIPES: dict[str, SimulatorRecipe] = {
    "default": SimulatorRecipe(FIT_LOOP),
    # The held-out studies: trained on one condition only, rolled out on the other.
    "30mph": SimulatorRecipe(FIT_LOOP, conditions={"speed_mph": 30}),
    "40mph": SimulatorRecipe(FIT_LOOP, conditions={"speed_mph": 40}),
    "lr": SimulatorRecipe(FIT_LOOP, conditions={"route": "LR"}),
    "no-traffic": SimulatorRecipe(FIT_LOOP, conditions={"traffic": "NO"}),
}


def matching_windows(batch: Batch, conditions: dict[str, Any]) -> Batch:
    """The windows of ``batch`` whose recording's name says ``conditions``; OptionError when none does."""
    if not conditions:
        return batch
    from followme_plugins.datasets.followme import recording_conditions

    said = {name: recording_conditions(name) for name in set(batch.sources)}
    keep = np.array([all(said[name][k] == v for k, v in conditions.items()) for name in batch.sources])
    if not keep.any():
        raise OptionError(f"simulator-fit: no recording of these windows is {conditions}")
    return batch[np.flatnonzero(keep)]


class SimulatorFitTrainer(RecipeTrainer):
    """Fits ``simulator``'s style distribution (see the module docstring); recipes ``default``, ``30mph``,
    ``40mph``, ``lr``, ``no-traffic``. Deterministic (no random draws in the fit; the validation's noise uses
    ``config.seed``)."""

    name = "simulator-fit"
    recipes = RECIPES

    def fit(self, predictor: SimulatorPredictor, train: Batch, val: Batch) -> TrainReport:
        import torch

        if not isinstance(predictor, SimulatorPredictor):
            raise OptionError(f"simulator-fit trains the simulator predictor, not {predictor.name!r}")
        began = time.perf_counter()
        recipe = self.recipe
        train, val = matching_windows(train, recipe.conditions), matching_windows(val, recipe.conditions)
        names = sorted(set(train.sources))
        recording = torch.tensor([names.index(n) for n in train.sources])
        network = predictor.network(train.pred_len, train.lead_plan.first_frame)
        with torch.no_grad():
            state = network.start(*law_inputs(predictor.name, train))
        truth = torch.from_numpy(train.future - train.last_ego_position[:, None])
        steady = steady_windows(state, recipe)
        prior = torch.tensor([PRIOR_STYLE[n] for n in style_names()], dtype=torch.float64)
        spread = torch.tensor([PRIOR_SPREAD[n] for n in style_names()], dtype=torch.float64)
        styles = prior.repeat(len(names), 1).requires_grad_(True)
        optimiser = torch.optim.Adam([styles], lr=self.loop_settings().lr)
        counts = torch.bincount(recording, minlength=len(names)).to(torch.float64)
        for _ in range(self.loop_settings().epochs):
            optimiser.zero_grad()
            per_window = window_losses(network, state, styles[recording], truth, steady, recipe)
            loss = (torch.zeros(len(names), dtype=torch.float64).index_add(0, recording, per_window) / counts).sum()
            loss = loss + recipe.ridge * (((styles - prior) / spread) ** 2).sum() / 100.0
            loss.backward()
            optimiser.step()
        fitted = styles.detach().numpy()
        mean, tril = style_distribution(fitted, recipe.shrinkage, recipe.min_spread)
        if recipe.accel_ft_s2 is not None:
            mean[style_names().index("log_accel_ft_s2")] = math.log(recipe.accel_ft_s2)
        with torch.no_grad():
            final = window_losses(network, state, styles[recording], truth, steady, recipe)
        record = {
            "recipe": self.recipe_name,
            "conditions": dict(recipe.conditions),
            "recordings": {name: dict(zip(style_names(), map(float, row))) for name, row in zip(names, fitted)},
            "train_windows": len(train),
        }
        predictor.set_style(mean, tril, record)
        predictor.set_drift(recipe.drift_ft_s2, recipe.drift_s, recipe.lateral_drift_ft)
        val_scores = validation_scores(predictor, val, self.config.seed)
        seconds = time.perf_counter() - began
        predictor.fit_record["seconds"] = round(seconds, 1)
        return TrainReport(
            self.name,
            {
                "recipe": self.recipe_name,
                "conditions": dict(recipe.conditions),
                "train_recordings": len(names),
                "train_windows": len(train),
                "train_steady_windows": int(steady.sum()),
                "train_loss_per_recording_fit": float(final.mean()),
                "style_mean": dict(zip(style_names(), map(float, mean))),
                "style_sd": dict(zip(style_names(), map(float, np.sqrt((tril**2).sum(axis=1))))),
                **val_scores,
                "seconds": round(seconds, 1),
            },
        )


def steady_windows(state: Any, recipe: SimulatorRecipe) -> torch.Tensor:
    """``[B]`` bool: windows whose ego follows at a steady speed (the steady-state term's)."""
    return ((state.speed - state.lead_speed[:, 0]).abs() < recipe.steady_ft_s) & (state.speed > recipe.min_speed_ft_s)


def window_losses(
    network: Any, state: Any, style: torch.Tensor, truth: torch.Tensor, steady: torch.Tensor, recipe: SimulatorRecipe
) -> torch.Tensor:
    """``[B]`` each window's loss for its style ``style [B, S]``: mean squared position error (ft^2) of the 3 s
    shooting segment, plus ``equilibrium_weight`` x the squared error (ft^2) of the law's equilibrium gap where steady."""
    import torch

    from followme_plugins.predictors.simulator_network import CAR_LENGTH_FT, law_parameters

    future = network.unroll(state, style[:, None])[:, 0]
    shooting = ((future - truth) ** 2).sum(dim=-1).mean(dim=-1)
    p = law_parameters(style)
    v = state.speed
    equilibrium = p["standstill_ft"] + v * p["headway_s"]  # IDM+'s, below the free-road speed
    gap = state.lead_arc[:, 0] - state.arc - CAR_LENGTH_FT
    return shooting + recipe.equilibrium_weight * torch.where(steady, (equilibrium - gap) ** 2, torch.zeros_like(gap))


def style_distribution(styles: np.ndarray, shrinkage: float, min_spread: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``[S]`` and lower-triangular scale ``[S, S]`` of per-recording ``styles [R, S]`` (one recording: its
    style with ``min_spread``); the covariance's off-diagonal shrunk by ``shrinkage``, each variance floored."""
    mean = styles.mean(axis=0)
    if len(styles) < 2:
        return mean, np.diag(np.full(styles.shape[1], min_spread))
    covariance = np.cov(styles, rowvar=False)
    covariance = (1.0 - shrinkage) * covariance + shrinkage * np.diag(np.diag(covariance))
    covariance += np.diag(np.maximum(min_spread**2 - np.diag(covariance), 0.0))
    return mean, np.linalg.cholesky(covariance + 1e-9 * np.eye(len(mean)))


def validation_scores(predictor: SimulatorPredictor, val: Batch, seed: int) -> dict[str, float]:
    """On the validation windows: ADE (ft) of the mean driver, and best-of-20 and mean ADE of 20 drivers drawn."""
    dims = predictor.noise_dims(val.pred_len)
    mean_driver = predictor.predict_with_noise(val, np.zeros((len(val), 1, *dims)))[:, 0]
    drawn = predictor.predict_with_noise(val, standard_normal(seed, val, (20, *dims)))
    error = np.linalg.norm(drawn - val.future[:, None], axis=-1).mean(axis=-1)
    return {
        "val_windows": len(val),
        "val_ade_mean_driver": float(np.linalg.norm(mean_driver - val.future, axis=-1).mean()),
        "val_min_ade_20": float(error.min(axis=1).mean()),
        "val_mean_ade_20": float(error.mean()),
        "val_reversals_share": reversal_share(drawn, val.last_ego_position),
    }


def reversal_share(samples: np.ndarray, origin: np.ndarray) -> float:
    """Share of the samples' steps ``[B, K, T, 2]`` (from ``origin [B, 2]``) that go against the one before (negative dot product)."""
    steps = np.diff(np.concatenate([np.broadcast_to(origin[:, None, None], samples.shape[:2] + (1, 2)), samples], axis=2), axis=2)
    dots = (steps[..., 1:, :] * steps[..., :-1, :]).sum(axis=-1)
    moving = np.linalg.norm(steps[..., 1:, :], axis=-1) > 1e-3
    return float((dots[moving] < 0).mean()) if moving.any() else math.nan


@hookimpl
def register_trainers(register):
    register(
        "simulator-fit",
        SimulatorFitTrainer,
        description="simulator styles fit per training recording (3 s shooting + steady-state gap), their Gaussian over drivers",
    )
