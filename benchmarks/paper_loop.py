"""The paper's training loop (abduallahmohamed/FollowMe ``train.py`` and ``model.py``), re-implemented for timing.

The same network (layer for layer, noise drawn inside the forward pass), the same per-window
tensors (displacements, first frame zero, five columns x, y and the three class flags), the same
loop: a DataLoader with batch size 1 and shuffling, 20 forward passes per window, the best-of-20
loss with its triplet term, window losses summed into one graph and an SGD step every
``batch_size`` windows. Only the device differs (the CPU instead of ``.cuda()``).
"""

from __future__ import annotations

import time

import numpy as np
import torch
from torch import nn

from followme_core.scene import Batch

SAMPLES = 20
BATCH_SIZE = 128
W_TRIP = 1e-4
LR = 1e-3


class _LocalCell(nn.Module):
    """Per-vehicle embedding: the lead's track plus noise conditions the input, then a spatial and a temporal conv."""

    def __init__(self, obs_len: int, pred_len: int) -> None:
        super().__init__()
        self.spatial = nn.Conv1d(2, 2, 3, padding=1)
        self.spatial_skip = nn.Conv1d(2, 2, 1)
        self.temporal = nn.Conv1d(obs_len, pred_len, 3, padding=1)
        self.temporal_skip = nn.Conv1d(obs_len, pred_len, 1)
        self.noise_weight = nn.Parameter(torch.randn(1))
        self.condition = nn.Conv2d(2 * obs_len, obs_len, 3, padding=1)
        self.normal = torch.distributions.MultivariateNormal(torch.zeros(2), torch.eye(2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x [1, T_obs, N, 5] -> [1, T_pred, N, 2]
        lead = x[:, :, 1:2, :2]
        noise = self.normal.sample((1,)).view(1, 1, 1, 2).repeat(1, lead.shape[1], 1, 1)
        condition = torch.relu(self.condition(torch.cat((lead, noise), dim=1)))
        v = (x[..., :2] + self.noise_weight * condition).permute(0, 2, 3, 1).squeeze(0)  # [N, 2, T_obs]
        v = torch.relu(self.spatial(v)) + self.spatial_skip(v)
        v = v.permute(0, 2, 1)  # [N, T_obs, 2]
        v = self.temporal(v) + self.temporal_skip(v)
        return v.permute(1, 0, 2).unsqueeze(0)


class _Fusion(nn.Module):
    """Gated contributions of the other vehicles' embeddings added to the ego's."""

    def __init__(self, obs_len: int, pred_len: int) -> None:
        super().__init__()
        self.embed = nn.Conv2d(5, 2, 3, padding=1)
        self.fuse = nn.Conv2d(obs_len + pred_len, pred_len, 3, padding=1)

    def forward(self, x: torch.Tensor, local: torch.Tensor) -> torch.Tensor:  # -> [1, T_pred, 2]
        local = local.permute(0, 1, 3, 2)  # [1, T_pred, 2, N]
        embedded = torch.relu(self.embed(x.permute(0, 3, 1, 2))).permute(0, 2, 1, 3)  # [1, T_obs, 2, N]
        gate = torch.sigmoid(self.fuse(torch.cat((local, embedded), dim=1))).unsqueeze(-2)[..., 1:]
        others = local.unsqueeze(-2)[..., 1:].transpose(-1, -2)
        return local[..., 0] + torch.matmul(gate, others).squeeze(-1).squeeze(-1)


class PaperStgcnn(nn.Module):
    def __init__(self, obs_len: int, pred_len: int) -> None:
        super().__init__()
        self.local = _LocalCell(obs_len, pred_len)
        self.fusion = _Fusion(obs_len, pred_len)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fusion(x, self.local(x))


def paper_tensors(windows: Batch) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per window, the paper's ``robs [T_obs, N, 5]`` and ``rpred [T_pred, 1, 5]``: displacements, first frame zero."""
    tensors = []
    for i in range(len(windows)):
        rows = np.flatnonzero(windows.mask[i])
        ego = np.concatenate([windows.obs[i][-1:, 0], windows.future[i]])  # last observed, then future positions
        obs = np.zeros((windows.obs.shape[1], len(rows), 5), np.float32)
        obs[1:, :, :2] = np.diff(windows.obs[i][:, rows], axis=0)
        obs[:, :, 2:] = np.eye(3)[windows.classes[i][rows]]
        future = np.zeros((windows.pred_len, 1, 5), np.float32)
        future[:, 0, :2] = np.diff(ego, axis=0)
        tensors.append((torch.from_numpy(obs), torch.from_numpy(future)))
    return tensors


class _Windows(torch.utils.data.Dataset):
    def __init__(self, tensors: list[tuple[torch.Tensor, torch.Tensor]]) -> None:
        self.tensors = tensors

    def __len__(self) -> int:
        return len(self.tensors)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self.tensors[index]


def _loss(model_futures: torch.Tensor, truth: torch.Tensor, pred_len: int, log: dict[str, float]) -> torch.Tensor:
    error = ((model_futures - truth) ** 2).sum(dim=(-1, -2))
    order = torch.sort(error).indices
    mse = nn.functional.mse_loss
    triplet = mse(model_futures[order[0]], model_futures[order[1]]) - mse(model_futures[order[0]], model_futures[order[-1]])
    best = error.min() / (pred_len * 2)
    total = best + W_TRIP * triplet
    log["traj"] += best.item()
    log["trip"] += triplet.item()
    log["total"] += total.item()
    return total


def time_paper_loop(windows: Batch, seed: int = 0, batch_size: int = BATCH_SIZE) -> float:
    """Seconds for the paper's loop over ``windows`` (one epoch of them, validation not included)."""
    torch.manual_seed(seed)
    model = PaperStgcnn(windows.obs.shape[1], windows.pred_len)
    optimizer = torch.optim.SGD(model.parameters(), lr=LR)
    loader = torch.utils.data.DataLoader(_Windows(paper_tensors(windows)), batch_size=1, shuffle=True, num_workers=0)
    log = {"traj": 0.0, "trip": 0.0, "total": 0.0}
    model.train()
    started = time.perf_counter()
    batch_loss: torch.Tensor | float = 0.0
    for count, (obs, future) in enumerate(loader):
        optimizer.zero_grad()
        futures = torch.cat([model(obs) for _ in range(SAMPLES)], dim=0)
        batch_loss = batch_loss + _loss(futures, future.squeeze(2)[..., :2], windows.pred_len, log)
        if count % batch_size == 0 and count != 0:  # as the paper's: the first step after batch_size + 1 windows
            batch_loss = batch_loss / batch_size
            batch_loss.backward()
            optimizer.step()
            batch_loss = 0.0
    return time.perf_counter() - started
