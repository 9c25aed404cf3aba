"""The second synthetic driver family, ``gipps-stanley``: a law no predictor of this project shares; feet, seconds.

Speed: Gipps' car-following model (Gipps 1981, "A behavioural car-following model for computer
simulation"): the speed a driver takes ``reaction_s`` after seeing the lead is the smaller of a free
acceleration towards its desired speed and the largest speed from which it could still stop behind
a lead that brakes hard (as hard as the driver believes the lead brakes). The driver reacts with that
delay to what it saw, like the paper's discrete model run at the data's 10 Hz. Its desired speed follows the path's
limit for the driver, so it slows for turns itself.

Steering: it copies the lead's line with a lag, ``copy_fraction`` of the lead's offset in its lane
as the lead drove it ``copy_lag_ft`` feet further back along the lane (a driver moves over where it
saw the lead move, after it), and tracks that line with a Stanley controller (``steering.stanley``)
instead of pure pursuit: no look-ahead and no feed-forward of the turn's curvature, so where pure pursuit
cuts a turn's inside it swings a little wide of its line (about speed x wheelbase / (radius x gain):
0.5-2 ft at the turns' 20-30 ft/s) and returns to it after.

Neither part is IDM, pure pursuit or a fixed fraction of the lead's offset, the laws ``idm`` and
``route-follow`` assume and the ``idm-pursuit`` family (``driving.Driver``) drives by.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from followme_plugins.datasets.simulator.driving import CAR_FT, FRAME_RATE, START_SPEED_RATIO, speed_limit
from followme_plugins.datasets.simulator.plans import LeadProgram
from followme_plugins.datasets.simulator.roads import Path2D
from followme_plugins.datasets.simulator.steering import SteeringTrack, stanley


@dataclass(frozen=True)
class GippsStanleyDriver:
    """One driver of the ``gipps-stanley`` family; feet, seconds.

    Attributes:
        desired_speed: ft/s on a straight road.
        accel: Gipps' maximum acceleration ``a`` (ft/s^2).
        brake: the hardest braking it will do, ``b`` (ft/s^2, positive).
        lead_brake: how hard it believes the lead may brake, ``b^`` (ft/s^2).
        margin_ft: the gap (ft, bumper to bumper) it keeps at a standstill; Gipps' ``s`` is a car length plus it.
        reaction_s: Gipps' ``tau``: it takes the speed computed from what it saw this long ago.
        lateral_accel, comfort_brake, comfort_accel: how it takes turns on a free road (ft/s^2; ``driving.speed_limit``).
        copy_fraction: the part of the lead's offset in the lane it drives.
        copy_lag_ft: how far behind the lead's move (ft along the lane) it makes its own.
        stanley_gain: the Stanley controller's cross-track gain (1/s).
    """

    desired_speed: float
    accel: float
    brake: float
    lead_brake: float
    margin_ft: float
    reaction_s: float
    lateral_accel: float
    comfort_brake: float
    comfort_accel: float
    copy_fraction: float
    copy_lag_ft: float
    stanley_gain: float

    @classmethod
    def draw(cls, rng: np.random.Generator, cruise: float) -> GippsStanleyDriver:
        """A driver for a lead cruising at ``cruise`` ft/s (Gipps' own ranges where the paper gives them: ``tau``
        about 2/3 s, ``b`` about 3 m/s^2, here in feet and spread over drivers)."""
        return cls(
            desired_speed=cruise * rng.uniform(1.15, 1.35),
            accel=rng.uniform(3.0, 5.0),
            brake=rng.uniform(8.0, 11.0),
            lead_brake=rng.uniform(9.0, 13.0),
            margin_ft=rng.uniform(20.0, 50.0),
            reaction_s=rng.uniform(0.6, 1.5),
            lateral_accel=rng.uniform(7.0, 11.0),
            comfort_brake=rng.uniform(4.0, 6.0),
            comfort_accel=rng.uniform(2.5, 4.0),
            copy_fraction=rng.uniform(0.3, 1.0),
            copy_lag_ft=rng.uniform(20.0, 80.0),
            stanley_gain=rng.uniform(1.5, 4.0),
        )

    def steady_gap(self, speed: float) -> float:
        """Gipps' steady bumper-to-bumper gap (ft) behind a lead at ``speed`` ft/s: where its safe speed equals the lead's."""
        return self.margin_ft + 1.5 * speed * self.reaction_s + speed**2 / (2 * self.brake) * (1 - self.brake / self.lead_brake)

    def follow(
        self,
        path: Path2D,
        lead_s: np.ndarray,
        lead_v: np.ndarray,
        noise: np.ndarray,
        start: int = 0,
        prefix: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The ego's arc length and speed ``[T]`` (ft, ft/s) behind the lead's ``lead_s``, ``lead_v`` ``[T]``: Gipps' speed
        computed from what it saw ``reaction_s`` before, plus ``noise [T]`` ft/s^2 over each frame; ``start`` and
        ``prefix`` as ``driving.follow``'s."""
        dt = 1 / FRAME_RATE
        free = speed_limit(path, self.desired_speed, self.lateral_accel, self.comfort_brake, self.comfort_accel)
        lag = max(int(round(self.reaction_s * FRAME_RATE)), 1)
        tau, b, size = self.reaction_s, self.brake, CAR_FT + self.margin_ft
        if prefix is None:
            s, v = np.empty(len(lead_s)), np.empty(len(lead_s))
            v[0] = min(float(lead_v[0]), START_SPEED_RATIO * self.desired_speed)
            s[0] = float(lead_s[0]) - CAR_FT - self.steady_gap(v[0])
        else:
            s, v = prefix[0].copy(), prefix[1].copy()
        for t in range(start, len(lead_s) - 1):
            seen = max(t + 1 - lag, 0)
            speed, limit = v[seen], max(float(np.interp(s[seen], path.s, free)), 1e-3)
            ratio = speed / limit
            free_speed = speed + 2.5 * self.accel * tau * (1 - ratio) * math.sqrt(0.025 + max(ratio, 0.0))
            room = 2 * (float(lead_s[seen]) - size - s[seen]) - speed * tau + float(lead_v[seen]) ** 2 / self.lead_brake
            safe_speed = -b * tau + math.sqrt(max(b * b * tau * tau + b * room, 0.0))
            v[t + 1] = max(min(free_speed, safe_speed) + noise[t] * dt, 0.0)
            s[t + 1] = s[t] + (v[t] + v[t + 1]) / 2 * dt
        return s, v

    def steer(
        self, path: Path2D, program: LeadProgram, ego_s: np.ndarray, ego_v: np.ndarray, resume: tuple[SteeringTrack, int] | None = None
    ) -> SteeringTrack:
        """The line it drives from arc ``ego_s[0]`` (or ``resume``) to ``ego_s[-1]`` at speeds ``ego_v``: Stanley
        tracking of ``copy_fraction`` of the lead's offsets in ``program``, ``copy_lag_ft`` behind them."""
        line = self.copy_fraction * np.interp(path.s - self.copy_lag_ft, path.s, program.offset)
        speed = np.interp(path.s, ego_s, ego_v)
        return stanley(path, line, speed, self.stanley_gain, max(float(ego_s[0]), 0.0), float(ego_s[-1]), resume)
