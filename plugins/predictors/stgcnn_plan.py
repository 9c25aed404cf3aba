"""FollowMe-STGCNN given the lead's plan: the ``default`` variant's inputs plus the lead's planned
space-time trajectory, encoded in the ego's frame (``stgcnn_plan_network``).

Importing this module is cheap: torch is imported only when a network is built, loaded or run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from followme_core import Batch, OptionError, hookimpl
from followme_plugins.predictors.stgcnn import NetworkSettings, StgcnnPredictor, centred

if TYPE_CHECKING:
    import torch

    from followme_core import LeadPlan
    from followme_plugins.predictors.stgcnn_plan_network import StgcnnPlanNetwork

FORMAT = "followme-stgcnn-plan/1"


@dataclass(frozen=True)
class PlanNetworkSettings(NetworkSettings):
    """``NetworkSettings`` plus the plan encoder's (JSON-ready).

    Attributes:
        plan_first_frame: the plan's first frame relative to the ego's last observed one (<= 0;
            ``LeadPlan.first_frame`` of the data the model was trained on).
        plan_stride: the encoder reads every this many plan frames, counted back from the last.
        plan_channels: channels of the encoder's CNN over the kept frames.
        plan_hidden: width of the encoder's MLP.
        plan_features: F, plan features per predicted frame, read by the output head.
        plan_scale_ft: feet per unit of the plan's positions.
    """

    plan_first_frame: int = 0
    plan_stride: int = 5
    plan_channels: int = 8
    plan_hidden: int = 64
    plan_features: int = 8
    plan_scale_ft: float = 100.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.plan_first_frame > 0:
            raise OptionError(f"plan_first_frame: must be 0 or negative (frames before the ego's last observed one), got {self.plan_first_frame}")
        if min(self.plan_stride, self.plan_channels, self.plan_hidden, self.plan_features) < 1:
            raise OptionError(f"plan settings: stride, channels, hidden and features must be >= 1, got {self}")
        if self.head_hidden < 1:
            raise OptionError("head_hidden: the plan network reads the plan in its output head, so head_hidden must be >= 1")

    @property
    def plan_frames(self) -> int:
        """P: plan frames from ``plan_first_frame`` through ``pred_len``."""
        return self.pred_len - self.plan_first_frame + 1

    @property
    def plan_kept_frames(self) -> tuple[int, ...]:
        """Indices into the P plan frames that the encoder reads: every ``plan_stride``-th, the last included."""
        return tuple(range(self.plan_frames - 1, -1, -self.plan_stride))[::-1]


def required_plan(predictor_name: str, batch: Batch) -> LeadPlan:
    """``batch.lead_plan``, or a one-line OptionError when the windows carry none."""
    plan = getattr(batch, "lead_plan", None)
    if plan is None:
        raise OptionError(f"predictor {predictor_name!r} needs the lead's plan (space-time), which these windows do not carry")
    return plan


def plan_inputs(batch: Batch, settings: PlanNetworkSettings) -> tuple[torch.Tensor, torch.Tensor]:
    """``plan [B, P, 2]`` float32 feet relative to each window's last observed ego position (map
    axes, subtracted in float64) and ``plan_valid [B, P]`` float32 of ``batch.lead_plan``."""
    import torch

    plan = required_plan(StgcnnPlanPredictor.name, batch)
    if plan.first_frame != settings.plan_first_frame or plan.positions.shape[1] != settings.plan_frames:
        raise OptionError(f"lead plan: the model reads plans from frame {settings.plan_first_frame} ({settings.plan_frames} frames), "
                          f"these start at frame {plan.first_frame} ({plan.positions.shape[1]} frames)")
    return (
        torch.from_numpy(centred(plan.positions, batch).astype(np.float32)),
        torch.from_numpy(plan.valid.astype(np.float32)),
    )


class StgcnnPlanPredictor(StgcnnPredictor):
    """FollowMe-STGCNN that also reads the lead's planned space-time trajectory; trained by IMLE (recipe ``plan``)."""

    name = "stgcnn-plan"
    plan_form = "space-time"
    checkpoint_stem = "stgcnn-plan"
    checkpoint_format = FORMAT
    settings_type = PlanNetworkSettings

    def network_type(self) -> type[StgcnnPlanNetwork]:
        from followme_plugins.predictors.stgcnn_plan_network import StgcnnPlanNetwork

        return StgcnnPlanNetwork

    def network_settings(self, batch: Batch, fields: dict[str, Any]) -> PlanNetworkSettings:
        """As ``StgcnnPredictor.network_settings``, reading plans from the first frame of ``batch``'s."""
        return super().network_settings(batch, {**fields, "plan_first_frame": required_plan(self.name, batch).first_frame})

    def export_module(self, obs_len: int, pred_len: int) -> torch.nn.Module:
        """A torch module ``(obs, classes, mask, plan, plan_valid, noise) -> displacements`` equal to ``predict``."""
        from followme_plugins.predictors.stgcnn_plan_network import SampledPlanStgcnn

        self.check_lengths(obs_len, pred_len)
        return SampledPlanStgcnn(self.network).eval()


@hookimpl
def register_predictors(register):
    register("stgcnn-plan", StgcnnPlanPredictor,
             description="FollowMe-STGCNN given the lead's plan (space-time); train with `followme train --predictor stgcnn-plan`")
