"""The simulator's car-following law in torch, unrolled over the horizon; imported only when the law is run, fit or exported.

The ego drives along the lead's planned path (the plan's rows from where the lead passed nearest the
ego through the last predicted frame). Longitudinally the intelligent driver model (IDM+) acts on the
gap measured along that path to the lead's planned position, so a slower lead physically slows the
ego; the free-road speed is a driver's ratio times the speed the lead had where the ego is now (the
lead's own slowing for a turn slows the ego at the same place). Laterally the ego's offset from the
lead's path relaxes to the driver's own offset with the driver's lag. Each sample's driver is one
point of the style vector (``simulator.STYLE``), drawn as ``mean + scale_tril @ clamp(noise)``.

A driver's acceleration also drifts about the law's: with ``drift_ft_s2`` above 0 the noise has one more
dimension, a fresh standard normal ``e`` per prediction (a closed-loop engine holds only the style's
dimensions), and the law's acceleration gets ``d(t)``, which starts where the ego's observed acceleration
is (so the acceleration carries on across re-plans) and relaxes towards ``drift_ft_s2 * e`` with time
constant ``drift_s``: a driver speeds up and eases off about the law as real drivers do, smoothly.
With ``lateral_drift_ft`` above 0 one more fresh dimension moves the offset a driver relaxes towards
by ``lateral_drift_ft * e`` at each prediction: a driver wanders about its own line, as real ones do.

Shapes: B windows, K samples, T_obs observed and T predicted frames, P plan rows, S style dimensions.
Feet, seconds. No absolute map position enters: everything is relative to the ego's last observed one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn


#: Centre distance less this is the bumper-to-bumper gap (FollowMe positions are vehicle centres).
CAR_LENGTH_FT = 15.0
#: Style draws are clamped to this many standard deviations, so no sampled driver is an outlier the data never showed.
NOISE_CLAMP = 2.5
#: Physical bounds of the law's acceleration (ft/s^2): about 1 g of braking.
MAX_BRAKING_FT_S2 = 32.0
#: The free-road speed never falls below this (ft/s). FollowMe's lead stands still only before and after its route,
#: never mid-route, so a place where it stood says nothing about how fast to drive there: with a floor of 5 ft/s
#: the simulated drivers crawled the 100-200 ft behind the lead's starting point for 20-40 s while the lead drove
#: off. The slowest the lead drives in a turn is about 25 ft/s; a stopped lead still stops the ego by the gap term.
MIN_FREE_SPEED_FT_S = 20.0
#: The acceleration drift's starting value (the observed acceleration less the law's) is clamped to this (ft/s^2).
MAX_DRIFT_FT_S2 = 10.0
#: Half-width (plan frames) of the window that smooths the path's direction and the lead's planned speed along it.
SMOOTHING_FRAMES = 3
_EPS = 1e-6


def law_parameters(style: Tensor) -> dict[str, Tensor]:
    """The law's parameters ``[...]`` from style vectors ``[..., S]`` (``simulator.STYLE``'s order)."""
    return {
        "headway_s": style[..., 0].exp(),
        "standstill_ft": style[..., 1].exp(),
        "accel": style[..., 2].exp(),
        "brake": style[..., 3].exp(),
        "speed_ratio": 1.0 + style[..., 4].exp(),
        "lateral_offset_ft": style[..., 5],
        "lateral_lag_s": style[..., 6].exp(),
    }


def _normalise(v: Tensor) -> Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp_min(_EPS)


def _smoothed(values: Tensor) -> Tensor:
    """``values [B, L]`` summed over a window of ``2 SMOOTHING_FRAMES + 1`` neighbours (zero beyond the ends)."""
    # A difference of running sums (onnxruntime has no float64 convolution).
    m = SMOOTHING_FRAMES
    padded = torch.cat([values.new_zeros(values.shape[0], m + 1), values, values.new_zeros(values.shape[0], m)], dim=1)
    running = padded.cumsum(dim=1)
    return running[:, 2 * m + 1 :] - running[:, : -(2 * m + 1)]


class PathGeometry:
    """The lead's planned path of B windows as a polyline with arc lengths, relative to the ego (at the origin).

    Row 0 is moved back along the path's start direction to beside the ego when the path starts ahead of
    it (the lead passed the ego's place before the plan's first frame, or has not moved yet), so the ego
    always has road to drive to the path. ``arc [B, P]`` ft, ``points [B, P, 2]``, ``segments [B, P-1, 2]``,
    ``lengths [B, P-1]``. The path's direction ``direction [B, P-1, 2]`` and the lead's planned speed
    ``speed [B, P-1]`` per segment are averages over the neighbouring frames (``SMOOTHING_FRAMES``),
    interpolated between segment midpoints, so both change smoothly along the path even where the
    lead's 10 Hz polyline bends.
    """

    def __init__(self, plan: Tensor, plan_valid: Tensor, heading: Tensor, frame_rate: float) -> None:
        points = plan * plan_valid[..., None] + plan[:, :1] * (1.0 - plan_valid[..., None])  # padding = first valid row
        segments = points[:, 1:] - points[:, :-1]
        lengths = segments.norm(dim=-1)
        arc = torch.cat([torch.zeros_like(lengths[:, :1]), lengths.cumsum(dim=1)], dim=1)
        # The path's start direction: its first ~30 ft of segments, else towards its first point, else the ego's heading.
        weights = torch.exp(-arc[:, :-1] / 30.0)[..., None]
        self.fallback = _normalise((weights * segments).sum(dim=1) + 1e-3 * _normalise(points[:, 0] + 1e-3 * heading) + 1e-6 * heading)
        behind = (points[:, 0] * self.fallback).sum(dim=-1).clamp_min(0.0)  # how far the path starts ahead of the ego
        first = points[:, :1] - (behind[:, None] * self.fallback)[:, None]
        points = torch.cat([first, points[:, 1:]], dim=1)
        segments = points[:, 1:] - points[:, :-1]
        lengths = segments.norm(dim=-1)
        arc = torch.cat([torch.zeros_like(lengths[:, :1]), lengths.cumsum(dim=1)], dim=1)
        self.points, self.segments, self.lengths, self.arc = points, segments, lengths, arc
        # Frames the lead drove (both ends valid; not the virtual first segment), whose steps give its planned speed.
        driven = (plan_valid[:, 1:] * plan_valid[:, :-1]) * (torch.arange(lengths.shape[1], device=plan.device) > 0).to(plan.dtype)
        speed = _smoothed(driven * lengths) / _smoothed(driven).clamp_min(_EPS) * frame_rate
        direction = torch.stack([_smoothed(segments[..., 0]), _smoothed(segments[..., 1])], dim=-1)
        direction = _normalise(direction + 1e-3 * self.fallback[:, None])
        # Before the first frame the lead drove (the padding and the stretch beside the ego) both are the first driven frame's.
        first = torch.argmax(driven, dim=1, keepdim=True)
        before = torch.arange(lengths.shape[1], device=plan.device)[None] < first
        self.speed = torch.where(before, torch.gather(speed, 1, first), speed)  # [B, P-1]
        self.direction = torch.where(before[..., None], torch.gather(direction, 1, first[..., None].expand(-1, -1, 2)), direction)

    def locate(self, s: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """For arcs ``s [B, M]``: the segment holding each (``[B, M]`` int64, extrapolating beyond the ends), the
        fraction along it, and the segment-midpoint pair (``[B, M]`` int64, the first) and weight between which
        smoothed per-segment values are interpolated."""
        inner = self.arc[:, 1:-1]  # vertices 1 .. P-2
        index = (inner[:, None, :] <= s[..., None]).to(torch.int64).sum(dim=-1)
        length = torch.gather(self.lengths, 1, index)
        fraction = (s - torch.gather(self.arc, 1, index)) / length.clamp_min(_EPS) * (length > _EPS).to(s.dtype)
        between = index.to(s.dtype) + fraction.clamp(0.0, 1.0) - 0.5
        pair = between.floor().clamp(0, self.lengths.shape[1] - 2)
        return index, fraction, pair.to(torch.int64), (between - pair).clamp(0.0, 1.0)

    def speed_at(self, s: Tensor) -> Tensor:
        """``[B, M]`` the lead's planned speed (ft/s) where it passed arcs ``s [B, M]``, smoothed over ``SMOOTHING_FRAMES``."""
        _, _, pair, weight = self.locate(s)
        return (1.0 - weight) * torch.gather(self.speed, 1, pair) + weight * torch.gather(self.speed, 1, pair + 1)

    def at(self, s: Tensor) -> tuple[Tensor, Tensor]:
        """Position ``[B, M, 2]`` on the polyline and the path's smoothed unit tangent ``[B, M, 2]`` at arcs ``s [B, M]``
        (extrapolated along the first and last segments beyond the ends; a zero-length segment holds its point)."""
        index, fraction, pair, weight = self.locate(s)
        gather2 = index[..., None].expand(-1, -1, 2)
        position = torch.gather(self.points, 1, gather2) + fraction[..., None] * torch.gather(self.segments, 1, gather2)
        pair2 = pair[..., None].expand(-1, -1, 2)
        w = weight[..., None]
        tangent = _normalise((1.0 - w) * torch.gather(self.direction, 1, pair2) + w * torch.gather(self.direction, 1, pair2 + 1))
        return position, tangent

    def project_origin(self, lead_index: int) -> Tensor:
        """``[B]`` the arc of the point of the path nearest the ego (the origin), among segments behind the lead's frame-0 row."""
        start = self.points[:, :-1]
        t = (-(start * self.segments).sum(dim=-1) / (self.lengths**2).clamp_min(_EPS)).clamp(0.0, 1.0)
        nearest = start + t[..., None] * self.segments
        distance = (nearest**2).sum(dim=-1)
        behind_lead = torch.arange(self.lengths.shape[1], device=distance.device) < lead_index
        usable = behind_lead[None] & (self.lengths > 1e-3)
        distance = torch.where(usable, distance, distance.new_full((), 1e12))
        best = torch.argmin(distance, dim=1, keepdim=True)
        return (torch.gather(self.arc, 1, best) + torch.gather(t * self.lengths, 1, best))[:, 0]


