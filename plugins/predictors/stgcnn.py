"""FollowMe-STGCNN: a spatio-temporal CNN whose samples differ by noise entering through the lead vehicle.

Importing this module is cheap: torch is imported only when a network is built, loaded or run
(``stgcnn_network``), so ``followme plugins`` and ``followme --help`` never load it.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from followme_core import Batch, OptionError, ValueCheckError, hookimpl
from followme_core.interfaces import check_lead_row
from followme_core.interfaces import AnalysablePredictor, ExportablePredictor
from followme_core.sample_spread import check_spread
from followme_core.smoothing import check_smoothing
from followme_core.train.network_predictor import NetworkPredictor
from followme_core.seeding import standard_normal

if TYPE_CHECKING:
    import torch

    from followme_plugins.predictors.stgcnn_network import StgcnnNetwork

FORMAT = "followme-stgcnn/1"


@dataclass(frozen=True)
class NetworkSettings:
    """Which network to build (JSON-ready): the variant and the data's lengths.

    Attributes:
        variant: the name of one of the predictor's ``variants``.
        pred_len: T_pred, predicted frames.
        obs_len: T_obs, observed frames.
    """

    variant: str
    pred_len: int
    obs_len: int = 10

    def __post_init__(self) -> None:
        if min(self.pred_len, self.obs_len - 1) < 1:
            raise OptionError(f"network settings: pred_len must be >= 1 and obs_len >= 2, got {self}")


#: The network flags that checkpoints written before the variants had names (followme-stgcnn/1
#: without ``variant``) stored, by the variant they describe; flags they left out took these defaults.
_FLAGS_OF_VARIANT: dict[str, dict[str, Any]] = {
    "paper": {
        "hidden": 2,
        "vehicle_kernel": 3,
        "ego_frame": False,
        "relative_positions": False,
        "displacement_scale_ft": 1.0,
        "position_scale_ft": 1.0,
        "head_hidden": 0,
        "cv_residual": False,
        "noise_on_all_vehicles": True,
        "noise_kernel_rows": 3,
        "classes_on_first_frame": False,
    },
    "ours": {
        "hidden": 16,
        "vehicle_kernel": 1,
        "ego_frame": True,
        "relative_positions": True,
        "displacement_scale_ft": 5.0,
        "position_scale_ft": 100.0,
        "head_hidden": 32,
        "cv_residual": True,
        "noise_on_all_vehicles": False,
        "noise_kernel_rows": 1,
        "classes_on_first_frame": True,
    },
}
_FLAG_DEFAULTS = {"noise_kernel_rows": 1, "classes_on_first_frame": True}


def settings_from_flags(network: dict[str, Any]) -> NetworkSettings:
    """The settings of a checkpoint's ``network`` record, also one written before variants had names."""
    if "variant" in network:
        return NetworkSettings(**network)
    lengths = {k: network[k] for k in ("pred_len", "obs_len") if k in network}
    flags = {**_FLAG_DEFAULTS, **{k: v for k, v in network.items() if k not in lengths}}
    for variant, known in _FLAGS_OF_VARIANT.items():
        if flags == known:
            return NetworkSettings(variant, **lengths)
    raise OptionError(f"network flags {flags} are none of the variants {', '.join(_FLAGS_OF_VARIANT)}")


