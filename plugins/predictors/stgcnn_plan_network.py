"""The plan-using FollowMe-STGCNN network in torch; imported only when a model is built, trained or loaded.

Everything the ``default`` network sees, plus the lead's planned space-time trajectory. Shapes as
in ``stgcnn_network``, and P plan frames (``first_frame .. pred_len`` relative to the ego's last
observed frame), P' of them kept by the encoder (every ``plan_stride``-th, the last included).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from followme_core import Batch, OptionError
from followme_plugins.predictors.stgcnn_network import ModelFrame, StgcnnNetwork
from followme_plugins.predictors.stgcnn_plan import PlanNetworkSettings, plan_inputs


class PlanEncoder(nn.Module):
    """The plan in the ego's frame to per-predicted-frame features: ``[B, P, 2]`` and ``[B, P]`` -> ``[B, T_pred, F]``.

    Positions (feet, relative to the ego's last observed position, map axes) are rotated into the
    model frame and scaled; padding (``valid`` 0) is zeroed and flagged by the valid channel. A 1-D
    CNN over the kept frames, then an MLP over all of them, so each predicted frame's features can
    draw on any part of the plan (the lead is typically 5-7 s ahead: the road the ego drives next
    is the plan's past part).
    """

    def __init__(self, settings: PlanNetworkSettings) -> None:
        super().__init__()
        self.settings = settings
        self.register_buffer("kept", torch.tensor(settings.plan_kept_frames, dtype=torch.int64), persistent=False)
        channels = settings.plan_channels
        self.conv = nn.Conv1d(3, channels, 5, padding=2)
        self.mlp = nn.Sequential(
            nn.Linear(channels * len(settings.plan_kept_frames), settings.plan_hidden), nn.ReLU(),
            nn.Linear(settings.plan_hidden, settings.pred_len * settings.plan_features),
        )

    def forward(self, plan: Tensor, valid: Tensor, frame: ModelFrame) -> Tensor:
        s = self.settings
        plan, valid = plan[:, self.kept], valid[:, self.kept, None]
        local = torch.einsum("bij,bmj->bmi", frame.rotation, plan) / s.plan_scale_ft
        x = torch.cat([local * valid, valid], -1).transpose(1, 2)  # [B, 3, P']
        encoded = torch.relu(self.conv(x)).flatten(1)
        return self.mlp(encoded).reshape(plan.shape[0], s.pred_len, s.plan_features)


class StgcnnPlanNetwork(StgcnnNetwork):
    """FollowMe-STGCNN whose output head reads the plan's features beside the ego's fused embedding.

    The plan features are computed once per window, not per sample: the samples differ only by
    the noise entering through the ego's input, as in ``default``.
    """

    def __init__(self, settings: PlanNetworkSettings) -> None:
        super().__init__(settings)
        self.plan_encoder = PlanEncoder(settings)
        self.head = nn.Sequential(
            nn.Linear(settings.hidden + settings.plan_features, settings.head_hidden), nn.ReLU(), nn.Linear(settings.head_hidden, 2)
        )

    def warm_start(self, default: StgcnnNetwork) -> None:
        """Start from a trained plan-free network of the same settings: its weights copied, the head's
        columns for the plan features zero, so this network predicts what ``default`` predicts until
        training moves them (the plan encoder keeps its random start and gets gradients from there)."""
        from dataclasses import fields

        plan_free = {f.name for f in fields(default.settings)}
        mine = {name: getattr(self.settings, name) for name in plan_free if name != "plan_first_frame"}
        theirs = {name: getattr(default.settings, name) for name in plan_free}
        if mine != theirs:
            raise OptionError(f"warm start: the plan-free network's settings {theirs} differ from this network's {mine}")
        state = {k: v for k, v in default.state_dict().items() if not k.startswith("head.0.")}
        missing, unexpected = self.load_state_dict(state, strict=False)
        if unexpected or any(not k.startswith(("plan_encoder.", "head.0.")) for k in missing):
            raise OptionError(f"warm start: parameters do not match (missing {missing}, unexpected {unexpected})")
        with torch.no_grad():
            hidden = default.settings.hidden
            self.head[0].weight.zero_()
            self.head[0].weight[:, :hidden] = default.head[0].weight
            self.head[0].bias.copy_(default.head[0].bias)

    def batch_inputs(self, batch: Batch) -> tuple[Tensor, ...]:
        """``obs, classes, mask`` as the default network's, then ``plan [B, P, 2]`` and ``plan_valid [B, P]`` (float32)."""
        return (*super().batch_inputs(batch), *plan_inputs(batch, self.settings))

    def predict_local(  # type: ignore[override]
        self, obs: Tensor, classes: Tensor, mask: Tensor, plan: Tensor, plan_valid: Tensor, noise: Tensor, contributors: Tensor | None = None
    ) -> tuple[Tensor, Tensor, ModelFrame]:
        """As ``StgcnnNetwork.predict_local``, with the plan (feet relative to the ego's last observed position, map axes)."""
        steps, weights, frame = self.predict_steps(obs, classes, mask, plan, plan_valid, noise, contributors)
        return torch.cumsum(steps, 2), weights, frame

    def predict_steps(  # type: ignore[override]
        self, obs: Tensor, classes: Tensor, mask: Tensor, plan: Tensor, plan_valid: Tensor, noise: Tensor, contributors: Tensor | None = None
    ) -> tuple[Tensor, Tensor, ModelFrame]:
        """The ego's per-frame displacements ``[B, K, T_pred, 2]`` (feet, model frame), the fusion weights and the frame."""
        parts = self.fuse(obs, classes, mask, noise)
        ego = self.fused_ego(parts, contributors)  # [B, K, T_pred, H]
        features = self.plan_encoder(plan, plan_valid, parts.frame)[:, None].expand(*ego.shape[:3], -1)
        return self.output_steps(self.head(torch.cat([ego, features], -1)), parts), parts.weights, parts.frame

    def forward(self, obs: Tensor, classes: Tensor, mask: Tensor, plan: Tensor, plan_valid: Tensor, noise: Tensor) -> Tensor:  # type: ignore[override]
        """``[B, K, T_pred, 2]`` sampled ego positions, feet, relative to the ego's last observed position, map axes."""
        local, _, frame = self.predict_local(obs, classes, mask, plan, plan_valid, noise)
        return frame.to_map(local)


class SampledPlanStgcnn(nn.Module):
    """The plan network as one module for ONNX export: ``forward(obs, classes, mask, plan [B, P, 2],
    plan_valid [B, P], noise [B, K, C])`` -> the ego's per-frame displacements ``[B, K, T_pred, 2]``
    (feet, map axes; the runtime sums them in float64)."""

    output_kind = "displacements"

    def __init__(self, network: StgcnnPlanNetwork) -> None:
        super().__init__()
        self.network = network
        self.plan_frames = network.settings.plan_frames

    def forward(self, obs: Tensor, classes: Tensor, mask: Tensor, plan: Tensor, plan_valid: Tensor, noise: Tensor) -> Tensor:
        steps, _, frame = self.network.predict_steps(obs, classes, mask, plan, plan_valid, noise)
        return frame.vectors_to_map(steps)
