"""The abstract interfaces every plugin implements: Predictor, Sampler, Metric, Trainer, Dataset.

Shapes: B windows, K samples, T_pred future frames, N vehicles. Positions are feet in the
map frame. Nothing here imports torch.
"""

from __future__ import annotations

import sys
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol, TypeVar, runtime_checkable

import numpy as np

from followme_core.errors import DataError, OptionError, PluginError, ValueCheckError
from followme_core.metric_context import MetricContext
from followme_core.lead_plan import LeadPlan
from followme_core.scene import Batch, Scene, VehicleClass
from followme_core.validation import check_finite, check_shape


class Sampler(ABC):
    """Draws K futures from a predictor's distribution; the same seed gives the same samples."""

    name: ClassVar[str]
    #: The class of the distributions it draws from (what a ``SamplingPredictor``'s ``forecast`` returns).
    distribution_type: ClassVar[type] = object

    @abstractmethod
    def sample(self, distribution: Any, batch: Batch, num_samples: int, seed: int) -> np.ndarray:
        """Return ``[B, K, T_pred, 2]`` absolute positions in feet drawn from ``distribution``
        (a ``distribution_type``)."""


class Predictor(ABC):
    """Predicts K sampled futures of each window's ego vehicle."""

    name: ClassVar[str]
    #: Name of the registered Sampler this predictor draws with, or None if deterministic.
    sampler_name: ClassVar[str | None] = None
    #: The lead-plan form it needs: "space-time" (``batch.lead_plan``), "route" (``batch.lead_route()``,
    #: derived from the plan) or None (plan-free). See docs/lead-plan.md.
    plan_form: ClassVar[str | None] = None
    #: Whether every window must hold the lead vehicle (class 1) in row 1, as models conditioned
    #: on the lead do; exported models carry it in their card, and the runtime checks it too.
    needs_lead_row: ClassVar[bool] = False

    @abstractmethod
    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        """Return ``[B, K, T_pred, 2]`` absolute ego positions in feet, T_pred = ``batch.pred_len``."""

    def describe(self) -> dict[str, Any]:
        """JSON-ready settings that identify this predictor in reports."""
        return {"name": self.name}


def check_lead_row(predictor_name: str, batch: Batch) -> None:
    """ValueCheckError naming the first window without the lead vehicle (class 1) in row 1."""
    has_lead = batch.mask[:, 1] & (batch.classes[:, 1] == VehicleClass.LEAD) if batch.obs.shape[2] > 1 else np.zeros(len(batch), bool)
    if not has_lead.all():
        i = int(np.flatnonzero(~has_lead)[0])
        where = f"{batch.sources[i]}:{batch.start_frames[i]}" if batch.sources[i] else f"window {i}"
        raise ValueCheckError(
            f"{predictor_name} needs the lead vehicle (class 1) in row 1 of every window; {where} has "
            f"{int(batch.mask[i].sum())} vehicle row(s) and none is the lead"
        )


class TrainablePredictor(Predictor):
    """A predictor with parameters learnt from data, saved to and loaded from a directory."""

    #: Name of the registered Trainer that ``followme train`` uses by default.
    default_trainer: ClassVar[str]

    @abstractmethod
    def save(self, path: Path) -> None:
        """Write the parameters to directory ``path`` (no pickle) atomically."""

    @classmethod
    @abstractmethod
    def load(cls, path: Path) -> TrainablePredictor:
        """Read parameters written by ``save``; raises CheckpointError on a bad directory."""

    def fit(self, train: Batch, val: Batch, **options: Any) -> TrainReport:
        """Fit on ``train``, selecting on ``val``, with this predictor's default trainer."""
        from followme_core.plugin_system.manager import get_plugin_manager

        trainer = get_plugin_manager().create("trainer", self.default_trainer, **options)
        return trainer.fit(self, train, val)


@dataclass
class TrainReport:
    """What a trainer did: JSON-ready numbers, e.g. the selected hyper-parameters and scores."""

    trainer: str
    summary: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TrainConfig:
    """Settings every trainer factory receives as ``config=``; a trainer ignores those it has no use for."""

    out_dir: Path
    horizon: str
    seed: int = 0
    epochs: int | None = None
    resume: bool = False
    recipe: str | None = None
    #: torch threads per training process; None leaves torch's own choice.
    threads: int | None = None


class Trainer(ABC):
    """Fits a TrainablePredictor; model selection uses the validation split only.

    Registered factories are called with ``config=TrainConfig(...)``.
    """

    name: ClassVar[str]

    @abstractmethod
    def fit(self, predictor: TrainablePredictor, train: Batch, val: Batch) -> TrainReport:
        """Update ``predictor`` in place from ``train``; select on ``val``."""