def network_inputs(batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``obs [B, T_obs, N, 2]`` float32 feet relative to each window's last observed ego position
    (subtracted in float64, so map coordinates of thousands of feet lose no precision), ``classes
    [B, N]`` int64 and ``mask [B, N]`` float32 of ``batch``.

    The lead must be row 1 (the noise enters through it) and padding must follow the real rows
    (the paper's CNN slides over rows, so a gap would be seen as a vehicle at rest).
    """
    import torch

    check_lead_row("stgcnn", batch)
    if (batch.mask[:, 1:] & ~batch.mask[:, :-1]).any():
        raise ValueCheckError("mask: stgcnn needs the padded vehicle rows after the real ones")
    return (
        torch.from_numpy(centred(batch.obs, batch).astype(np.float32)),
        torch.from_numpy(batch.classes.astype(np.int64)),
        torch.from_numpy(batch.mask.astype(np.float32)),
    )


def centred(positions: np.ndarray, batch: Batch) -> np.ndarray:
    """``positions [B, ..., 2]`` (feet) minus each window's last observed ego position."""
    origin = batch.last_ego_position
    return positions - origin.reshape(origin.shape[0], *([1] * (positions.ndim - 2)), 2)


def window_noise(batch: Batch, num_samples: int, channels: int, seed: int, stream: int = 0) -> torch.Tensor:
    """``[B, K, C]`` float32 standard normal noise keyed to (seed, stream, window)."""
    import torch

    return torch.from_numpy(standard_normal(seed, batch, (num_samples, channels), stream).astype(np.float32))


class OutputSetting:
    """A setting of a trained network's outputs that ``followme calibrate`` chooses (the sample spread,
    a plan model's move across the lead's path, the samples' smoothing in time): a predictor attribute kept on its network, which
    applies it in every forward pass, ``check``-ed on the way in and stored with the checkpoint
    unless it is ``neutral`` (the network as trained)."""

    def __init__(self, check: Callable[[float], float], neutral: float, doc: str) -> None:
        self.check, self.neutral, self.__doc__ = check, neutral, doc

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, predictor: Any, owner: type | None = None) -> Any:
        return self if predictor is None else getattr(predictor.network, self.name)

    def __set__(self, predictor: Any, value: float) -> None:
        setattr(predictor.network, self.name, self.check(value))


class StgcnnPredictor(NetworkPredictor, ExportablePredictor, AnalysablePredictor):
    """FollowMe-STGCNN; K samples are K noise draws through the lead-conditioned input.

    Untrained until ``build`` (the trainer calls it) or ``load``. The sample noise is keyed to
    (seed, window), so a window's samples do not depend on batching.
    """

    name = "stgcnn"
    needs_lead_row = True
    default_trainer = "imle"
    checkpoint_stem = "stgcnn"
    #: Its named architectures, as timm names its models: variant -> the module whose ``Network``
    #: class (torch, imported when a network is built or loaded) is the whole architecture. A new
    #: variant is a new module and a new name here (or in a subclass's ``variants``), not new flags.
    variants: ClassVar[Mapping[str, str]] = {
        "paper": "followme_plugins.predictors.stgcnn_variants.paper",  # the paper's model.py and dataset.py
        "ours": "followme_plugins.predictors.stgcnn_variants.ours",
    }
    checkpoint_format = FORMAT
    settings_type = NetworkSettings
    step_name = "frames"
    import_sources = {"followme-paper": "the FollowMe paper's model.py state dict as .npz (upstream parameter names)"}

    def network_type(self, settings: NetworkSettings) -> type[StgcnnNetwork]:
        if settings.variant not in self.variants:
            raise OptionError(f"variant: {settings.variant!r} is not one of {', '.join(self.variants)} (predictor {self.name})")
        return importlib.import_module(self.variants[settings.variant]).Network

    @classmethod
    def settings_from_record(cls, network: dict[str, Any]) -> NetworkSettings:
        return settings_from_flags(network)

    def network_settings(self, variant: str, batch: Batch) -> NetworkSettings:
        """The settings of a ``variant`` network for ``batch``'s windows (their horizon and observation length)."""
        return NetworkSettings(variant, pred_len=batch.pred_len, obs_len=batch.obs_len)

    def import_checkpoint(self, source: str, file: Path, pred_len: int) -> dict[str, Any]:
        """The paper's published weights as the ``paper`` network (see ``stgcnn_import``)."""
        if source not in self.import_sources:
            return super().import_checkpoint(source, file, pred_len)
        from followme_plugins.predictors.stgcnn_import import import_followme_paper

        self._network, provenance = import_followme_paper(file, pred_len)
        self.recipe = "paper"
        return provenance

    sample_spread = OutputSetting(
        check_spread,
        1.0,
        "The factor by which the K samples are widened about their mean (1: as trained; ``followme calibrate`` chooses it).",
    )

    smoothing = OutputSetting(
        check_smoothing,
        0,
        "The degree of the polynomial in time the samples' displacements are projected onto, from the last observed "
        "one (``followme_core.smoothing``; 0: as trained; ``followme calibrate`` chooses it).",
    )

    def output_settings(self) -> list[OutputSetting]:
        """This model's ``OutputSetting`` attributes, its class's and its bases'."""
        return [value for cls in type(self).__mro__ for value in vars(cls).values() if isinstance(value, OutputSetting)]

    def record_extras(self) -> dict[str, Any]:
        return {s.name: getattr(self, s.name) for s in self.output_settings() if getattr(self, s.name) != s.neutral}

    def restore_extras(self, record: Mapping[str, Any]) -> None:
        for setting in self.output_settings():
            setattr(self, setting.name, record.get(setting.name, setting.neutral))

    def describe(self) -> dict[str, Any]:
        described = super().describe()
        if self._network is not None:
            described.update({s.name: getattr(self, s.name) for s in self.output_settings()})
        return described

    def _run(
        self, batch: Batch, num_samples: int, seed: int, contributors: np.ndarray | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, Any]:
        import torch

        self.check_lengths(batch.obs_len, batch.pred_len)
        network = self.network
        network.eval()
        with torch.no_grad():
            noise = window_noise(batch, num_samples, self.network.input_channels, seed)
            keep = None if contributors is None else torch.from_numpy(contributors.astype(np.float32))
            return network.predict_local(*network.batch_inputs(batch), noise, contributors=keep)

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        return self.predict_with_contributors(batch, None, num_samples, seed)

    def predict_with_contributors(self, batch: Batch, contributors: np.ndarray | None, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        """``predict``, counting only the fusion contributions of the vehicles where
        ``contributors [B, N]`` is true (all when None): the fusion ablation of ``followme analyze fusion``."""
        local, _, frame = self._run(batch, num_samples, seed, contributors)
        return frame.to_map(local).double().numpy() + batch.last_ego_position[:, None, None]

    def noise_dims(self, pred_len: int) -> tuple[int, ...]:
        """Per-sample noise: one standard normal per input channel, entering through the lead."""
        return (self.network.input_channels,)

    def export_module(self, obs_len: int, pred_len: int) -> torch.nn.Module:
        """A torch module ``(obs, classes, mask, noise) -> future`` equal to ``predict`` (followme_core.runtime's contract)."""
        from followme_plugins.predictors.stgcnn_network import SampledStgcnn

        self.check_lengths(obs_len, pred_len)
        return SampledStgcnn(self.network).eval()

    def fusion_breakdown(self, batch: Batch, seed: int = 0) -> dict[str, np.ndarray]:
        """The fusion block on one sample per window: ``weights [B, N]`` (mean over horizon and
        channels; NaN for the ego and padding), and per predicted frame the norms ``[B, T_pred]`` of
        the ego's own embedding (``own``), of everything fusion adds (``fusion``), and of the lead's
        and the other vehicles' parts of it (``lead``, ``others``)."""
        import torch

        self.check_lengths(batch.obs_len, batch.pred_len)
        with torch.no_grad():
            parts = self.network.fuse(*network_inputs(batch), window_noise(batch, 1, self.network.input_channels, seed))
        weights = parts.weights[:, 0].mean((2, 3)).double().numpy()
        weights[:, 0] = np.nan
        weights[~batch.mask] = np.nan
        contributions = parts.contributions[:, 0].double()  # [B, N, T_pred, H]
        return {
            "weights": weights,
            "own": parts.own[:, 0].double().norm(dim=-1).numpy(),
            "fusion": contributions.sum(1).norm(dim=-1).numpy(),
            "lead": contributions[:, 1].norm(dim=-1).numpy(),
            "others": contributions[:, 2:].sum(1).norm(dim=-1).numpy(),
        }

    def fusion_weights(self, batch: Batch, num_samples: int = 1, seed: int = 0) -> np.ndarray:
        """``[B, K, N, T_pred, H]`` fusion weights in 0..1 behind each sample; zero for the ego and padding."""
        return self._run(batch, num_samples, seed)[1].double().numpy()


@hookimpl
def register_predictors(register):
    register(
        "stgcnn",
        StgcnnPredictor,
        aliases=("followme-stgcnn",),
        description="FollowMe-STGCNN, lead-conditioned noise; train with `followme train --predictor stgcnn`",
    )
