"""What a trainer's recipe tells the training loop: how to optimise (``LoopSettings``) and which
of the models a run passes through to keep (a ``Selection`` policy). Importing this imports no torch.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

from followme_core.errors import OptionError


@dataclass(frozen=True)
class LoopSettings:
    """How to optimise.

    Attributes:
        epochs: passes over the training windows.
        batch_size: windows per optimiser step.
        optimizer: ``sgd``, ``adam`` or ``adamw``.
        lr: initial learning rate.
        schedule: ``step`` (lr x ``gamma`` every ``step_epochs``), ``cosine`` (to 0 at the last epoch) or ``constant``.
        weight_decay, momentum: optimiser settings (momentum for sgd only).
        grad_clip: clip the gradient's global norm to this, or None.
        drop_last: skip each epoch's last minibatch when it is smaller than ``batch_size`` (the
            paper's train.py never steps on it; at 8 s it would be a full-lr step on 5 windows).
    """

    epochs: int
    batch_size: int
    optimizer: str = "sgd"
    lr: float = 1e-3
    schedule: str = "constant"
    step_epochs: int = 40
    gamma: float = 0.1
    weight_decay: float = 0.0
    momentum: float = 0.0
    grad_clip: float | None = None
    drop_last: bool = False

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise OptionError(f"epochs and batch_size: must be at least 1, got {self.epochs} and {self.batch_size}")
        if self.optimizer not in ("sgd", "adam", "adamw"):
            raise OptionError(f"optimizer: {self.optimizer!r} is not one of sgd, adam, adamw")
        if self.schedule not in ("step", "cosine", "constant"):
            raise OptionError(f"schedule: {self.schedule!r} is not one of step, cosine, constant")


@dataclass(frozen=True)
class Selection(ABC):
    """Which model a run keeps: the one with the lowest score ``on`` (lower is better) among those
    it scores, a new one only where its score is ``min_gain`` (relative) below the kept one's.
    Until a model is kept, the latest epoch's stands in."""

    on: str = "ade"
    min_gain: float = 0.0
    #: Whether the validation at the end of each epoch selects (else only within-epoch checks do).
    at_epoch_end: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_gain < 1.0:
            raise OptionError(f"min_gain: must be in [0, 1), got {self.min_gain}")

    @abstractmethod
    def eligible(self, epoch: int) -> bool:
        """Whether models of ``epoch`` (0-based) may be kept."""

    def checks_after(self, epoch: int, start: int, seen: int) -> bool:
        """Whether to score the model within ``epoch``, after the step over windows ``start .. seen - 1``."""
        return False

    def keeps(self, scores: Mapping[str, float], kept: Mapping[str, float] | None) -> bool:
        """Whether ``scores`` select a new model over the one kept with ``kept`` scores (None: none yet)."""
        return kept is None or scores[self.on] < kept[self.on] * (1.0 - self.min_gain)

    def describe(self) -> dict[str, Any]:
        return {"policy": type(self).__name__, **asdict(self)}


@dataclass(frozen=True)
class BestOnValidation(Selection):
    """The end-of-epoch model with the lowest validation score ``on``."""

    def eligible(self, epoch: int) -> bool:
        return True


@dataclass(frozen=True)
class EveryWindows(Selection):
    """The paper's train.py: from epoch ``from_epoch`` (0-based) on, score the model after every
    ``every_windows`` training windows, and only then; keep it when ``min_gain`` better."""

    every_windows: int = 2000
    from_epoch: int = 0
    at_epoch_end: ClassVar[bool] = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.every_windows < 1:
            raise OptionError(f"every_windows: must be at least 1, got {self.every_windows}")

    def eligible(self, epoch: int) -> bool:
        return epoch >= self.from_epoch

    def checks_after(self, epoch: int, start: int, seen: int) -> bool:
        return self.eligible(epoch) and seen // self.every_windows > start // self.every_windows


@dataclass(frozen=True)
class Recipe:
    """A named way to train: the loop's settings and the selection policy; trainers add their own fields.

    Attributes:
        loop: how to optimise; ``TrainConfig.epochs`` overrides its epochs.
        selection: which model the run keeps.
    """

    loop: LoopSettings
    selection: Selection = field(default_factory=BestOnValidation)
