"""``plan``: ``ours`` plus the lead's planned space-time trajectory (the ``stgcnn-plan`` predictor).

Everything ``ours`` sees, and the plan: P frames (``first_frame .. pred_len`` relative to the ego's
last observed frame), of which every ``PLAN_STRIDE``-th (the last included) is rotated into the
ego's frame, scaled and zeroed where invalid, with the valid mask as a third channel; a 1-D CNN
and an MLP make ``PLAN_FEATURES`` features per predicted frame, which the output head reads beside
the ego's fused embedding. The plan features are computed once per window, not per sample: the
samples differ only by the noise entering through the ego's input, as in ``ours``. So for C
candidate plans of one window (``followme whatif``) the scene's part runs once and only the plan
encoder and the head run per candidate (``Network.candidate_steps``).

Across the lead's path, the samples can be moved relative to the line ``route-follow`` keeps (the
lead's path moved sideways by the ego's current offset from it, at each frame level with the
samples' mean, ``RouteLine``): their mean ``route_snap`` of the way onto it and their spread across it scaled by
``lateral_scale`` (``followme_core.sample_spread.across_correction``), nothing along it. Both are
neutral (0, 1) while training; ``followme calibrate`` chooses them on validation after the sample
spread, and the network applies them in every forward pass, so the ONNX graphs carry them.

A network built with a lateral head (``PlanNetworkSettings.lateral_head``) moves that line first, by
the offset across it that the head predicts drivers keep (``LateralHead``), so the snap pulls the
samples' mean towards the head's line instead. IMLE trains the one sample closest to the truth, not
a mean across the path; the head is fit after it, on the train split
(``followme_plugins.trainers.lateral_head``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

from followme_core import Batch, OptionError
from followme_core.sample_spread import across_correction, widen
from followme_plugins.predictors.stgcnn_network import FusionParts, ModelFrame, StgcnnNetwork
from followme_plugins.predictors.stgcnn_variants import ours

if TYPE_CHECKING:
    from followme_plugins.predictors.stgcnn_plan import PlanNetworkSettings

#: The encoder reads every this many plan frames (2 Hz at 10 Hz), counted back from the last.
PLAN_STRIDE = 5
#: Channels of its CNN, width of its MLP, and features per predicted frame it hands the head.
PLAN_CHANNELS = 8
PLAN_HIDDEN = 64
PLAN_FEATURES = 8
#: Feet per unit of the plan's positions.
PLAN_SCALE_FT = 100.0
#: Width of the lateral head's two hidden layers.
LATERAL_HIDDEN = 128


#: ``vector @ TO_LEFT`` turns a vector a quarter turn to the left: (x, y) -> (-y, x).
TO_LEFT = torch.tensor([[0.0, 1.0], [-1.0, 0.0]])


class Polyline:
    """Polylines ``path [M, P, 2]`` (feet; repeated points, e.g. a plan's padding or a stop, allowed),
    continued straight along their first and last directions before the start and past the end; the
    per-segment numbers are worked out once for every ``at``. A path that does not move has no
    direction: zero vectors."""

    def __init__(self, path: Tensor) -> None:
        segments = path[:, 1:] - path[:, :-1]
        length = segments.norm(dim=-1)  # [M, P - 1]
        start = torch.cumsum(length, 1) - length
        self.total = length.sum(1, keepdim=True)
        # A stop (a segment of zero length) is never the segment a point lies on: it starts "at infinity",
        # and the moving segments, whose starts strictly increase, come first in ``order``.
        self.start = torch.where(length > 1e-6, start, torch.inf)
        self.order = torch.argsort(self.start, dim=1)
        directions = segments / length.clamp_min(1e-6)[..., None]
        self.table = torch.cat([path[:, :-1], directions, start[..., None], length[..., None]], -1)  # [M, P - 1, 6]
        self.first = self._row(torch.zeros_like(self.order[:, :1]))[..., 2:4]  # [M, 1, 2]

    def _row(self, rank: Tensor) -> Tensor:
        """``table`` rows ``[M, Q, 6]`` of the moving segments of ``rank [M, Q]`` (0: the first). Gathered, so
        exact in float32, unlike a sum over every segment's share, which would carry the rounding of
        hundreds of feet into each point, differently in ONNX Runtime's kernels and torch's."""
        segment = torch.gather(self.order, 1, rank)
        return torch.gather(self.table, 1, segment[..., None].expand(*segment.shape, self.table.shape[-1]))

    def at(self, arc: Tensor) -> tuple[Tensor, Tensor]:
        """Points ``[M, Q, 2]`` at arc lengths ``arc [M, Q]`` (feet) and the path's unit direction there
        ``[M, Q, 2]`` (that of the last segment of non-zero length started at or before the point:
        before the start the first, past the end the last, which the path goes on along)."""
        inside = arc.clamp(min=0.0).minimum(self.total)
        # How many moving segments have started: counted in floats (exact below 2^24), which ONNX Runtime sums far faster than integers.
        started = (inside[..., None] >= self.start[:, None]).to(arc.dtype).sum(-1)  # [M, Q]
        picked = self._row((started - 1).clamp(min=0).long())
        base, direction, start, length = picked[..., :2], picked[..., 2:4], picked[..., 4], picked[..., 5]
        along = (inside - start).minimum(length) + arc - inside  # arc - inside: how far before the start or past the end
        return base + along[..., None] * direction, direction


@dataclass(frozen=True)
class RouteLine:
    """The line ``route-follow`` keeps across the lead's path on each candidate plan: the path offset
    by the ego's current offset from it, per predicted frame at the point level with the samples' mean
    then. ``line [B, C, T_pred, 2]`` its points (feet relative to the ego, model frame) and
    ``normal [B, C, T_pred, 2]`` the path's unit left normal there."""

    line: Tensor
    normal: Tensor

    @classmethod
    def of(cls, plans: Tensor, mean: Tensor) -> RouteLine:
        """From ``plans [B, C, P, 2]`` (feet relative to the ego, model frame, padded with their first
        valid point) and the samples' mean ``mean [B, C, T_pred, 2]`` (feet, model frame)."""
        batch, count, pred_len = mean.shape[:3]
        path = plans.flatten(0, 1)
        polyline = Polyline(path)
        left = TO_LEFT.to(path.dtype)
        ego = -path[:, :1]  # the ego, at the origin, from the path's first point
        offset = ((polyline.first @ left) * ego).sum(-1, keepdim=True)  # [B * C, 1, 1] feet left of the path
        # Where the mean's own travel takes it along the path, then one step along the path's
        # tangent to the point level with the mean (a second step changes val ADE by under 0.3%).
        target = mean.flatten(0, 1)
        travel = torch.cumsum(torch.cat([target[:, :1], target[:, 1:] - target[:, :-1]], 1).norm(dim=-1), 1)
        arc = (ego * polyline.first).sum(-1) + travel  # [B * C, T_pred]
        point, direction = polyline.at(arc)
        point, direction = polyline.at(arc + ((target - point) * direction).sum(-1))
        normal = direction @ left
        return cls((point + offset * normal).reshape(batch, count, pred_len, 2), normal.reshape(batch, count, pred_len, 2))

    def moved(self, offset: Tensor) -> RouteLine:
        """The line moved across the path by ``offset [B, C, T_pred]`` (feet, to the left)."""
        return RouteLine(self.line + offset[..., None] * self.normal, self.normal)

    def offsets(self, points: Tensor) -> Tensor:
        """How far left of the line ``points [B, C, T_pred, 2]`` (feet, model frame) lie, ``[B, C, T_pred]`` feet."""
        return ((points - self.line) * self.normal).sum(-1)


def kept_frames(plan_frames: int) -> list[int]:
    """Indices into the P plan frames that the encoder reads: every ``PLAN_STRIDE``-th, the last included."""
    return list(range(plan_frames - 1, -1, -PLAN_STRIDE))[::-1]


class PlanEncoder(nn.Module):
    """``plan [B, P, 2]`` (feet relative to the ego's last observed position, map axes) and
    ``valid [B, P]`` to ``[B, T_pred, F]`` features, in the model ``frame``. The MLP sees every kept
    frame, so each predicted frame's features can draw on any part of the plan (the lead is
    typically 5-7 s ahead: the road the ego drives next is the plan's past part)."""

    def __init__(self, plan_frames: int, pred_len: int) -> None:
        super().__init__()
        self.pred_len = pred_len
        kept = kept_frames(plan_frames)
        self.register_buffer("kept", torch.tensor(kept, dtype=torch.int64), persistent=False)
        self.conv = nn.Conv1d(3, PLAN_CHANNELS, 5, padding=2)
        self.mlp = nn.Sequential(
            nn.Linear(PLAN_CHANNELS * len(kept), PLAN_HIDDEN), nn.ReLU(), nn.Linear(PLAN_HIDDEN, pred_len * PLAN_FEATURES)
        )

    def forward(self, plan: Tensor, valid: Tensor, frame: ModelFrame) -> Tensor:
        plan, valid = plan[:, self.kept], valid[:, self.kept, None]
        local = torch.einsum("bij,bmj->bmi", frame.rotation, plan) / PLAN_SCALE_FT
        x = torch.cat([local * valid, valid], -1).transpose(1, 2)  # [B, 3, P']
        return self.mlp(torch.relu(self.conv(x)).flatten(1)).reshape(plan.shape[0], self.pred_len, PLAN_FEATURES)


class LateralHead(nn.Module):
    """The offset across the route-follow line (``RouteLine``) that the samples' mean should keep,
    ``[B, C, T_pred]`` feet to the left, from what the network has there (``inputs``): how the lead's
    path turns from the first predicted frame (the sine and one minus the cosine of its heading
    change) and the samples' mean offset from the line, both at every ``PLAN_STRIDE``-th predicted
    frame (the last included), and the ego's observed positions along and across the path at the
    first predicted frame. The inputs are standardised by ``centre`` and ``scale``, set from the
    train split when the head is fit (``followme_plugins.trainers.lateral_head``)."""

    def __init__(self, obs_len: int, pred_len: int) -> None:
        super().__init__()
        kept = kept_frames(pred_len)
        self.register_buffer("kept", torch.tensor(kept, dtype=torch.int64), persistent=False)
        width = 3 * len(kept) + 2 * obs_len
        self.register_buffer("centre", torch.zeros(width))
        self.register_buffer("scale", torch.ones(width))
        self.mlp = nn.Sequential(
            nn.Linear(width, LATERAL_HIDDEN),
            nn.ReLU(),
            nn.Linear(LATERAL_HIDDEN, LATERAL_HIDDEN),
            nn.ReLU(),
            nn.Linear(LATERAL_HIDDEN, pred_len),
        )

    def inputs(self, route: RouteLine, mean: Tensor, observed: Tensor) -> Tensor:
        """The head's inputs ``[B, C, 3 T' + 2 T_obs]`` before standardising, from the route-follow line
        ``route`` (``[B, C, T_pred, 2]``), the samples' mean ``mean [B, C, T_pred, 2]`` and the ego's
        observed positions ``observed [B, T_obs, 2]`` (feet, model frame, relative to its last)."""
        first = route.normal[:, :, :1]  # [B, C, 1, 2]
        normal = route.normal[:, :, self.kept]
        sine = first[..., 0] * normal[..., 1] - first[..., 1] * normal[..., 0]
        cosine = (first * normal).sum(-1)
        offset = ((mean - route.line)[:, :, self.kept] * normal).sum(-1)
        tangent = torch.stack([first[..., 1], -first[..., 0]], -1)  # the left normal's quarter turn to the right
        along, across = (observed[:, None] * tangent).sum(-1), (observed[:, None] * first).sum(-1)  # [B, C, T_obs]
        return torch.cat([sine, 1.0 - cosine, offset, along, across], -1)

    def forward(self, inputs: Tensor) -> Tensor:
        """Offsets ``[B, C, T_pred]`` (feet, to the left of the line) from ``inputs`` (``LateralHead.inputs``)."""
        return self.mlp((inputs - self.centre) / self.scale)


class Network(ours.Network):
    settings: PlanNetworkSettings

    def __init__(self, settings: PlanNetworkSettings) -> None:
        super().__init__(settings)
        self.plan_encoder = PlanEncoder(settings.plan_frames, settings.pred_len)
        self.head = nn.Sequential(nn.Linear(self.hidden + PLAN_FEATURES, ours.HEAD_HIDDEN), nn.ReLU(), nn.Linear(ours.HEAD_HIDDEN, 2))
        # Drawn from a copy of torch's generator, so that a network with a head draws every other
        # weight, and trains, exactly as one without; the head's fit sets its own start.
        with torch.random.fork_rng(devices=[]):
            self.lateral_head = LateralHead(settings.obs_len, settings.pred_len) if settings.lateral_head else None
        #: How the samples are moved across the line of ``route_line`` (route-follow's, moved by the lateral head
        #: where there is one; ``followme_core.sample_spread.across_correction``): their mean this fraction onto it, their
        #: spread across it scaled by ``lateral_scale`` (0 and 1 while training); the predictor stores both.
        self.route_snap = 0.0
        self.lateral_scale = 1.0

    def warm_start(self, plan_free: StgcnnNetwork) -> None:
        """Start from a trained ``ours`` network: its weights copied, the head's columns for the plan
        features zero, so this network predicts what ``plan_free`` predicts until training moves
        them (the plan encoder keeps its random start and gets gradients from there)."""
        if type(plan_free) is not ours.Network or {f.name: getattr(plan_free.settings, f.name) for f in fields(plan_free.settings)} != {
            "variant": "ours",
            "pred_len": self.settings.pred_len,
            "obs_len": self.settings.obs_len,
        }:
            raise OptionError(f"warm start: needs an `ours` network of this horizon, got {plan_free.settings}")
        state = {k: v for k, v in plan_free.state_dict().items() if not k.startswith("head.0.")}
        missing, unexpected = self.load_state_dict(state, strict=False)
        if unexpected or any(not k.startswith(("plan_encoder.", "head.0.", "lateral_head.")) for k in missing):
            raise OptionError(f"warm start: parameters do not match (missing {missing}, unexpected {unexpected})")
        with torch.no_grad():
            self.head[0].weight.zero_()
            self.head[0].weight[:, : self.hidden] = plan_free.head[0].weight
            self.head[0].bias.copy_(plan_free.head[0].bias)

    def batch_inputs(self, batch: Batch) -> tuple[Tensor, ...]:
        """``obs, classes, mask`` as ``ours``, then ``plan [B, P, 2]`` and ``plan_valid [B, P]`` (float32)."""
        from followme_plugins.predictors.stgcnn_plan import StgcnnPlanPredictor, plan_inputs, required_plan

        return (*super().batch_inputs(batch), *plan_inputs(required_plan(StgcnnPlanPredictor.name, batch), batch, self.settings))

    def predict_steps(  # type: ignore[override]
        self,
        obs: Tensor,
        classes: Tensor,
        mask: Tensor,
        plan: Tensor,
        plan_valid: Tensor,
        noise: Tensor,
        contributors: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, ModelFrame]:
        """The ego's per-frame displacements ``[B, K, T_pred, 2]`` (feet, model frame), the fusion weights and the frame,
        given the plan (feet relative to the ego's last observed position, map axes): ``candidate_steps`` with one candidate."""
        parts = self.fuse(obs, classes, mask, noise)
        steps, weights, frame = self.candidate_steps(parts, plan[:, None], plan_valid[:, None], contributors)
        return steps[:, 0], weights, frame

    def candidate_steps(
        self, parts: FusionParts, plans: Tensor, plans_valid: Tensor, contributors: Tensor | None = None, across: bool = True
    ) -> tuple[Tensor, Tensor, ModelFrame]:
        """The ego's per-frame displacements ``[B, C, K, T_pred, 2]`` (feet, model frame) on each of C candidate
        plans ``plans [B, C, P, 2]`` (``plans_valid [B, C, P]``) of every window whose scene ``fuse`` made
        ``parts`` (over the K samples), the fusion weights and the frame.

        The scene's part (everything up to the fused ego embedding) runs once per window, the plan
        encoder once per candidate, and the head's first layer is split into its embedding and plan
        columns, so only an add, a ReLU and the last layer run per (candidate, sample, frame). Then,
        with ``across`` and a route snap or lateral scale set, the samples move across the lead's path
        (``route_line``, ``across_correction``), and last they are ``smoothed`` in time.
        """
        contributions = parts.contributions if contributors is None else parts.contributions * contributors[:, None, :, None, None]
        ego = parts.own + contributions.sum(2)  # [B, K, T_pred, H]
        batch, count = plans.shape[:2]
        features = self.plan_encoder(plans.flatten(0, 1), plans_valid.flatten(0, 1), parts.frame.repeated(count))
        features = features.reshape(batch, count, *features.shape[1:])  # [B, C, T_pred, F]
        first = self.head[0]
        hidden = (
            nn.functional.linear(ego, first.weight[:, : self.hidden], first.bias)[:, None]
            + nn.functional.linear(features, first.weight[:, self.hidden :])[:, :, None]
        )  # [B, C, K, T_pred, HEAD_HIDDEN]
        steps = widen(self.head_displacements(hidden, parts.features), self.sample_spread, axis=2)
        if across and (self.route_snap or self.lateral_scale != 1.0):
            positions = torch.cumsum(steps, 3)
            route = self.route_line(plans, parts, positions.mean(2))
            correction = torch.cat(
                across_correction(positions, route.line[:, :, None], route.normal[:, :, None], self.route_snap, self.lateral_scale, axis=2),
                -1,
            )
            steps = steps + correction - torch.cat([torch.zeros_like(correction[..., :1, :]), correction[..., :-1, :]], 3)
        return self.smoothed(steps, parts.features), parts.weights, parts.frame

    def route_line(self, plans: Tensor, parts: FusionParts, mean: Tensor) -> RouteLine:
        """The line the samples' mean is snapped towards on ``plans [B, C, P, 2]`` (feet relative to the ego,
        map axes), near the samples' mean ``mean [B, C, T_pred, 2]`` (the model frame of ``parts``): the
        route-follow line, moved by the lateral head's offset where the network has one."""
        route = self.route_follow_line(plans, parts.frame, mean)
        if self.lateral_head is None:
            return route
        return route.moved(self.lateral_head(self.head_inputs(route, mean, parts)))

    def route_follow_line(self, plans: Tensor, frame: ModelFrame, mean: Tensor) -> RouteLine:
        """The route-follow line on ``plans [B, C, P, 2]`` (feet relative to the ego, map axes) near the samples'
        mean ``mean [B, C, T_pred, 2]`` (the model ``frame``)."""
        return RouteLine.of(plans @ frame.rotation.transpose(1, 2)[:, None], mean)

    def lateral_examples(
        self, obs: Tensor, classes: Tensor, mask: Tensor, plan: Tensor, plan_valid: Tensor, noise: Tensor, future: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """What the lateral head is fit on: its inputs ``[B, F]`` (``LateralHead.inputs``, before standardising),
        and the offsets from the route-follow line ``[B, T_pred]`` (feet, to the left) of the true future and
        of the samples' mean, from ``batch_inputs``, the noise and ``future [B, T_pred, 2]`` (feet, map axes,
        centred as the inputs)."""
        positions, parts = self.unmoved_positions(obs, classes, mask, plan, plan_valid, noise)
        mean = positions.mean(1)[:, None]  # [B, 1, T_pred, 2]
        route = self.route_follow_line(plan[:, None], parts.frame, mean)
        local_future = parts.frame.to_local(future)[:, None]
        return self.head_inputs(route, mean, parts)[:, 0], route.offsets(local_future)[:, 0], route.offsets(mean)[:, 0]

    def head_inputs(self, route: RouteLine, mean: Tensor, parts: FusionParts) -> Tensor:
        """``LateralHead.inputs`` on the route-follow line ``route``, the samples' ``mean`` and the ego's observation in ``parts``."""
        if self.lateral_head is None:
            raise OptionError("lateral head: this network has none (built without PlanNetworkSettings.lateral_head)")
        return self.lateral_head.inputs(route, mean, self.observed_ego(parts.features))

    def samples_and_route_lines(
        self, obs: Tensor, classes: Tensor, mask: Tensor, plan: Tensor, plan_valid: Tensor, noise: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The samples before any move across the lead's path (at the sample spread), positions ``[B, K, T_pred, 2]``,
        and the line of ``route_line`` near their mean, points ``[B, T_pred, 2]`` and unit normals ``[B, T_pred, 2]``;
        feet, map axes (relative to the centred inputs' origin), from ``batch_inputs`` and the noise."""
        positions, parts = self.unmoved_positions(obs, classes, mask, plan, plan_valid, noise)
        route = self.route_line(plan[:, None], parts, positions.mean(1)[:, None])
        frame = parts.frame
        return frame.to_map(positions), frame.to_map(route.line[:, 0]), frame.vectors_to_map(route.normal[:, 0])

    def unmoved_positions(
        self, obs: Tensor, classes: Tensor, mask: Tensor, plan: Tensor, plan_valid: Tensor, noise: Tensor
    ) -> tuple[Tensor, FusionParts]:
        """The samples before any move across the lead's path (at the sample spread), positions ``[B, K, T_pred, 2]``
        (feet, model frame), and the fusion parts they came from (their frame, the ego's observation)."""
        parts = self.fuse(obs, classes, mask, noise)
        steps, _, _ = self.candidate_steps(parts, plan[:, None], plan_valid[:, None], across=False)
        return torch.cumsum(steps[:, 0], 2), parts


class SampledPlanStgcnn(nn.Module):
    """The plan network as one module for ONNX export: ``forward(obs, classes, mask, plan [B, P, 2],
    plan_valid [B, P], noise [B, K, C])`` -> the ego's per-frame displacements ``[B, K, T_pred, 2]``
    (feet, map axes; the runtime sums them in float64)."""

    output_kind = "displacements"

    def __init__(self, network: Network) -> None:
        super().__init__()
        self.network = network
        self.plan_frames = network.settings.plan_frames

    def forward(self, obs: Tensor, classes: Tensor, mask: Tensor, plan: Tensor, plan_valid: Tensor, noise: Tensor) -> Tensor:
        steps, _, frame = self.network.predict_steps(obs, classes, mask, plan, plan_valid, noise)
        return frame.vectors_to_map(steps)


class CandidatePlanStgcnn(SampledPlanStgcnn):
    """The plan network on many candidate plans per window, as one module for ONNX export (the card's
    ``candidates`` graph): ``forward(obs, classes, mask, plan [B, C, P, 2], plan_valid [B, C, P],
    noise [B, K, C_noise])`` -> the ego's per-frame displacements ``[B, C, K, T_pred, 2]`` (feet, map
    axes), equal to ``SampledPlanStgcnn`` on each window repeated once per candidate; the scene's
    part runs once per window."""

    def forward(self, obs: Tensor, classes: Tensor, mask: Tensor, plan: Tensor, plan_valid: Tensor, noise: Tensor) -> Tensor:
        steps, _, frame = self.network.candidate_steps(self.network.fuse(obs, classes, mask, noise), plan, plan_valid)
        return frame.vectors_to_map(steps)