class Metric(ABC):
    """Accumulates a score over batches (torchmetrics style): override ``update`` and ``compute`` only.

    State lives in attributes declared with ``add_state``; ``reset`` restores them. A metric that
    needs more than samples and truth lists the ``MetricContext`` fields it reads in
    ``context_fields`` and receives the context as ``update``'s third argument; one that lists
    none may define ``update(samples, truth)`` and is called without it.
    """

    name: ClassVar[str]
    #: The unit of the score; ``{length}`` stands for the data set's length unit (feet for FollowMe).
    unit: ClassVar[str] = "{length}"
    lower_is_better: ClassVar[bool] = True
    #: ``MetricContext`` fields ``update`` reads (e.g. ``("obs", "lead_future")``); () for none.
    context_fields: ClassVar[tuple[str, ...]] = ()

    def __init__(self) -> None:
        self._defaults: dict[str, Any] = {}

    def add_state(self, name: str, default: Any) -> None:
        """Declare an accumulator, reset to a copy of ``default``."""
        self._defaults[name] = default
        setattr(self, name, _copy(default))

    def reset(self) -> None:
        for name, default in self._defaults.items():
            setattr(self, name, _copy(default))

    @abstractmethod
    def update(self, samples: np.ndarray, truth: np.ndarray, context: MetricContext | None = None) -> None:
        """Accumulate ``samples [B, K, T, 2]`` against ``truth [B, T, 2]`` (feet); ``context`` holds at
        least ``context_fields`` for the same B windows. Checks its inputs (``check_samples``, usually
        through its functional twin; the conformance suite requires it), so callers need not."""

    @abstractmethod
    def compute(self) -> float | Mapping[str, float]:
        """The score so far: a float, or named floats (e.g. a value and its fit success rate)."""

    def __call__(self, samples: np.ndarray, truth: np.ndarray, context: MetricContext | None = None) -> None:
        """``update``, with ``context`` when the metric declares ``context_fields``."""
        if not self.context_fields:
            self.update(samples, truth)
            return
        if context is None:
            raise OptionError(f"metric {self.name!r} needs the batch context ({', '.join(self.context_fields)}); none was given")
        context.require(self.context_fields, self.name)
        context.check_windows(samples)
        self.update(samples, truth, context)


class SamplingPredictor(Predictor):
    """A predictor whose K samples a registered ``Sampler`` draws from the distribution ``forecast(batch)``.

    The sampler is the one registered as ``sampler_name``, looked up once; ``use_sampler(name)``
    swaps in another registered sampler of the same ``distribution_type``. An exported model
    (``ExportablePredictor``) draws inside its graph as its predictor's sampler did at export, so
    it keeps that sampler: another sampler needs another export.
    """

    sampler_name: ClassVar[str]

    @abstractmethod
    def forecast(self, batch: Batch) -> Any:
        """The distribution of each window's future, an instance of the sampler's ``distribution_type``."""

    def use_sampler(self, name: str) -> None:
        """Draw with the registered sampler ``name`` from now on; PluginError names the registered ones."""
        from followme_core.plugin_system.manager import get_plugin_manager

        self._sampler: Sampler = get_plugin_manager().create("sampler", name)

    @property
    def sampler(self) -> Sampler:
        if getattr(self, "_sampler", None) is None:
            self.use_sampler(self.sampler_name)
        return self._sampler

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        distribution = self.forecast(batch)
        if not isinstance(distribution, self.sampler.distribution_type):
            raise PluginError(
                f"sampler {self.sampler.name!r} draws from {self.sampler.distribution_type.__name__}, "
                f"but predictor {self.name!r} forecasts {type(distribution).__name__}"
            )
        return self.sampler.sample(distribution, batch, num_samples, seed)


@runtime_checkable
class ExportablePredictor(Protocol):
    """A predictor ``followme export`` writes to ONNX (``followme_core.runtime.export``).

    ``export_module(obs_len, pred_len)`` is a torch module ``forward(obs[, classes, mask][, plan, plan_valid], noise) ->
    future`` that follows ``followme_core.runtime``'s contract and equals ``predict`` given the same
    noise; its ``output_kind`` attribute ("positions", the default, or "displacements") says what
    ``future`` holds; a module that reads the lead's plan has a ``plan_frames`` attribute (P).
    ``noise_dims(pred_len)`` is the shape of one sample's standard normal noise.
    """

    name: str

    def export_module(self, obs_len: int, pred_len: int) -> Any: ...

    def noise_dims(self, pred_len: int) -> tuple[int, ...]: ...


@runtime_checkable
class CandidatePlansPredictor(Protocol):
    """A plan-using predictor that predicts one scene on many candidate lead plans at once (``followme whatif``),
    doing the scene's part of the work once rather than once per plan.

    ``predict_plans(scene, plans, num_samples, seed)`` returns ``[C, K, T_pred, 2]`` absolute positions
    in feet for the C windows of ``plans``, equal (within float tolerance) to ``predict`` of
    ``Batch.for_plans(scene, plans)``.
    """

    name: str

    def predict_plans(self, scene: Scene, plans: LeadPlan, num_samples: int = 20, seed: int = 0) -> np.ndarray: ...


