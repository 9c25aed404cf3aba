"""Trains Social-STGCNN by the bivariate Gaussian negative log-likelihood of the agents' future displacements.

The framework's Batch carries the future of row 0 only, so the futures of a window's other
agents come from its other rows: where a data set gives one row per agent of a window (ETH/UCY
pedestrian-windows, sharing the window's source and start frame), every agent's future is
known and trained on, as the authors do; where it gives one row per window (FollowMe), only
row 0's (the ego's) is. That is the right choice for FollowMe, not only the available one: its
"other" rows are re-sorted by distance to the ego in most frames, so a row's future would stitch
different vehicles together, and the lead is a scripted vehicle whose motion is not what is
predicted; every vehicle still enters the graph as input. Importing this module does not import torch.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from followme_core import Batch, OptionError, TrainReport, ValueCheckError, hookimpl
from followme_core.train.network_predictor import RecipeTrainer
from followme_core.train.recipe import BestOnValidation, LoopSettings, Recipe
from followme_plugins.predictors.social_stgcnn import SocialStgcnnPredictor, SocialStgcnnSettings, network_inputs

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class NllRecipe(Recipe):
    """A named way to build and train the network: the loop and selection, and
    ``network``: SocialStgcnnSettings fields other than ``obs_len`` and ``pred_len`` (taken from the data)."""

    network: dict[str, Any] = field(default_factory=dict)


_AUTHORS = {"batch_size": 128, "optimizer": "sgd", "lr": 0.01, "grad_clip": 10.0}
_FEWER_EPOCHS = LoopSettings(**{**_AUTHORS, "epochs": 50, "optimizer": "adam", "lr": 0.01, "schedule": "cosine"})
_BEST_NLL = BestOnValidation(on="nll")
RECIPES: dict[str, NllRecipe] = {
    # The authors' train.py: SGD lr 0.01, x0.2 after 150 epochs, 250 epochs of 128 windows, clip 10, best val loss.
    "paper": NllRecipe(LoopSettings(**_AUTHORS, epochs=250, schedule="step", step_epochs=150, gamma=0.2), _BEST_NLL),
    # The authors' network and loss in fewer epochs: Adam with a cosine schedule converges in ~1/5 of the steps.
    "default": NllRecipe(_FEWER_EPOCHS, _BEST_NLL),
    # FollowMe: feet at 10 Hz, so displacements are ~5 ft per frame; the network works in units of 5 ft.
    "followme": NllRecipe(_FEWER_EPOCHS, _BEST_NLL, network={"displacement_scale": 5.0}),
}


@dataclass(frozen=True)
class AgentFutures:
    """One row per window with the futures of all its agents that the batch knows.

    Attributes:
        windows: ``[W]`` windows (the first row of each window in the batch).
        targets: ``[W, T_pred, N, 2]`` per-step future displacements of every agent, the first
            relative to its last observed position (data units); 0 where unknown.
        known: ``[W, N]`` agents whose future is known.
        keys: ``[W]`` sorted window keys, to find a minibatch's rows.
    """

    windows: Batch
    targets: np.ndarray
    known: np.ndarray
    keys: np.ndarray

    @classmethod
    def of(cls, batch: Batch) -> AgentFutures:
        """Group ``batch``'s rows by window: row r's future is the future of the agent, in its window's
        first row, whose observation equals row r's row 0."""
        if batch.future is None:
            raise ValueCheckError("windows: training needs the future of row 0")
        keys = window_key(batch)
        unique, first, group = np.unique(keys, return_index=True, return_inverse=True)
        windows = batch[first]
        num = windows.obs.shape[2]
        futures = np.zeros((len(windows), batch.pred_len, num, 2))
        known = np.zeros((len(windows), num), bool)
        for rows in np.array_split(np.arange(len(batch)), max(len(batch) // 4096, 1)):
            own = batch.obs[rows, :, 0][:, :, None]  # [R, T_obs, 1, 2]
            same = (windows.obs[group[rows]] == own).all((1, 3)) & windows.mask[group[rows]]  # [R, N]
            if not same.any(1).all():
                raise ValueCheckError(
                    "windows: a row's agent is missing from its window's first row (rows of one window must list the same agents)"
                )
            slot = same.argmax(1)
            futures[group[rows], :, slot] = batch.future[rows]
            known[group[rows], slot] = True
        last = windows.obs[:, -1]  # [W, N, 2]
        targets = np.diff(np.concatenate([last[:, None], futures], axis=1), axis=1) * known[:, None, :, None]
        return cls(windows, targets, known, unique)

    def rows(self, batch: Batch) -> np.ndarray:
        """Indices into ``windows`` of ``batch``'s windows (a minibatch of ``windows``)."""
        return np.searchsorted(self.keys, window_key(batch))


def window_key(batch: Batch) -> np.ndarray:
    """``[B]`` uint64: the source's crc32 in the high 32 bits, the start frame in the low."""
    crc, start = batch.window_keys().T
    return (crc << np.uint64(32)) | start


class NllTrainer(RecipeTrainer):
    """Trains a ``social-stgcnn`` predictor by the bivariate NLL over agents with known futures, selecting on val NLL.

    Args:
        config: the run (out folder, horizon, seed, epochs overriding the recipe's, resume, recipe).
        recipe: the recipe's name when ``config.recipe`` is None; one of RECIPES.
    """

    name = "nll"
    recipes = RECIPES

    def fit(self, predictor: SocialStgcnnPredictor, train: Batch, val: Batch) -> TrainReport:
        import torch

        from followme_core.train.loop import field_defaults, fit
        from followme_plugins.predictors.social_stgcnn_network import window_nll

        if not isinstance(predictor, SocialStgcnnPredictor):
            raise OptionError(f"trainer nll trains social-stgcnn predictors, not {predictor.name!r}")
        torch.manual_seed(self.config.seed)
        settings = SocialStgcnnSettings(pred_len=train.pred_len, obs_len=train.obs_len, **self.recipe.network)
        network = predictor.build(settings, self.recipe_name)
        train_set, val_set = AgentFutures.of(train), AgentFutures.of(val)

        def batch_nll(windows: Batch, agents: AgentFutures) -> torch.Tensor:
            rows = agents.rows(windows)
            num = windows.obs.shape[2]
            obs, mask, _ = network_inputs(windows)
            mean, std, corr = network(obs, mask)
            target = torch.from_numpy(agents.targets[rows, :, :num].astype(np.float32))
            return window_nll(target, mean, std, corr, torch.from_numpy(agents.known[rows, :num]))

        def loss(windows: Batch, epoch: int) -> tuple[torch.Tensor, dict[str, float]]:
            return batch_nll(windows, train_set), {}

        def validate() -> dict[str, float]:
            with torch.no_grad():
                parts = [
                    (float(batch_nll(b, val_set)), int(val_set.known[val_set.rows(b)].any(1).sum())) for b in val_set.windows.batches(512)
                ]
            return {"nll": sum(v * n for v, n in parts) / max(sum(n for _, n in parts), 1)}

        result = fit(
            network,
            loss,
            train_set.windows,
            validate,
            self.loop_settings(),
            self.config.seed,
            self.config.out_dir,
            self.config.resume,
            {
                "trainer": self.name,
                "recipe": self.recipe_name,
                "recipe_settings": asdict(self.recipe),
                "horizon": self.config.horizon,
                "network": asdict(settings),
                "val_windows": len(val_set.windows),
            },
            selection=self.recipe.selection,
            run_config_defaults={"recipe_settings": field_defaults(type(self.recipe))},
        )
        return self.fit_report(result, train_windows=len(train_set.windows), train_agents_with_future=int(train_set.known.sum()))


@hookimpl
def register_trainers(register):
    register("nll", NllTrainer, description="bivariate Gaussian NLL for social-stgcnn (recipes: paper, default, followme)")
