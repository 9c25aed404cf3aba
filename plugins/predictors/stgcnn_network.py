"""The FollowMe-STGCNN network in torch; imported only when a model is built, trained or loaded.

Shapes: B windows, K samples, N vehicles (row 0 the ego, row 1 the lead), T_obs observed and
T_pred predicted frames, C input channels per vehicle and frame, H embedding channels.
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor, nn

from followme_core import Batch
from followme_core.sample_spread import widen
from followme_core.smoothing import smooth_steps
from followme_plugins.predictors.stgcnn import NetworkSettings

NUM_CLASSES = 3
#: Below this ego displacement (ft per frame) the last step's direction is noise; the heading
#: comes from the whole observation instead.
MIN_HEADING_STEP_FT = 0.2


@dataclass(frozen=True)
class ModelFrame:
    """The frame the network works in: origin at the ego's last observed position, x along its
    heading when ``rotation`` is not the identity. ``rotation [B, 2, 2]`` maps map-frame vectors
    to model-frame vectors; ``origin [B, 2]`` is in feet."""

    origin: Tensor
    rotation: Tensor

    @classmethod
    def of(cls, ego_obs: Tensor, rotate: bool) -> ModelFrame:
        """The frame of ``ego_obs [B, T_obs, 2]`` (feet, map frame).

        The heading is computed in float64 and then rounded: a rotation off by one float32 step
        would move an 8 s forecast by ~1e-4 ft, and exported and eager models must agree closer.
        """
        origin = ego_obs[:, -1]
        if not rotate:
            eye = torch.eye(2, dtype=ego_obs.dtype, device=ego_obs.device)
            return cls(origin, eye.expand(ego_obs.shape[0], 2, 2))
        dtype, ego_obs = ego_obs.dtype, ego_obs.double()
        step = ego_obs[:, -1] - ego_obs[:, -2]
        span = ego_obs[:, -1] - ego_obs[:, 0]
        direction = torch.where(step.norm(dim=-1, keepdim=True) > MIN_HEADING_STEP_FT, step, span)
        length = direction.norm(dim=-1, keepdim=True)
        x_axis = torch.tensor([1.0, 0.0], dtype=ego_obs.dtype, device=ego_obs.device)
        # A standing ego has no heading: keep the map's axes.
        direction = torch.where(length > 1e-3, direction / length.clamp_min(1e-3), x_axis)
        cos, sin = direction[:, 0], direction[:, 1]
        rotation = torch.stack([torch.stack([cos, sin], -1), torch.stack([-sin, cos], -1)], -2)
        return cls(origin, rotation.to(dtype))

    def to_local(self, points: Tensor) -> Tensor:
        """Map-frame points ``[B, ..., 2]`` (feet) to model-frame points (feet)."""
        shape = points.shape
        flat = points.reshape(shape[0], -1, 2) - self.origin[:, None]
        return torch.einsum("bij,bmj->bmi", self.rotation, flat).reshape(shape)

    def to_map(self, points: Tensor) -> Tensor:
        """Model-frame points ``[B, ..., 2]`` (feet) back to map-frame points (feet)."""
        return self.vectors_to_map(points) + self.origin.reshape(points.shape[0], *([1] * (points.ndim - 2)), 2)

    def repeated(self, count: int) -> ModelFrame:
        """Each window's frame ``count`` times in a row (``[B * count]`` frames), for ``count`` inputs per window."""
        batch = self.origin.shape[0]
        return ModelFrame(
            self.origin[:, None].expand(batch, count, 2).reshape(-1, 2), self.rotation[:, None].expand(batch, count, 2, 2).reshape(-1, 2, 2)
        )

    def vectors_to_map(self, vectors: Tensor) -> Tensor:
        """Model-frame vectors ``[B, ..., 2]`` (e.g. displacements) rotated back to the map's axes."""
        shape = vectors.shape
        return torch.einsum("bji,bmj->bmi", self.rotation, vectors.reshape(shape[0], -1, 2)).reshape(shape)


@dataclass(frozen=True)
class FusionParts:
    """What the fusion block combines (see ``StgcnnNetwork.fuse``)."""

    own: Tensor
    contributions: Tensor
    weights: Tensor
    features: Tensor
    frame: ModelFrame


