"""Social-STGCNN (Mohamed et al., CVPR 2020): a spatio-temporal graph CNN giving each agent a
bivariate Gaussian per future step; the paper's second baseline.

Importing this module is cheap: torch is imported only when a network is built, loaded or run
(``social_stgcnn_network``), so ``followme plugins`` and ``followme --help`` never load it.
Units are the data set's: feet for FollowMe, metres for ETH/UCY.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from followme_core import Batch, OptionError, ValueCheckError, hookimpl
from followme_core.interfaces import ExportablePredictor, SamplingPredictor
from followme_core.train.network_predictor import NetworkPredictor
from followme_plugins.samplers.bivariate_gaussian import BivariateGaussianForecast

if TYPE_CHECKING:
    import torch

    from followme_plugins.predictors.social_stgcnn_network import SocialStgcnnNetwork

FORMAT = "followme-social-stgcnn/1"
#: ``laplacian``: the authors' code (networkx's normalised Laplacian), which gave the published numbers; ``symmetric``: the paper's formula.
NORMALIZATIONS = ("laplacian", "symmetric")


@dataclass(frozen=True)
class SocialStgcnnSettings:
    """What fixes the network's shape and input conventions (JSON-ready).

    Attributes:
        pred_len: T_pred, predicted steps.
        obs_len: T_obs, observed steps.
        normalization: of the adjacency, one of NORMALIZATIONS.
        kernel_size: steps the ST-GCNN's temporal convolution spans.
        txp_layers: convolutions of the TXP-CNN (first, residual ones, output); the authors' 5.
        displacement_scale: data units (m or ft) per network unit of displacement; 1 is the authors'.
    """

    pred_len: int
    obs_len: int = 8
    normalization: str = "laplacian"
    kernel_size: int = 3
    txp_layers: int = 5
    displacement_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.normalization not in NORMALIZATIONS:
            raise OptionError(f"normalization: {self.normalization!r} is not one of {', '.join(NORMALIZATIONS)}")
        if self.kernel_size % 2 != 1 or self.txp_layers < 2 or min(self.pred_len, self.obs_len - 1) < 1 or self.displacement_scale <= 0:
            raise OptionError(
                f"social-stgcnn settings: need an odd kernel_size, txp_layers >= 2, pred_len >= 1, obs_len >= 2, "
                f"displacement_scale > 0; got {self}"
            )


def network_inputs(batch: Batch) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """``obs [B, T_obs, N, 2]`` float32 relative to row 0's last observed position, ``mask [B, N]`` float32, and that origin ``[B, 2]`` (float64).

    Shifting first keeps float32 precise on map coordinates of thousands of feet; the network
    sees displacements only, so the shift changes nothing else.
    """
    import torch

    if (batch.mask[:, 1:] & ~batch.mask[:, :-1]).any():
        raise ValueCheckError("mask: social-stgcnn needs the padded rows after the real ones (its TXP-CNN slides over rows)")
    origin = batch.last_ego_position
    obs = np.where(batch.mask[:, None, :, None], batch.obs - origin[:, None, None], 0.0)
    return torch.from_numpy(obs.astype(np.float32)), torch.from_numpy(batch.mask.astype(np.float32)), origin


class SocialStgcnnPredictor(NetworkPredictor, SamplingPredictor, ExportablePredictor):
    """Social-STGCNN; K samples drawn from row 0's per-step Gaussians by the ``bivariate-gaussian`` sampler.

    Untrained until ``build`` (the trainer calls it) or ``load``.
    """

    name = "social-stgcnn"
    sampler_name = "bivariate-gaussian"
    default_trainer = "nll"
    checkpoint_stem = "social_stgcnn"
    checkpoint_format = FORMAT
    settings_type = SocialStgcnnSettings

    def network_type(self, settings: SocialStgcnnSettings) -> type[SocialStgcnnNetwork]:
        from followme_plugins.predictors.social_stgcnn_network import SocialStgcnnNetwork

        return SocialStgcnnNetwork

    def forecast(self, batch: Batch) -> BivariateGaussianForecast:
        """Row 0's per-step displacement Gaussians (data units)."""
        import torch

        self.check_lengths(batch.obs_len, batch.pred_len)
        obs, mask, origin = network_inputs(batch)
        network = self.network
        network.eval()
        with torch.no_grad():
            mean, std, corr = network(obs, mask)
        return BivariateGaussianForecast(
            origin, mean[:, :, 0].double().numpy(), std[:, :, 0].double().numpy(), corr[:, :, 0].double().numpy()
        )

    def noise_dims(self, pred_len: int) -> tuple[int, ...]:
        """Per-sample noise the ``bivariate-gaussian`` sampler draws: two standard normals per step."""
        return (pred_len, 2)

    def export_module(self, obs_len: int, pred_len: int) -> torch.nn.Module:
        """A torch module ``(obs, mask, noise) -> future`` equal to ``forecast`` then sampling (followme_core.runtime's contract).

        The adjacency is computed inside the module, so the exported graph needs no preprocessing
        beyond the runtime's origin shift.
        """
        from followme_plugins.predictors.social_stgcnn_network import SampledSocialStgcnn

        self.check_lengths(obs_len, pred_len)
        return SampledSocialStgcnn(self.network).eval()


@hookimpl
def register_predictors(register):
    register(
        "social-stgcnn",
        SocialStgcnnPredictor,
        description="Social-STGCNN, per-step bivariate Gaussians; train with `followme train --predictor social-stgcnn`",
    )
