"""FollowMe-STGCNN given the lead's plan: the ``default`` variant's inputs plus the lead's planned
space-time trajectory, encoded in the ego's frame (variant ``plan``, ``stgcnn_variants/plan.py``).

Importing this module is cheap: torch is imported only when a network is built, loaded or run.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from followme_core import Batch, OptionError, hookimpl
from followme_core.sample_spread import check_lateral_scale, check_route_snap
from followme_plugins.predictors.stgcnn import NetworkSettings, OutputSetting, StgcnnPredictor, centred, network_inputs, window_noise

if TYPE_CHECKING:
    import torch

    from followme_core import LeadPlan, Scene

FORMAT = "followme-stgcnn-plan/1"


@dataclass(frozen=True)
class PlanNetworkSettings(NetworkSettings):
    """``NetworkSettings`` of a network that reads the lead's plan (JSON-ready).

    Attributes:
        plan_first_frame: the plan's first frame relative to the ego's last observed one (<= 0;
            ``LeadPlan.first_frame`` of the data the model was trained on).
        lateral_head: whether the network has a lateral head, which moves the line its samples are
            snapped towards across the lead's path (``stgcnn_variants.plan.LateralHead``).
    """

    plan_first_frame: int = 0
    lateral_head: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.plan_first_frame > 0:
            raise OptionError(
                f"plan_first_frame: must be 0 or negative (frames before the ego's last observed one), got {self.plan_first_frame}"
            )
        if not isinstance(self.lateral_head, bool):
            raise OptionError(f"lateral_head: must be true or false, got {self.lateral_head!r}")

    @property
    def plan_frames(self) -> int:
        """P: plan frames from ``plan_first_frame`` through ``pred_len``."""
        return self.pred_len - self.plan_first_frame + 1


def required_plan(predictor_name: str, batch: Batch) -> LeadPlan:
    """``batch.lead_plan``, or a one-line OptionError when the windows carry none."""
    if batch.lead_plan is None:
        raise OptionError(f"predictor {predictor_name!r} needs the lead's plan (space-time), which these windows do not carry")
    return batch.lead_plan


def plan_inputs(plan: LeadPlan, batch: Batch, settings: PlanNetworkSettings) -> tuple[torch.Tensor, torch.Tensor]:
    """``plan [B, P, 2]`` float32 feet relative to the last observed ego position of ``batch``'s windows (one
    per plan, or one for all; map axes, subtracted in float64) and ``plan_valid [B, P]`` float32."""
    import torch

    if plan.first_frame != settings.plan_first_frame or plan.positions.shape[1] != settings.plan_frames:
        raise OptionError(
            f"lead plan: the model reads plans from frame {settings.plan_first_frame} ({settings.plan_frames} frames), "
            f"these start at frame {plan.first_frame} ({plan.positions.shape[1]} frames)"
        )
    return (
        torch.from_numpy(centred(plan.positions, batch).astype(np.float32)),
        torch.from_numpy(plan.valid.astype(np.float32)),
    )


class StgcnnPlanPredictor(StgcnnPredictor):
    """FollowMe-STGCNN that also reads the lead's planned space-time trajectory; trained by IMLE (recipes ``plan``, ``plan-finetune``)."""

    name = "stgcnn-plan"
    plan_form = "space-time"
    checkpoint_stem = "stgcnn-plan"
    checkpoint_format = FORMAT
    settings_type = PlanNetworkSettings
    variants: ClassVar[Mapping[str, str]] = {"plan": "followme_plugins.predictors.stgcnn_variants.plan"}
    #: The paper's published checkpoints are plan-free: they import as ``stgcnn``, not as this.
    import_sources: ClassVar[Mapping[str, str]] = {}

    @classmethod
    def settings_from_record(cls, network: dict[str, Any]) -> PlanNetworkSettings:
        return PlanNetworkSettings(**network)

    route_snap = OutputSetting(
        check_route_snap,
        0.0,
        "How far (0 to 1) the samples' mean offset across the lead's path moves onto the route-follow line, "
        "moved by the lateral head's offset where the network has one (``stgcnn_variants.plan.Network.route_line``; "
        "0: as trained; ``followme calibrate`` chooses it).",
    )
    lateral_scale = OutputSetting(
        check_lateral_scale,
        1.0,
        "The factor on the samples' spread across the route-follow line (1: as trained; ``followme calibrate`` chooses it).",
    )

    def samples_and_route_lines(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What ``followme calibrate`` moves across the lead's path: the ``predict`` samples ``[B, K, T_pred, 2]``
        without that move (at the sample spread), and the line they are snapped towards near their mean
        (route-follow's, moved by the lateral head where there is one), points ``[B, T_pred, 2]`` and the
        path's unit left normals there ``[B, T_pred, 2]`` (feet, map frame; ``stgcnn_variants.plan.Network.route_line``)."""
        import torch

        self.check_lengths(batch.obs_len, batch.pred_len)
        network = self.network
        network.eval()
        with torch.no_grad():
            noise = window_noise(batch, num_samples, network.input_channels, seed)
            samples, line, normal = network.samples_and_route_lines(*network.batch_inputs(batch), noise)
        origin = batch.last_ego_position
        return samples.double().numpy() + origin[:, None, None], line.double().numpy() + origin[:, None], normal.double().numpy()

    def network_settings(self, variant: str, batch: Batch) -> PlanNetworkSettings:
        """As ``StgcnnPredictor.network_settings``, reading plans from the first frame of ``batch``'s."""
        return PlanNetworkSettings(variant, batch.pred_len, batch.obs_len, required_plan(self.name, batch).first_frame)

    def export_module(self, obs_len: int, pred_len: int) -> torch.nn.Module:
        """A torch module ``(obs, classes, mask, plan, plan_valid, noise) -> displacements`` equal to ``predict``."""
        from followme_plugins.predictors.stgcnn_variants.plan import SampledPlanStgcnn

        self.check_lengths(obs_len, pred_len)
        return SampledPlanStgcnn(self.network).eval()

    def candidates_module(self, obs_len: int, pred_len: int) -> torch.nn.Module:
        """A torch module ``(obs, classes, mask, plan [B, C, P, 2], plan_valid [B, C, P], noise) -> displacements
        [B, C, K, T_pred, 2]`` equal to ``predict_plans`` (the card's ``candidates`` graph)."""
        from followme_plugins.predictors.stgcnn_variants.plan import CandidatePlanStgcnn

        self.check_lengths(obs_len, pred_len)
        return CandidatePlanStgcnn(self.network).eval()

    def predict_plans(self, scene: Scene, plans: LeadPlan, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        """``predict`` of ``Batch.for_plans(scene, plans)`` (``[C, K, T_pred, 2]`` feet), running the scene's
        part of the network once and the plan encoder and head per plan (``Network.candidate_steps``)."""
        import torch

        batch = Batch.from_scenes([replace(scene, future=None, lead_plan=None, lead_future=None)], plans.pred_len)
        self.check_lengths(batch.obs_len, batch.pred_len)
        network = self.network
        network.eval()
        with torch.no_grad():
            plan, valid = plan_inputs(plans, batch, network.settings)
            noise = window_noise(batch, num_samples, network.input_channels, seed)
            steps, _, frame = network.candidate_steps(network.fuse(*network_inputs(batch), noise), plan[None], valid[None])
            positions = frame.to_map(torch.cumsum(steps, 3))
        return positions[0].double().numpy() + batch.last_ego_position[:, None, None]


@hookimpl
def register_predictors(register):
    register(
        "stgcnn-plan",
        StgcnnPlanPredictor,
        description="FollowMe-STGCNN given the lead's plan (space-time); train with `followme train --predictor stgcnn-plan`",
    )