class ResidualConv1d(nn.Module):
    """``act(conv_k(x)) + conv_1(x)`` over ``[M, C_in, L] -> [M, C_out, L]``: a CNN with a residual 1x1 path."""

    def __init__(self, in_channels: int, out_channels: int, activate: bool) -> None:
        super().__init__()
        self.conv = nn.Conv1d(in_channels, out_channels, 3, padding=1)
        self.residual = nn.Conv1d(in_channels, out_channels, 1)
        self.activation = nn.ReLU() if activate else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        return self.activation(self.conv(x)) + self.residual(x)


class StgcnnNetwork(nn.Module):
    """FollowMe-STGCNN: per-node spatial and temporal CNNs, a spatial-class CNN and a fusion block.

    What every variant shares; a variant (a module of ``stgcnn_variants``) says how wide it is, in
    which frame and with which input features it works (``frame``, ``features``), where the
    lead-conditioned noise enters (``embed_conditioned``) and how the ego's fused embedding
    becomes displacements (``displacements``).
    """

    #: C, input channels per vehicle and frame; also the noise dimension.
    input_channels: ClassVar[int]
    #: H, embedding channels per node.
    hidden: ClassVar[int]
    #: Vehicle rows the class and fusion CNNs span: 3 makes the result depend on row order, 1 makes the others a set.
    vehicle_kernel: ClassVar[int]
    #: Rows of the noise CNN's kernel over its one-row input (see the paper variant).
    noise_kernel_rows: ClassVar[int] = 1
    #: Feet per unit of the displacement channels of ``features``.
    displacement_unit_ft: ClassVar[float] = 1.0

    def __init__(self, settings: NetworkSettings) -> None:
        super().__init__()
        self.settings = settings
        c, h, t_obs, t_pred = self.input_channels, self.hidden, settings.obs_len, settings.pred_len
        pad = self.vehicle_kernel // 2
        self.noise_weight = nn.Parameter(torch.randn(1))
        rows = self.noise_kernel_rows
        self.noise_cnn = nn.Conv2d(2 * t_obs, t_obs, (rows, 3), padding=(rows // 2, 1))
        self.spatial = ResidualConv1d(c, h, activate=True)
        self.temporal = ResidualConv1d(t_obs, t_pred, activate=False)
        self.class_cnn = nn.Conv2d(c + NUM_CLASSES, h, (3, self.vehicle_kernel), padding=(1, pad))
        self.fusion_cnn = nn.Conv2d(t_obs + t_pred, t_pred, (3, self.vehicle_kernel), padding=(1, pad))
        #: The factor by which the K samples are widened about their mean (followme_core.sample_spread;
        #: 1 while training); the predictor stores it with the checkpoint.
        self.sample_spread = 1.0
        #: The degree of the polynomial in time the ego's displacements are projected onto
        #: (followme_core.smoothing; 0, as trained, while training); stored like the spread.
        self.smoothing = 0

    @abstractmethod
    def frame(self, obs: Tensor) -> ModelFrame:
        """The frame of ``obs [B, T_obs, N, 2]`` (feet, map frame) the network works in."""

    @abstractmethod
    def features(self, obs: Tensor, frame: ModelFrame, mask: Tensor) -> Tensor:
        """``[B, T_obs, N, C]`` inputs, the per-frame displacements (first frame 0) in channels 0-1, in
        model-frame units; padding is zero."""

    @abstractmethod
    def embed_conditioned(self, feats: Tensor, condition: Tensor, class_emb: Tensor, mask: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The ego's embedding ``[B, K, T_pred, H]`` with the noise ``condition [B, K, T_obs, 1, C]``
        added to the inputs, every vehicle's embedding ``[B, K or 1, N, T_pred, H]`` and their fusion
        weights ``[B, K or 1, N, T_pred, H]``."""

    @abstractmethod
    def displacements(self, ego: Tensor, feats: Tensor) -> Tensor:
        """The ego's per-frame displacements ``[B, K, T_pred, 2]`` (feet, model frame) from its fused
        embedding ``ego [B, K, T_pred, H]`` and the inputs ``feats``."""

    def sampled_displacements(self, ego: Tensor, feats: Tensor) -> Tensor:
        """``displacements`` widened about their mean over the K samples by ``sample_spread``, then ``smoothed``."""
        return self.smoothed(widen(self.displacements(ego, feats), self.sample_spread), feats)

    def smoothed(self, steps: Tensor, feats: Tensor) -> Tensor:
        """The ego's displacements ``steps [B, ..., T_pred, 2]`` (feet, model frame) projected onto the polynomials
        in time of degree ``smoothing`` that start from its last observed displacement in ``feats``
        (``followme_core.smoothing``); unchanged at degree 0."""
        if not self.smoothing:
            return steps
        last = feats[:, -1, 0, :2] * self.displacement_unit_ft  # [B, 2]
        anchor = last.reshape(last.shape[0], *([1] * (steps.ndim - 2)), 2)
        return smooth_steps(steps, anchor, self.smoothing, self.settings.pred_len)

    def batch_inputs(self, batch: Batch) -> tuple[Tensor, ...]:
        """The network's inputs before the noise, from ``batch``: ``obs, classes, mask`` (``stgcnn.network_inputs``)."""
        from followme_plugins.predictors.stgcnn import network_inputs

        return network_inputs(batch)

    def displacement_features(self, local: Tensor) -> Tensor:
        """Per-frame displacements ``[B, T_obs, N, 2]`` of model-frame positions, the first frame 0."""
        return torch.cat([torch.zeros_like(local[:, :1]), local[:, 1:] - local[:, :-1]], 1)

    def predict_local(self, *inputs: Tensor, contributors: Tensor | None = None) -> tuple[Tensor, Tensor, ModelFrame]:
        """Sampled futures in the model frame and the fusion weights.

        ``inputs`` are ``batch_inputs`` and the noise, as ``fuse`` takes them (a variant may read
        more, e.g. the lead's plan), whose fused ego embedding becomes the ego's displacements, and
        ``contributors [B, N]``: 1.0 for the vehicles whose fusion contribution counts (default
        all; the analysis drops some). Returns ``[B, K, T_pred, 2]`` positions in feet relative
        to the ego's last observed one (model frame), fusion weights ``[B, K, N, T_pred, H]`` and
        the frame.
        """
        steps, weights, frame = self.predict_steps(*inputs, contributors=contributors)
        return torch.cumsum(steps, 2), weights, frame

    def predict_steps(
        self, obs: Tensor, classes: Tensor, mask: Tensor, noise: Tensor, contributors: Tensor | None = None
    ) -> tuple[Tensor, Tensor, ModelFrame]:
        """As ``predict_local``, but the ego's per-frame displacements ``[B, K, T_pred, 2]`` (feet, model frame)."""
        parts = self.fuse(obs, classes, mask, noise)
        contributions = parts.contributions if contributors is None else parts.contributions * contributors[:, None, :, None, None]
        ego = parts.own + contributions.sum(2)  # [B, K, T_pred, H]
        return self.sampled_displacements(ego, parts.features), parts.weights, parts.frame

    def fuse(self, obs: Tensor, classes: Tensor, mask: Tensor, noise: Tensor) -> FusionParts:
        """The ego's own embedding and every vehicle's weighted contribution to it, before the output.

        Args:
            obs: ``[B, T_obs, N, 2]`` feet, map frame; padded rows after the real ones.
            classes: ``[B, N]`` int64 class ids (0 ego, 1 lead, 2 other).
            mask: ``[B, N]`` 1.0 for real vehicles, 0.0 for padding (float).
            noise: ``[B, K, C]`` standard normal draws, one per sample.

        Returns:
            FusionParts: the ego's own embedding ``[B, K, T_pred, H]``, contributions (weight x
            embedding) ``[B, K or 1, N, T_pred, H]``, fusion weights ``[B, K, N, T_pred, H]`` in 0..1
            (zero for the ego and padding), the input features and the frame.
        """
        batch, t_obs, n = obs.shape[:3]
        k, c = noise.shape[1], self.input_channels
        frame = self.frame(obs)
        feats = self.features(obs, frame, mask)  # [B, T_obs, N, C]
        vehicle_mask = mask[:, None, None, :]

        class_emb = torch.relu(self.class_cnn(self.class_inputs(feats, classes, mask))) * vehicle_mask  # [B, H, T_obs, N]

        lead = feats[:, None, :, 1].expand(batch, k, t_obs, c)
        condition_in = torch.cat([lead, noise[:, :, None].expand(batch, k, t_obs, c)], 2).reshape(batch * k, 2 * t_obs, 1, c)
        condition = self.noise_weight * torch.relu(self.noise_cnn(condition_in)).reshape(batch, k, t_obs, 1, c)
        ego, embedding, weights = self.embed_conditioned(feats, condition, class_emb, mask)
        return FusionParts(ego, weights * embedding, weights.expand(batch, k, n, self.settings.pred_len, self.hidden), feats, frame)

    def class_inputs(self, feats: Tensor, classes: Tensor, mask: Tensor) -> Tensor:
        """The spatial-class CNN's input ``[B, C + 3, T_obs, N]``: ``feats [B, T_obs, N, C]`` and the one-hot classes."""
        return torch.cat([feats, self.class_onehot(feats, classes, mask)], -1).permute(0, 3, 1, 2)

    def class_onehot(self, feats: Tensor, classes: Tensor, mask: Tensor) -> Tensor:
        """``[B, T_obs, N, 3]`` one-hot classes at every observed frame, zero for padding."""
        batch, t_obs, n = feats.shape[:3]
        onehot = nn.functional.one_hot(classes, NUM_CLASSES).to(feats.dtype) * mask[..., None]
        return onehot[:, None].expand(batch, t_obs, n, NUM_CLASSES)

    def embed(self, feats: Tensor, mask: Tensor) -> Tensor:
        """Per-node spatial then temporal CNN: ``[B, K, T_obs, N, C]`` inputs to ``[B, K, N, T_pred, H]`` embeddings."""
        batch, k, t_obs, n, c = feats.shape
        nodes = (feats * mask[:, None, None, :, None]).permute(0, 1, 3, 4, 2).reshape(batch * k * n, c, t_obs)
        nodes = self.temporal(self.spatial(nodes).transpose(1, 2))  # [B*K*N, T_pred, H]
        return nodes.reshape(batch, k, n, self.settings.pred_len, self.hidden) * mask[:, None, :, None, None]

    def fusion_weights(self, embedding: Tensor, class_emb: Tensor, mask: Tensor) -> Tensor:
        """Sigmoid weights ``[B, K, N, T_pred, H]`` of each vehicle's embedding, zero for the ego and padding.

        ``embedding [B, K, N, T_pred, H]``, ``class_emb [B, H, T_obs, N]``: concatenated over time, then a CNN.
        """
        batch, k, n, t_pred, h = embedding.shape
        t_obs = class_emb.shape[2]
        fusion_in = torch.cat(
            [
                embedding.permute(0, 1, 3, 4, 2),  # [B, K, T_pred, H, N]
                class_emb.permute(0, 2, 1, 3)[:, None].expand(batch, k, t_obs, h, n),
            ],
            2,
        ).reshape(batch * k, t_pred + t_obs, h, n)
        others = torch.cat([torch.zeros_like(mask[:, :1]), mask[:, 1:]], 1)
        weights = torch.sigmoid(self.fusion_cnn(fusion_in)).reshape(batch, k, t_pred, h, n)
        return weights.permute(0, 1, 4, 2, 3) * others[:, None, :, None, None]

    def forward(self, *inputs: Tensor) -> Tensor:
        """``[B, K, T_pred, 2]`` sampled ego positions, feet, map frame; ``inputs`` as ``predict_local``'s."""
        local, _, frame = self.predict_local(*inputs)
        return frame.to_map(local)


class SampledStgcnn(nn.Module):
    """The network as one module for ONNX export (followme_core.runtime's contract):
    ``forward(obs [B, T_obs, N, 2], classes [B, N], mask [B, N], noise [B, K, C])`` -> the ego's
    per-frame displacements ``[B, K, T_pred, 2]``, feet, map axes (the runtime sums them in float64)."""

    output_kind = "displacements"

    def __init__(self, network: StgcnnNetwork) -> None:
        super().__init__()
        self.network = network

    def forward(self, obs: Tensor, classes: Tensor, mask: Tensor, noise: Tensor) -> Tensor:
        steps, _, frame = self.network.predict_steps(obs, classes, mask, noise)
        return frame.vectors_to_map(steps)
