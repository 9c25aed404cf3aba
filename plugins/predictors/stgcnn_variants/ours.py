"""``ours``: FollowMe-STGCNN in the ego's frame, with normalised inputs and an output head.

An ego-centred frame rotated to the ego's heading; inputs are displacements (in units of 5 ft)
and positions relative to the ego (in units of 100 ft); a 16-channel embedding and an MLP head
predict residuals over the ego's last observed displacement (constant velocity); class and
fusion CNNs one vehicle row wide, so the other vehicles are a set; the noise enters the ego's
input only, so the others are embedded once instead of K times.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

from followme_plugins.predictors.stgcnn_network import ModelFrame, StgcnnNetwork

if TYPE_CHECKING:
    from followme_plugins.predictors.stgcnn import NetworkSettings

#: Feet per unit of displacement inputs and outputs, and of relative-position inputs.
DISPLACEMENT_SCALE_FT = 5.0
POSITION_SCALE_FT = 100.0
#: Width of the output MLP from the ego's embedding.
HEAD_HIDDEN = 32


class Network(StgcnnNetwork):
    input_channels = 4
    hidden = 16
    vehicle_kernel = 1
    displacement_unit_ft = DISPLACEMENT_SCALE_FT

    def __init__(self, settings: NetworkSettings) -> None:
        super().__init__(settings)
        self.head = nn.Sequential(nn.Linear(self.hidden, HEAD_HIDDEN), nn.ReLU(), nn.Linear(HEAD_HIDDEN, 2))

    def frame(self, obs: Tensor) -> ModelFrame:
        return ModelFrame.of(obs[:, :, 0], rotate=True)

    def features(self, obs: Tensor, frame: ModelFrame, mask: Tensor) -> Tensor:
        local = frame.to_local(obs)
        displacement = self.displacement_features(local) / DISPLACEMENT_SCALE_FT
        return torch.cat([displacement, local / POSITION_SCALE_FT], -1) * mask[:, None, :, None]

    def observed_ego(self, feats: Tensor) -> Tensor:
        """The ego's observed positions ``[B, T_obs, 2]`` (feet, model frame, relative to its last) in ``feats``."""
        return feats[:, :, 0, 2:4] * POSITION_SCALE_FT

    def embed_conditioned(self, feats: Tensor, condition: Tensor, class_emb: Tensor, mask: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        # The others' embeddings and (with a one-row kernel) weights do not see the noise: computed once, not K times.
        embedding = self.embed(feats[:, None], mask)  # [B, 1, N, T_pred, H]
        ego = self.embed(feats[:, None, :, :1] + condition, mask[:, :1])[:, :, 0]
        return ego, embedding, self.fusion_weights(embedding, class_emb, mask)

    def displacements(self, ego: Tensor, feats: Tensor) -> Tensor:
        return self.head_displacements(self.head[0](ego), feats)

    def head_displacements(self, hidden: Tensor, feats: Tensor) -> Tensor:
        """The head after its first layer, on ``hidden [B, ..., T_pred, HEAD_HIDDEN]``, as displacements in feet
        ``[B, ..., T_pred, 2]``: a residual over the ego's last observed displacement in ``feats`` (constant velocity).

        The last layer's bias and that displacement are added as one ``[B, 1.., T_pred, 2]`` tensor: ONNX
        Runtime adds a tensor broadcast along the last two axes element by element (at 100 candidate
        plans, the bias and the displacement took 10 ms of a 47 ms graph that way, by its profiler)."""
        last = self.head[2]
        offset = feats[:, -1, 0, :2] + last.bias  # [B, 2]
        frames = hidden.shape[-2]
        offset = offset[:, None].expand(-1, frames, -1).reshape(offset.shape[0], *([1] * (hidden.ndim - 3)), frames, 2)
        return (torch.relu(hidden) @ last.weight.T + offset) * DISPLACEMENT_SCALE_FT
