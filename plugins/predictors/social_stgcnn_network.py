"""The Social-STGCNN network (Mohamed et al., CVPR 2020) in torch, batched over padded windows.

Imported only when a model is built, trained or loaded. Shapes: B windows, N agents (padding
after the real ones, ``mask [B, N]``), T_obs observed and T_pred predicted steps. Positions and
displacements are in the data set's unit (metres for ETH/UCY, feet for FollowMe).

Faithful to the authors' code, which produced the published numbers, where it differs from the
paper: the graph is normalised as a Laplacian of the kernel plus self-loops, and the tensors
between the ST-GCNN and the TXP-CNN are reshaped (``view``), not transposed. Padding is
exact: padded agents are isolated in the graph, left out of the normalisation statistics and
zeroed before every convolution that spans agents, so a window gives what it gives alone.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from followme_core.errors import OptionError
from followme_plugins.predictors.social_stgcnn import NORMALIZATIONS, SocialStgcnnSettings

#: The authors clamp the density at 1e-20, so one step of one agent costs at most this many nats.
MAX_STEP_NLL = -math.log(1e-20)
#: Keeps 1 - rho^2 positive where tanh saturates in float32.
MIN_ONE_MINUS_RHO2 = 1e-6
#: Mean x, y, log std x, y and the pre-tanh correlation of each step's displacement.
GAUSSIAN_PARAMS = 5
#: Bound on the log std (network units): exp stays finite in float32, so no inf reaches the loss or its gradient.
LOG_STD_LIMIT = 20.0


def displacements(obs: Tensor) -> Tensor:
    """Per-step displacements ``[B, T, N, 2]`` of positions ``obs [B, T, N, 2]``; the first step's is 0."""
    # Slices rather than torch.diff, which the ONNX exporter lacks.
    return obs - torch.cat([obs[:, :1], obs[:, :-1]], dim=1)


def adjacency(velocity: Tensor, mask: Tensor, normalization: str = "laplacian") -> Tensor:
    """The per-step graphs ``[B, T, N, N]`` of displacements ``velocity [B, T, N, 2]``.

    The kernel is 1 / ||v_i - v_j|| between real agents, 0 on the diagonal and between
    coincident vectors; self-loops of weight 1 are added to real agents, W = A + I, D its row
    sums. ``laplacian`` (the authors' code, networkx's normalised Laplacian):
    D^-1/2 (D - W) D^-1/2; ``symmetric`` (the paper's formula): D^-1/2 W D^-1/2. An agent of
    degree 0 (only padding has none) gets a zero row and column, as networkx does.
    """
    if normalization not in NORMALIZATIONS:
        raise OptionError(f"normalization: {normalization!r} is not one of {', '.join(NORMALIZATIONS)}")
    distance = torch.linalg.vector_norm(velocity[:, :, :, None] - velocity[:, :, None, :], dim=-1)
    kernel = torch.where(distance > 0, 1.0 / distance.clamp_min(1e-30), torch.zeros_like(distance))
    pair = (mask[:, :, None] * mask[:, None, :])[:, None]  # [B, 1, N, N]
    eye = torch.eye(velocity.shape[2], dtype=velocity.dtype, device=velocity.device)
    weights = (kernel * (1 - eye) + eye) * pair
    degree = weights.sum(-1)  # [B, T, N]
    inv_sqrt = torch.where(degree > 0, degree.clamp_min(1e-30).rsqrt(), torch.zeros_like(degree))
    if normalization == "laplacian":
        weights = degree[..., None] * eye - weights
    return inv_sqrt[..., :, None] * weights * inv_sqrt[..., None, :]


class MaskedBatchNorm(nn.Module):
    """BatchNorm2d over ``[B, C, T, N]`` whose statistics count only real agents (``mask [B, 1, 1, N]``)."""

    def __init__(self, channels: int, momentum: float = 0.1, eps: float = 1e-5) -> None:
        super().__init__()
        self.momentum, self.eps = momentum, eps
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))
        self.register_buffer("running_mean", torch.zeros(channels))
        self.register_buffer("running_var", torch.ones(channels))

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        if self.training:
            count = (mask.sum() * x.shape[2]).clamp_min(2)
            mean = (x * mask).sum((0, 2, 3)) / count
            var = ((x - mean[:, None, None]) ** 2 * mask).sum((0, 2, 3)) / count
            with torch.no_grad():
                self.running_mean.lerp_(mean, self.momentum)
                self.running_var.lerp_(var * count / (count - 1), self.momentum)
        else:
            mean, var = self.running_mean, self.running_var
        scale = self.weight / torch.sqrt(var + self.eps)
        return (x - mean[:, None, None]) * scale[:, None, None] + self.bias[:, None, None]


