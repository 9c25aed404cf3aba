"""Shared pieces of torch-based plugins that must stay importable without torch.

``NetworkPredictor``: a trainable predictor around one torch network, rebuilt from JSON settings
(torch is imported only when a network is built, loaded or run). ``RecipeTrainer``: a trainer
with named recipes, each carrying the training loop's settings.
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Mapping
from dataclasses import asdict, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from followme_core.errors import CheckpointError, OptionError
from followme_core.interfaces import TrainablePredictor, TrainConfig, Trainer, TrainReport
from followme_core.train.recipe import LoopSettings, Recipe

if TYPE_CHECKING:
    import torch

    from followme_core.train.loop import FitResult


class NetworkPredictor(TrainablePredictor):
    """Untrained until ``build`` (its trainer calls it) or ``load``; saves ``STEM.pt`` and ``STEM.json``."""

    checkpoint_stem: ClassVar[str]
    checkpoint_format: ClassVar[str]
    #: The dataclass of the network's settings, stored as JSON in the checkpoint.
    settings_type: ClassVar[type]
    #: What the network's time steps are called in messages.
    step_name: ClassVar[str] = "steps"
    #: Foreign checkpoint formats ``import_checkpoint`` reads: name -> what it is.
    import_sources: ClassVar[Mapping[str, str]] = {}

    def __init__(self) -> None:
        self._network: Any = None
        self.recipe: str | None = None

    @abstractmethod
    def network_type(self, settings: Any) -> type[torch.nn.Module]:
        """The class of the network ``settings`` describe (imports torch)."""

    @classmethod
    def settings_from_record(cls, network: dict[str, Any]) -> Any:
        """The settings a checkpoint's ``network`` record holds."""
        return cls.settings_type(**network)

    def build(self, settings: Any, recipe: str) -> Any:
        """A freshly initialised network (torch's global RNG draws its weights)."""
        self._network = self.network_type(settings)(settings)
        self.recipe = recipe
        return self._network

    def import_checkpoint(self, source: str, file: Path, pred_len: int) -> dict[str, Any]:
        """Build the network from ``file``, a checkpoint in the foreign format ``source`` predicting
        ``pred_len`` steps; returns its provenance (JSON-ready)."""
        raise OptionError(f"{self.name}: reads no {source!r} checkpoints")

    @property
    def network(self) -> Any:
        if self._network is None:
            raise CheckpointError(f"{self.name}: untrained; train it (`followme train --predictor {self.name}`) or pass --checkpoint RUN")
        return self._network

    @property
    def settings(self) -> Any:
        return self.network.settings

    def check_lengths(self, obs_len: int, pred_len: int) -> None:
        """OptionError unless the network was trained to observe ``obs_len`` and predict ``pred_len`` steps."""
        s = self.settings
        if (obs_len, pred_len) != (s.obs_len, s.pred_len):
            raise OptionError(
                f"{self.name}: trained to observe {s.obs_len} and predict {s.pred_len} {self.step_name}, asked "
                f"{obs_len} and {pred_len} (use the model of this data set and horizon)"
            )

    def describe(self) -> dict[str, Any]:
        described: dict[str, Any] = {"name": self.name, "recipe": self.recipe}
        if self._network is not None:
            described["network"] = asdict(self.settings)
        return described

    def save(self, path: Path) -> None:
        """Write ``STEM.pt`` (state dict and settings, torch.save) and a readable ``STEM.json``."""
        from followme_core.train.loop import save_network

        record = {"format": self.checkpoint_format, "recipe": self.recipe, "network": asdict(self.settings), **self.record_extras()}
        save_network(path, self.checkpoint_stem, record, self.network.state_dict())

    def record_extras(self) -> dict[str, Any]:
        """What the checkpoint's record holds beyond the network's settings (JSON-ready); ``restore_extras`` reads it back."""
        return {}

    def restore_extras(self, record: Mapping[str, Any]) -> None:
        """Apply what ``record_extras`` wrote to the freshly loaded network."""

    @classmethod
    def load(cls, path: Path) -> NetworkPredictor:
        """Read what ``save`` wrote (weights-only unpickling); CheckpointError when it is not this model."""
        from followme_core.train.loop import load_network

        record, state_dict = load_network(path, cls.checkpoint_stem, cls.checkpoint_format)
        try:
            predictor = cls()
            predictor.build(cls.settings_from_record(record["network"]), record["recipe"]).load_state_dict(state_dict)
            predictor.restore_extras(record)
        except (KeyError, TypeError, ValueError, RuntimeError, OptionError) as exc:
            raise CheckpointError(
                f"{Path(path) / f'{cls.checkpoint_stem}.pt'}: not a {cls.name} model ({type(exc).__name__}: {exc})"
            ) from None
        return predictor


class RecipeTrainer(Trainer):
    """A trainer whose settings come from a named recipe (``config.recipe``, else ``recipe``).

    Each recipe is a ``followme_core.train.recipe.Recipe``: the loop's settings and the selection
    policy, plus what the trainer adds; ``config.epochs`` overrides the recipe's epochs.
    """

    recipes: ClassVar[Mapping[str, Recipe]]

    def __init__(self, config: TrainConfig, recipe: str = "default") -> None:
        name = config.recipe or recipe
        if name not in self.recipes:
            raise OptionError(f"recipe: {name!r} is not one of {', '.join(self.recipes)} for trainer {self.name}")
        if config.epochs is not None and config.epochs < 1:
            raise OptionError(f"epochs: must be at least 1, got {config.epochs}")
        self.config = config
        self.recipe_name = name
        self.recipe = self.recipes[name]

    def loop_settings(self) -> LoopSettings:
        settings = self.recipe.loop
        return settings if self.config.epochs is None else replace(settings, epochs=self.config.epochs)

    def fit_report(self, result: FitResult, **details: Any) -> TrainReport:
        """What the loop's ``result`` under this recipe says (epochs, the selected one and its validation
        scores, time), and the trainer's ``details``."""
        return TrainReport(
            self.name,
            {
                "recipe": self.recipe_name,
                "epochs": len(result.history),
                "best_epoch": result.best_epoch + 1,
                "val_best": result.best_scores,
                "resumed_from_epoch": result.resumed_from_epoch,
                "seconds": round(result.seconds, 1),
                **details,
            },
        )
