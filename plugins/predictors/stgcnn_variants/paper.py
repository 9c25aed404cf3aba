"""``paper``: FollowMe-STGCNN as the paper's model.py and dataset.py build it.

The map's axes, per-frame displacements in feet as the only input, a 2-channel embedding that
is itself the displacement, the noise added to every vehicle's input, class and fusion CNNs
three vehicle rows wide (so the result depends on the rows' order), a 3x3 noise kernel, and no
classes at the first observed frame (the paper's data loader zeroes that whole frame).
"""

from __future__ import annotations

import torch
from torch import Tensor

from followme_plugins.predictors.stgcnn_network import ModelFrame, StgcnnNetwork


class Network(StgcnnNetwork):
    input_channels = 2
    hidden = 2
    vehicle_kernel = 3
    #: The paper's 3x3 kernel: its outer rows never meet data but triple the fan-in that scales
    #: PyTorch's initial weights (a one-row kernel is the same map, initialised sqrt(3) times larger).
    noise_kernel_rows = 3

    def frame(self, obs: Tensor) -> ModelFrame:
        return ModelFrame.of(obs[:, :, 0], rotate=False)

    def features(self, obs: Tensor, frame: ModelFrame, mask: Tensor) -> Tensor:
        return self.displacement_features(frame.to_local(obs)) * mask[:, None, :, None]

    def class_onehot(self, feats: Tensor, classes: Tensor, mask: Tensor) -> Tensor:
        onehot = super().class_onehot(feats, classes, mask)
        return torch.cat([torch.zeros_like(onehot[:, :1]), onehot[:, 1:]], 1)

    def embed_conditioned(self, feats: Tensor, condition: Tensor, class_emb: Tensor, mask: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        embedding = self.embed(feats[:, None] + condition, mask)  # [B, K, N, T_pred, H]
        return embedding[:, :, 0], embedding, self.fusion_weights(embedding, class_emb, mask)

    def displacements(self, ego: Tensor, feats: Tensor) -> Tensor:
        return ego