@dataclass(frozen=True)
class StartState:
    """Each window's ego on the lead's path at its last observed frame: ``arc [B]`` (ft along ``path``),
    ``speed [B]`` along the path (ft/s, at least 0), ``offset [B]`` from the path (ft, left positive),
    ``residual [B, 2]`` what path coordinates miss of its position, the lead's ``lead_arc [B, T + 1]`` at
    frames 0..T and ``lead_speed [B, T]`` over each step (ft/s)."""

    path: PathGeometry
    arc: Tensor
    speed: Tensor
    offset: Tensor
    residual: Tensor
    lead_arc: Tensor
    lead_speed: Tensor
    accel: Tensor


class SimulatorNetwork(nn.Module):
    """``forward(obs, plan, plan_valid, noise) -> future``: the runtime's contract (``followme_core.runtime``).

    obs ``[B, T_obs, N, 2]`` relative to the ego's last observed position (row 0 the ego); plan ``[B, P, 2]``
    the lead's planned positions from frame ``plan_first_frame`` through ``pred_len``, same origin;
    plan_valid ``[B, P]`` 1/0; noise ``[B, K, S + E]`` standard normal draws: the style's S, then one per drift
    the law has (E of them: the acceleration's, then the lateral one's). future ``[B, K, T, 2]`` positions
    relative to the same origin (feet).

    Buffers: ``style_mean [S]`` and ``style_tril [S, S]`` (lower triangular) of the drivers' style distribution;
    ``drift_ft_s2`` and ``drift_s`` the acceleration drift's scale and time constant (0: no drift),
    ``lateral_drift_ft`` the lateral one's scale (0: none).
    """

    output_kind = "positions"

    def __init__(
        self,
        style_mean: Tensor,
        style_tril: Tensor,
        frame_rate: float,
        pred_len: int,
        plan_first_frame: int,
        drift_ft_s2: float = 0.0,
        drift_s: float = 1.0,
        lateral_drift_ft: float = 0.0,
    ) -> None:
        super().__init__()
        self.drift_ft_s2, self.drift_s, self.lateral_drift_ft = float(drift_ft_s2), float(drift_s), float(lateral_drift_ft)
        self.register_buffer("style_mean", style_mean.clone())
        self.register_buffer("style_tril", style_tril.clone())
        self.frame_rate = float(frame_rate)
        self.pred_len = int(pred_len)
        self.plan_first_frame = int(plan_first_frame)
        #: P: plan rows from ``plan_first_frame`` through ``pred_len`` (the export reads it).
        self.plan_frames = self.pred_len - self.plan_first_frame + 1

    def styles(self, noise: Tensor) -> Tensor:
        """``[B, K, S]`` style vectors of standard normal ``noise [B, K, S]`` (clamped at ``NOISE_CLAMP``)."""
        return self.style_mean + noise.clamp(-NOISE_CLAMP, NOISE_CLAMP) @ self.style_tril.transpose(0, 1)

    def forward(self, obs: Tensor, plan: Tensor, plan_valid: Tensor, noise: Tensor) -> Tensor:
        size = self.style_mean.shape[0]
        drift = noise[..., size] if self.drift_ft_s2 > 0 else None
        lateral = noise[..., size + (1 if drift is not None else 0)] if self.lateral_drift_ft > 0 else None
        return self.drive(obs, plan, plan_valid, self.styles(noise[..., :size]), drift, lateral)

    def drive(
        self, obs: Tensor, plan: Tensor, plan_valid: Tensor, style: Tensor, drift: Tensor | None = None, lateral: Tensor | None = None
    ) -> Tensor:
        """``[B, K, T, 2]`` the ego's future under the law for style vectors ``style [B, K, S]`` and, where the law
        drifts, the drifts' standard normal draws ``drift``, ``lateral [B, K]`` (see ``forward``)."""
        return self.unroll(self.start(obs, plan, plan_valid), style, drift, lateral)

    def start(self, obs: Tensor, plan: Tensor, plan_valid: Tensor) -> StartState:
        """Where each window's ego stands on the lead's path (see ``forward`` for the inputs); no style enters."""
        dt = 1.0 / self.frame_rate
        ego = obs[:, :, 0]
        # Second-order backward difference: exact for constant acceleration, so a re-planned rollout keeps its speed.
        velocity = (3.0 * ego[:, -1] - 4.0 * ego[:, -2] + ego[:, -3]) / (2.0 * dt)
        heading = _normalise(velocity + 1e-6 * _normalise(ego[:, -1] - ego[:, 0] + 1e-9))
        path = PathGeometry(plan, plan_valid, heading, self.frame_rate)
        lead_index = -self.plan_first_frame
        arc = path.project_origin(lead_index)
        origin_point, origin_tangent = path.at(arc[:, None])
        origin_point, origin_tangent = origin_point[:, 0], origin_tangent[:, 0]
        offset = -origin_tangent[:, 0] * origin_point[:, 1] + origin_tangent[:, 1] * origin_point[:, 0]
        # What the path's coordinates miss of the ego's own position (the smoothed tangent is not the segment's):
        # added back and relaxed with the lateral lag, so every sample starts exactly where the ego is.
        residual = -origin_point - offset[:, None] * torch.stack([-origin_tangent[:, 1], origin_tangent[:, 0]], dim=-1)
        speed = (velocity * origin_tangent).sum(dim=-1).clamp_min(0.0)
        accel = ((ego[:, -1] - 2.0 * ego[:, -2] + ego[:, -3]) / dt**2 * origin_tangent).sum(dim=-1)
        lead_arc = path.arc[:, lead_index:]
        return StartState(path, arc, speed, offset, residual, lead_arc, (lead_arc[:, 1:] - lead_arc[:, :-1]) / dt, accel)

    def unroll(self, state: StartState, style: Tensor, drift: Tensor | None = None, lateral: Tensor | None = None) -> Tensor:
        """``[B, K, T, 2]`` the law unrolled from ``state`` for style vectors ``style [B, K, S]`` and the drifts' draws
        ``drift``, ``lateral [B, K]`` (None: no such drift)."""
        dt = 1.0 / self.frame_rate
        path = state.path
        p = law_parameters(style)  # each [B, K]
        root_ab = 2.0 * torch.sqrt(p["accel"] * p["brake"])
        k = style.shape[1]
        s = state.arc[:, None].expand(-1, k)
        v = state.speed[:, None].expand(-1, k)
        keep = math.exp(-dt / self.drift_s)
        drifted = None
        arcs = []
        for t in range(self.pred_len):
            gap = (state.lead_arc[:, t, None] - s - CAR_LENGTH_FT).clamp_min(1.0)
            desired = (p["speed_ratio"] * path.speed_at(s)).clamp_min(MIN_FREE_SPEED_FT_S)
            wanted = p["standstill_ft"] + (v * p["headway_s"] + v * (v - state.lead_speed[:, t, None]) / root_ab).clamp_min(0.0)
            # IDM+ (Schakel et al. 2010): the lesser of the free-road and the interaction terms, so the equilibrium gap
            # is s0 + v T whatever the free-road speed, and a free-road speed near the lead's own at this place
            # (ratio near 1) makes the ego slow for the turns where the lead slowed, as the real drivers do.
            accel = p["accel"] * torch.minimum(1.0 - (v / desired) ** 4, 1.0 - (wanted / gap) ** 2)
            if drift is not None:
                if drifted is None:  # from the observed acceleration, so it carries on across a re-plan
                    drifted = (state.accel[:, None] - accel).clamp(-MAX_DRIFT_FT_S2, MAX_DRIFT_FT_S2)
                else:
                    drifted = keep * drifted + (1.0 - keep) * self.drift_ft_s2 * drift
                accel = accel + drifted
            accel = torch.maximum(accel, accel.new_full((), -MAX_BRAKING_FT_S2))
            v_next = (v + accel * dt).clamp_min(0.0)
            s = s + 0.5 * (v + v_next) * dt
            v = v_next
            arcs.append(s)
        arc = torch.stack(arcs, dim=-1)  # [B, K, T]
        steps = torch.arange(1, self.pred_len + 1, dtype=arc.dtype, device=arc.device) * dt
        decay = torch.exp(-steps / p["lateral_lag_s"][..., None])
        target = p["lateral_offset_ft"][..., None]
        if lateral is not None:  # the line this prediction relaxes towards, about the driver's own
            target = target + self.lateral_drift_ft * lateral[..., None]
        lateral = target + (state.offset[:, None, None] - target) * decay
        batch, samples, frames = arc.shape
        position, tangent = path.at(arc.reshape(batch, samples * frames))
        position, tangent = position.reshape(batch, samples, frames, 2), tangent.reshape(batch, samples, frames, 2)
        normal = torch.stack([-tangent[..., 1], tangent[..., 0]], dim=-1)
        return position + lateral[..., None] * normal + state.residual[:, None, None] * decay[..., None]