class StGcnLayer(nn.Module):
    """Graph convolution (1x1 conv, then A), temporal convolution over steps, residual, PReLU."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int) -> None:
        super().__init__()
        self.gcn = nn.Conv2d(in_channels, out_channels, 1)
        self.norm_in = MaskedBatchNorm(out_channels)
        self.prelu_in = nn.PReLU()
        self.tcn = nn.Conv2d(out_channels, out_channels, (kernel_size, 1), padding=((kernel_size - 1) // 2, 0))
        self.norm_out = MaskedBatchNorm(out_channels)
        self.residual = nn.Conv2d(in_channels, out_channels, 1)
        self.norm_residual = MaskedBatchNorm(out_channels)
        self.prelu_out = nn.PReLU()

    def forward(self, x: Tensor, graph: Tensor, mask: Tensor) -> Tensor:
        """``x [B, C_in, T, N]``, ``graph [B, T, N, N]``, ``mask [B, 1, 1, N]`` -> ``[B, C_out, T, N]``."""
        residual = self.norm_residual(self.residual(x), mask)
        x = torch.einsum("bctv,btvw->bctw", self.gcn(x), graph)
        x = self.norm_out(self.tcn(self.prelu_in(self.norm_in(x, mask))), mask)
        return self.prelu_out(x + residual)


class SocialStgcnnNetwork(nn.Module):
    """One ST-GCNN layer, then a TXP-CNN over steps; a bivariate Gaussian per agent and future step."""

    def __init__(self, settings: SocialStgcnnSettings) -> None:
        super().__init__()
        self.settings = s = settings
        self.stgcn = StGcnLayer(2, GAUSSIAN_PARAMS, s.kernel_size)
        self.txp_first = nn.Conv2d(s.obs_len, s.pred_len, 3, padding=1)
        self.txp_residual = nn.ModuleList(nn.Conv2d(s.pred_len, s.pred_len, 3, padding=1) for _ in range(s.txp_layers - 2))
        self.txp_prelus = nn.ModuleList(nn.PReLU() for _ in range(s.txp_layers - 1))
        self.txp_out = nn.Conv2d(s.pred_len, s.pred_len, 3, padding=1)

    def forward(self, obs: Tensor, mask: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Per-step displacement Gaussians of every agent from ``obs [B, T_obs, N, 2]`` and ``mask [B, N]`` (float).

        Returns mean ``[B, T_pred, N, 2]`` and std ``[B, T_pred, N, 2]`` of each step's
        displacement (data units; the first step relative to the last observed position), and
        the x-y correlation ``[B, T_pred, N]``.
        """
        s = self.settings
        velocity = displacements(obs) * mask[:, None, :, None] / s.displacement_scale
        graph = adjacency(velocity, mask, s.normalization)
        agents = mask[:, None, None, :]  # [B, 1, 1, N]
        x = self.stgcn(velocity.permute(0, 3, 1, 2), graph, agents) * agents  # [B, 5, T_obs, N]
        batch, channels, steps, num = x.shape
        # The authors' view: memory order kept, so "steps" and "channels" below are interleaved.
        x = x.reshape(batch, steps, channels, num)
        x = self.txp_prelus[0](self.txp_first(x)) * agents
        for conv, prelu in zip(self.txp_residual, self.txp_prelus[1:]):
            x = prelu(conv(x)) * agents + x
        x = self.txp_out(x) * agents
        x = x.reshape(batch, channels, s.pred_len, num).permute(0, 2, 3, 1)  # [B, T_pred, N, 5]
        mean = x[..., :2] * s.displacement_scale
        std = torch.exp(x[..., 2:4].clamp(-LOG_STD_LIMIT, LOG_STD_LIMIT)) * s.displacement_scale
        return mean, std, torch.tanh(x[..., 4])


def bivariate_nll(target: Tensor, mean: Tensor, std: Tensor, corr: Tensor) -> Tensor:
    """Negative log-density (nats) of ``target [..., 2]`` under N(mean [..., 2], std [..., 2], corr [...]); shape ``[...]``.

    Capped at MAX_STEP_NLL, the authors' clamp of the density at 1e-20.
    """
    error = (target - mean) / std
    one_minus_rho2 = (1 - corr**2).clamp_min(MIN_ONE_MINUS_RHO2)
    z = error[..., 0] ** 2 + error[..., 1] ** 2 - 2 * corr * error[..., 0] * error[..., 1]
    nll = z / (2 * one_minus_rho2) + math.log(2 * math.pi) + torch.log(std).sum(-1) + 0.5 * torch.log(one_minus_rho2)
    return nll.clamp(max=MAX_STEP_NLL)


def window_nll(target: Tensor, mean: Tensor, std: Tensor, corr: Tensor, known: Tensor) -> Tensor:
    """The authors' batch loss: per window the mean bivariate NLL over steps and agents whose future is
    ``known [B, N]``, then the mean over windows that have any.

    ``target``, ``mean`` and ``std`` are ``[B, T, N, 2]``, ``corr`` ``[B, T, N]``. Only known agents
    are evaluated at all: an unknown agent's extreme outputs would otherwise reach the gradient as
    0 x inf = NaN, however masked.
    """
    window, agent = known.nonzero(as_tuple=True)
    nll = bivariate_nll(target[window, :, agent], mean[window, :, agent], std[window, :, agent], corr[window, :, agent])  # [M, T]
    total = torch.zeros(known.shape[0], dtype=nll.dtype, device=nll.device).index_add(0, window, nll.mean(1))
    counts = known.sum(1)
    has_any = counts > 0
    return (total[has_any] / counts[has_any]).mean()


class SampledSocialStgcnn(nn.Module):
    """The network and the ``bivariate-gaussian`` sampler in one module, for ONNX export.

    ``forward(obs [B, T_obs, N, 2], mask [B, N], noise [B, K, T_pred, 2])`` -> row 0's
    per-step displacements ``[B, K, T_pred, 2]`` (data units; the runtime sums them in float64,
    as 80 float32 partial sums of ~5 ft steps would drift by more than 1e-4 ft).
    """

    output_kind = "displacements"

    def __init__(self, network: SocialStgcnnNetwork) -> None:
        super().__init__()
        self.network = network

    def forward(self, obs: Tensor, mask: Tensor, noise: Tensor) -> Tensor:
        mean, std, corr = self.network(obs, mask)
        mean, std, corr = mean[:, None, :, 0], std[:, None, :, 0], corr[:, None, :, 0]  # [B, 1, T, ...]
        dx = mean[..., 0] + std[..., 0] * noise[..., 0]
        dy = mean[..., 1] + std[..., 1] * (corr * noise[..., 0] + torch.sqrt(1 - corr**2) * noise[..., 1])
        return torch.stack([dx, dy], dim=-1)