@runtime_checkable
class AnalysablePredictor(Protocol):
    """A predictor with a fusion block, which ``followme analyze fusion`` takes apart (``followme_core.scoring.analysis``).

    ``fusion_breakdown(batch, seed)`` returns, on one sample per window, ``weights [B, N]`` (the fusion
    weight of each vehicle; NaN for the ego and padding) and ``own``, ``fusion``, ``lead``, ``others``
    ``[B, T_pred]`` (norms of the ego's own embedding, of all fusion adds, and of the lead's and the
    others' parts of it). ``predict_with_contributors(batch, contributors [B, N] bool or None,
    num_samples, seed)`` is ``predict`` counting only the fusion contributions of the vehicles marked.
    """

    name: str

    def fusion_breakdown(self, batch: Batch, seed: int = 0) -> dict[str, np.ndarray]: ...

    def predict_with_contributors(
        self, batch: Batch, contributors: np.ndarray | None, num_samples: int = 20, seed: int = 0
    ) -> np.ndarray: ...


def metric_unit(metric: Metric, length_unit: str = "ft") -> str:
    """``metric.unit`` with ``{length}`` replaced by the data's length unit."""
    return metric.unit.format(length=length_unit)


def _copy(value: Any) -> Any:
    return value.copy() if hasattr(value, "copy") else value


def check_samples(samples: np.ndarray, truth: np.ndarray) -> None:
    """Check ``samples [B, K, T, 2]`` against ``truth [B, T, 2]``, naming the bad array."""
    sizes: dict[str, int] = {}
    check_shape("samples", samples, ("B", "K", "T", 2), sizes)
    check_shape("truth", truth, ("B", "T", 2), sizes)
    check_finite("samples", samples)
    check_finite("truth", truth)


Item = TypeVar("Item")
Read = TypeVar("Read")


@dataclass
class FilterReport:
    """How many windows each filter removed, so nothing is dropped silently."""

    candidates: int = 0
    removed: dict[str, int] = field(default_factory=dict)
    skipped_files: dict[str, str] = field(default_factory=dict)

    @property
    def kept(self) -> int:
        return self.candidates - sum(self.removed.values())

    def to_dict(self) -> dict[str, Any]:
        return {"candidates": self.candidates, "removed": dict(self.removed), "kept": self.kept, "skipped_files": dict(self.skipped_files)}

    def read_each(
        self,
        files: Iterable[Item],
        read: Callable[[Item], Read],
        skip_bad_files: bool,
        name: Callable[[Item], str] = lambda path: path.name,
    ) -> Iterator[tuple[Item, Read]]:
        """``(file, read(file))`` for each of ``files`` (paths, or anything ``name`` names). A DataError from
        ``read`` is raised, or with ``skip_bad_files`` the file is passed over, noted in ``skipped_files`` and on stderr."""
        for file in files:
            try:
                value = read(file)
            except DataError as exc:
                if not skip_bad_files:
                    raise
                self.skipped_files[name(file)] = str(exc)
                print(f"followme: skipping {name(file)}: {exc}", file=sys.stderr)
                continue
            yield file, value


@dataclass
class Windows:
    """A split's windows as one padded Batch, with the protocol that made them."""

    batch: Batch
    protocol: dict[str, Any]
    report: FilterReport


class Dataset(ABC):
    """A source of windows: reads recordings from a path and cuts them into windows."""

    name: ClassVar[str]
    splits: ClassVar[Sequence[str]] = ("train", "val", "test")
    #: Horizons this data set is evaluated at, name -> future frames.
    horizons: ClassVar[Mapping[str, int]]
    #: Frames per second of its recordings.
    frame_rate: ClassVar[float]
    #: The unit of its positions.
    length_unit: ClassVar[str] = "ft"
    #: The lead-plan forms its windows provide ("space-time", "route"); () for none.
    plan_forms: ClassVar[tuple[str, ...]] = ()
    #: How far its lead plans differ from one another, as the range of each ``whatif`` edit (edit name ->
    #: (low, high), see ``followme_core.whatif.outside_variation``): a model trained on these plans has seen
    #: plans that far apart, no further. None where the data set does not say.
    plan_variation: ClassVar[Mapping[str, tuple[float, float]] | None] = None

    @abstractmethod
    def windows(self, split: str, horizon: str) -> Windows:
        """All windows of ``split`` at ``horizon`` (a key of ``horizons``)."""

    @abstractmethod
    def info(self) -> dict[str, Any]:
        """JSON-ready description: files, minutes, windows per split and horizon."""

    def recordings(self, split: str) -> Iterable[tuple[str, np.ndarray]]:
        """``(name, recording [T, N, 5])`` of every recording in ``split``, for analyses that need
        more than the windows (e.g. the lead's whole track); optional."""
        raise OptionError(f"data set {self.name!r} does not expose its recordings")

    def plan_group(self, source: str) -> str:
        """Key of the recordings whose leads drive the same plan as recording ``source`` (for the
        lead-plan check); by default every recording is its own group."""
        return source

    def pred_len(self, horizon: str) -> int:
        if horizon not in self.horizons:
            raise OptionError(f"horizon: {horizon!r} is not one of {', '.join(self.horizons)} for data set {self.name!r}")
        return self.horizons[horizon]