class SimulatorCandidatesNetwork(nn.Module):
    """``forward(obs, plan, plan_valid, noise) -> future`` on C candidate plans per window (``followme whatif``):
    ``plan [B, C, P, 2]``, ``plan_valid [B, C, P]``, ``future [B, C, K, T, 2]``, each candidate's the ``network``'s
    output for that plan with the same obs and noise (the law has no scene part to share, so it runs on B x C windows)."""

    output_kind = "positions"

    def __init__(self, network: SimulatorNetwork) -> None:
        super().__init__()
        self.network = network
        self.plan_frames = network.plan_frames

    def forward(self, obs: Tensor, plan: Tensor, plan_valid: Tensor, noise: Tensor) -> Tensor:
        batch, candidates = plan.shape[0], plan.shape[1]
        repeated_obs = obs[:, None].expand(-1, candidates, -1, -1, -1).reshape(batch * candidates, *obs.shape[1:])
        repeated_noise = noise[:, None].expand(-1, candidates, -1, -1).reshape(batch * candidates, *noise.shape[1:])
        future = self.network(
            repeated_obs, plan.reshape(batch * candidates, *plan.shape[2:]), plan_valid.reshape(batch * candidates, -1), repeated_noise
        )
        return future.reshape(batch, candidates, *future.shape[1:])
