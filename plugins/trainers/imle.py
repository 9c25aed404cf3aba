"""Lead-conditioned IMLE: K noise draws per window, the sample closest to the truth is pulled towards it.

Loss per window (the paper's): MSE(closest, truth) + triplet_weight x (MSE(closest, second
closest) - MSE(closest, furthest)), the K samples evaluated in one forward pass as a batch
dimension. Importing this module does not import torch.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

from followme_core import Batch, OptionError, TrainConfig, TrainReport, hookimpl
from followme_core.train.network_predictor import RecipeTrainer
from followme_core.train.recipe import BestOnValidation, EveryWindows, LoopSettings, Recipe
from followme_core.paths import CHECKOUT_ROOT
from followme_core.sample_spread import calibrate
from followme_plugins.predictors.stgcnn import StgcnnPredictor, centred, window_noise
from followme_plugins.trainers.lateral_head import fit_lateral_head

if TYPE_CHECKING:
    import torch

    from followme_plugins.predictors.stgcnn_network import ModelFrame, StgcnnNetwork


@dataclass(frozen=True)
class ImleRecipe(Recipe):
    """A named way to build and train the network: the loop and selection, and

    Attributes:
        variant: the name of the stgcnn variant it builds (``StgcnnPredictor.variants``).
        samples: K, noise draws per window in training.
        loss_on: ``displacements`` (per-frame, the paper's) or ``positions`` (what ADE/FDE measure).
        triplet_weight: weight of the triplet term.
        all_samples_weight: weight of the MSE averaged over all K samples, which pulls every
            sample towards the truth and so bounds the spread (0 in the paper).
        predictor: the predictor whose variant it builds.
        init_from: a shipped ``stgcnn`` run folder (relative to the checkout, ``{horizon}`` filled
            in) whose weights start the network (its ``warm_start``), instead of a random start.
        across_weight: weight of the error across the true path against the error along it (1: plain
            MSE), in choosing the closest sample and in its loss; across is the normal of the true
            path's direction at each step, as ``cross-track-error`` measures it.
        lateral_head: build the plan network with a lateral head and, after IMLE, fit it on the train
            split (``followme_plugins.trainers.lateral_head``; ``plan`` variant only).
        calibrate_spread: after training, widen the kept model's samples by the factor with the
            lowest validation best-of-K ADE (``followme_core.sample_spread``; the paper does not).
        per_horizon: fields above replaced at a horizon (e.g. ``{"5s": {"triplet_weight": 1e-5}}``).
    """

    variant: str = "ours"
    samples: int = 20
    loss_on: str = "displacements"
    triplet_weight: float = 1e-4
    all_samples_weight: float = 0.0
    across_weight: float = 1.0
    predictor: str = "stgcnn"
    init_from: str | None = None
    lateral_head: bool = False
    calibrate_spread: bool = False
    per_horizon: dict[str, dict[str, Any]] = field(default_factory=dict)

    def at_horizon(self, horizon: str) -> ImleRecipe:
        """The recipe as it trains at ``horizon`` (``per_horizon``'s replacements applied)."""
        return replace(self, **self.per_horizon.get(horizon, {}))


# Ours: the ``ours`` network, AdamW with a cosine schedule, the loss on positions, the model
# with the best validation best-of-20 ADE. No triplet term: it has no lower bound, and past
# ~35 epochs the furthest sample runs away and training diverges; instead a small all-samples
# MSE keeps the samples near the data (validation, 3 s, 30 epochs: weight 0 -> ADE 0.930 ft,
# AMV 110 ft^2; 0.1 -> 0.912, 12.5; 0.3 -> 1.122).
DEFAULT = ImleRecipe(
    LoopSettings(epochs=120, batch_size=128, optimizer="adamw", lr=3e-3, schedule="cosine", weight_decay=1e-4, grad_clip=5.0),
    BestOnValidation(on="ade"),
    variant="ours",
    loss_on="positions",
    triplet_weight=0.0,
    all_samples_weight=0.1,
    calibrate_spread=True,
)

# `plan` started from the shipped `default` model of the same horizon (the plan's share of the
# head zero, so training starts from `default`'s predictions) and trained 20 epochs at a tenth
# of its learning rate: what fitted a shared 2-core machine, where 120 epochs from scratch did not.
PLAN_FINETUNE = replace(
    DEFAULT,
    loop=replace(DEFAULT.loop, epochs=20, lr=3e-4),
    variant="plan",
    predictor="stgcnn-plan",
    init_from="models_onnx/checkpoints/stgcnn-default-{horizon}",
)

PLAN_FINETUNE_HI_LR = replace(PLAN_FINETUNE, loop=replace(PLAN_FINETUNE.loop, epochs=30, lr=1e-3))

RECIPES: dict[str, ImleRecipe] = {
    # The paper's train.py: SGD, lr 0.001 x 0.1 every 40 epochs, 120 epochs of 128 windows, K = 20;
    # it keeps the model whose one-sample validation loss is 3% below the kept one's, checked
    # every 2000 training windows from the fourth epoch on; the loss on displacements. It never
    # steps on an epoch's short last minibatch (drop_last). The published runs' args.pkl: w_trip
    # 1e-4 at 3 s and 8 s but 1e-5 at 5 s, every other argument the same.
    "paper": ImleRecipe(
        LoopSettings(epochs=120, batch_size=128, optimizer="sgd", lr=1e-3, schedule="step", step_epochs=40, gamma=0.1, drop_last=True),
        EveryWindows(on="loss", min_gain=0.03, every_windows=2000, from_epoch=3),
        variant="paper",
        per_horizon={"5s": {"triplet_weight": 1e-5}},
    ),
    "default": DEFAULT,
    # `default`'s training for `stgcnn-plan` (variant `plan`: `ours` plus the plan encoder).
    "plan": replace(DEFAULT, variant="plan", predictor="stgcnn-plan"),
    "plan-finetune": PLAN_FINETUNE,
    # `plan-finetune` at a third of `default`'s learning rate over 30 epochs, on an idle machine (the
    # first try at 1e-3 was stopped after one epoch on a loaded one). At 5 s, of the learning rates
    # 3e-4 (20 epochs, `plan-finetune`), 6e-4, 1e-3 and 2e-3 (30), it has the lowest validation ADE
    # among those whose validation KDE NLL beats the Kalman filter's (README, "What ships").
    "plan-finetune-hi-lr": PLAN_FINETUNE_HI_LR,
    # `plan-finetune-hi-lr` with the error across the true path counted 3 or 8 times, for the 5 s
    # cross-track target: validation cross-track unchanged (0.726 against 0.725), KDE NLL lower (4.85,
    # 4.70 against 5.49), ADE 2% higher; not shipped (README, "What ships").
    "plan-finetune-across-3": replace(PLAN_FINETUNE_HI_LR, across_weight=3.0),
    "plan-finetune-across-8": replace(PLAN_FINETUNE_HI_LR, across_weight=8.0),
    # `plan-finetune` and `plan-finetune-hi-lr`, then the lateral head fit on train (the same IMLE run:
    # the head's weights are drawn apart from the network's): README, "What ships".
    "plan-finetune-lateral": replace(PLAN_FINETUNE, lateral_head=True),
    "plan-finetune-hi-lr-lateral": replace(PLAN_FINETUNE_HI_LR, lateral_head=True),
}

#: Stream 0 is prediction's; training epoch e draws from stream TRAIN_STREAM + e.
TRAIN_STREAM = 1


def imle_loss(
    samples: torch.Tensor,
    truth: torch.Tensor,
    triplet_weight: float,
    all_samples_weight: float = 0.0,
    across: torch.Tensor | None = None,
    across_weight: float = 1.0,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The lead-conditioned IMLE loss of ``samples [B, K, T, 2]`` against ``truth [B, T, 2]``, mean over windows.

    MSE is the mean over the T x 2 coordinates (squared feet when both are in feet). Given the true
    path's unit normals ``across [B, T, 2]`` (zero where it has no direction), the part of each error
    across the path counts ``across_weight`` times, in choosing the closest sample as in its loss.
    """
    import torch

    difference = samples - truth[:, None]
    error = difference.pow(2).mean((2, 3))  # [B, K]
    if across is not None and across_weight != 1.0:
        error = error + (across_weight - 1.0) * (difference * across[:, None]).sum(-1).pow(2).mean(2) / 2
    order = torch.argsort(error, dim=1)
    rows = torch.arange(samples.shape[0])
    closest, second, furthest = samples[rows, order[:, 0]], samples[rows, order[:, min(1, order.shape[1] - 1)]], samples[rows, order[:, -1]]
    fit = error[rows, order[:, 0]].mean()
    triplet = ((closest - second).pow(2).mean((1, 2)) - (closest - furthest).pow(2).mean((1, 2))).mean()
    value, parts = fit + triplet_weight * triplet, {"fit": fit.item(), "triplet": triplet.item()}
    if all_samples_weight:
        all_samples = error.mean()
        value, parts = value + all_samples_weight * all_samples, {**parts, "all_samples": all_samples.item()}
    return value, parts


def displacements(positions: torch.Tensor) -> torch.Tensor:
    """Per-frame displacements ``[..., T, 2]`` of positions relative to the last observed one (the origin)."""
    import torch

    return torch.diff(positions, dim=-2, prepend=torch.zeros_like(positions[..., :1, :]))


def across_true_path(truth: torch.Tensor) -> torch.Tensor:
    """Unit left normals ``[B, T, 2]`` of the true path ``truth [B, T, 2]`` (positions relative to the last
    observed one): of its direction from the position before each step to the step's; zero where the
    ego moves under 0.01 ft in a step, so that there the loss stays plain MSE."""
    import torch

    step = displacements(truth)
    length = step.norm(dim=-1, keepdim=True)
    direction = torch.where(length > 0.01, step / length.clamp_min(0.01), torch.zeros_like(step))
    return torch.stack([-direction[..., 1], direction[..., 0]], -1)


class ImleTrainer(RecipeTrainer):
    """Trains an ``stgcnn`` or ``stgcnn-plan`` predictor with lead-conditioned IMLE; the recipe's selection picks the model.

    Args:
        config: the run (out folder, horizon, seed, epochs overriding the recipe's, resume, recipe).
        recipe: the recipe's name when ``config.recipe`` is None; ``paper`` or ``default``.
    """

    name = "imle"
    recipes = RECIPES

    def __init__(self, config: TrainConfig, recipe: str = "default") -> None:
        super().__init__(config, recipe)
        self.recipe = self.recipe.at_horizon(config.horizon)

    def use_recipe_for(self, predictor_name: str) -> None:
        """Without an explicit recipe, take the first one made for ``predictor_name``; refuse one made for another predictor."""
        if self.recipe.predictor == predictor_name:
            return
        own = [name for name, recipe in self.recipes.items() if recipe.predictor == predictor_name]
        if self.config.recipe is not None or not own:
            raise OptionError(
                f"recipe {self.recipe_name!r} builds predictor {self.recipe.predictor!r}, not {predictor_name!r}"
                f" (its recipes: {', '.join(own) or 'none'})"
            )
        self.recipe_name, self.recipe = own[0], self.recipes[own[0]].at_horizon(self.config.horizon)

    def batch_loss(self, network: StgcnnNetwork, batch: Batch, noise: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """The recipe's IMLE loss of ``batch`` with ``noise [B, K, C]``: the K samples in one forward pass."""
        local, _, frame = network.predict_local(*network.batch_inputs(batch), noise)
        return self.samples_loss(local, frame, batch)

    def samples_loss(self, local: torch.Tensor, frame: ModelFrame, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        """The recipe's IMLE loss of samples ``local [B, K, T_pred, 2]`` (feet, model ``frame``) against ``batch.future``."""
        import torch

        truth = frame.to_local(torch.from_numpy(centred(batch.future, batch).astype("float32")))
        across = across_true_path(truth) if self.recipe.across_weight != 1.0 else None
        if self.recipe.loss_on == "displacements":
            local, truth = displacements(local), displacements(truth)
        return imle_loss(local, truth, self.recipe.triplet_weight, self.recipe.all_samples_weight, across, self.recipe.across_weight)

    def fit(self, predictor: StgcnnPredictor, train: Batch, val: Batch) -> TrainReport:
        import torch

        from followme_core.api import create_metrics
        from followme_core.scoring.evaluation import evaluate
        from followme_core.train.loop import field_defaults, fit

        if not isinstance(predictor, StgcnnPredictor):
            raise OptionError(f"trainer imle trains stgcnn predictors, not {predictor.name!r}")
        self.use_recipe_for(predictor.name)
        seed, recipe = self.config.seed, self.recipe
        # Denormal floats (tiny activations of masked or parked vehicles) make CPU convolutions up
        # to ten times slower and carry no signal; flushing them is process-wide and deterministic.
        torch.set_flush_denormal(True)
        torch.manual_seed(seed)
        settings = predictor.network_settings(recipe.variant, train)
        network = predictor.build(replace(settings, lateral_head=True) if recipe.lateral_head else settings, self.recipe_name)
        if recipe.init_from is not None:
            network.warm_start(StgcnnPredictor.load(CHECKOUT_ROOT / recipe.init_from.format(horizon=self.config.horizon)).network)
        channels = network.input_channels

        def loss(batch: Batch, epoch: int) -> tuple[torch.Tensor, dict[str, float]]:
            return self.batch_loss(network, batch, window_noise(batch, recipe.samples, channels, seed, TRAIN_STREAM + epoch))

        metrics = create_metrics(["ade", "fde"])

        def one_sample_loss() -> dict[str, float]:
            """The paper's validation loss: the MSE of one sample per window, in the recipe's loss space."""
            total = 0.0
            with torch.no_grad():
                for part in val.batches(256):
                    _, parts = self.batch_loss(network, part, window_noise(part, 1, channels, seed, 0))
                    total += parts["fit"] * len(part)
            return {"loss": total / len(val)}

        def validate() -> dict[str, float]:
            return {**evaluate(predictor, val, metrics, num_samples=20, seed=seed, batch_size=256).metrics, **one_sample_loss()}

        result = fit(
            network,
            loss,
            train,
            validate,
            self.loop_settings(),
            seed,
            self.config.out_dir,
            self.config.resume,
            {
                "trainer": self.name,
                "recipe": self.recipe_name,
                "recipe_settings": asdict(recipe),
                "horizon": self.config.horizon,
                "pred_len": train.pred_len,
                "val_windows": len(val),
            },
            selection=recipe.selection,
            run_config_defaults={"recipe_settings": field_defaults(type(recipe))},
            check=one_sample_loss,
        )
        details: dict[str, Any] = {"samples": recipe.samples}
        if recipe.lateral_head:
            details["lateral_head"] = fit_lateral_head(network, train, val, recipe.samples, seed).to_json()
        if recipe.calibrate_spread:
            details["sample_spread"] = calibrate(predictor, val, recipe.samples, seed).to_json()
        return self.fit_report(result, **details)


@hookimpl
def register_trainers(register):
    register(
        "imle",
        ImleTrainer,
        description="lead-conditioned IMLE for stgcnn (recipes: paper, default) and stgcnn-plan (plan, plan-finetune, plan-finetune-lateral, ...)",
    )
