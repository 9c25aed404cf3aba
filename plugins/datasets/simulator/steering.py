"""How the synthetic ego steers along its own line through the lane: pure pursuit (the ``idm-pursuit`` family)
or a Stanley controller (``gipps-stanley``, see ``stanley``); feet, radians.

Pure pursuit: its line is the lead's path followed only partly (``Driver.lane_keeping``: 0 drives the lead's
offset in the lane, 1 keeps the lane centre), and it steers towards the point of that line a
look-ahead distance further along the lane (pure pursuit, Coulter 1992: the arc through that point
tangent to its heading). Looking ahead makes it start a turn early and leave it late, so it cuts
the inside of a turn by an amount that grows with the look-ahead and the turn's curvature; on a
straight it settles on its line, so a lateral shift of the lead moves it by ``1 - lane_keeping``
of the shift, over a few look-ahead distances. The geometry is kinematic (no steering lag), so the
line depends on speed only through the look-ahead.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from followme_plugins.datasets.simulator.roads import Path2D

#: Feet the ego travels per steering update.
STEP_FT = 1.0
#: The tightest circle (ft) its steering can drive.
MIN_RADIUS_FT = 20.0


@dataclass(frozen=True)
class SteeringTrack:
    """The ego's driven line, one row per ``STEP_FT`` of its travel.

    Attributes:
        s: arc length ``[M]`` (ft) along the lane path of the lane point nearest the ego.
        offset: feet right of the lane there ``[M]``.
        x, y, heading: its pose ``[M]`` (ft, ft, radians in the map frame).
        segment: the lane path's sample ``[M]`` starting the segment it is nearest to.
    """

    s: np.ndarray
    offset: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    segment: np.ndarray

    def offset_at(self, s: np.ndarray) -> np.ndarray:
        """Feet right of the lane at lane arcs ``s`` (inside ``self.s``)."""
        return np.interp(s, self.s, self.offset)


def lookahead_ft(path: Path2D, preview_s: float, min_ft: float, ego_s: np.ndarray, ego_v: np.ndarray) -> np.ndarray:
    """Look-ahead distance ``[S]`` (ft) at each lane sample: ``preview_s`` seconds at the speed the ego drives there, at least ``min_ft``."""
    return np.maximum(min_ft, preview_s * np.interp(path.s, ego_s, ego_v))


def pursue(
    path: Path2D,
    line_offset: np.ndarray,
    lookahead: np.ndarray,
    start_s: float,
    end_s: float,
    resume: tuple[SteeringTrack, int] | None = None,
) -> SteeringTrack:
    """The ego steering by pure pursuit along the line ``line_offset [S]`` feet right of the lane, looking
    ``lookahead [S]`` feet ahead, from lane arc ``start_s`` (on its line, heading along the lane) until its
    nearest lane point passes ``end_s``.

    With ``resume`` (an earlier track and one of its steps) it starts from that step's pose instead, and
    the track returned begins with that step: the same inputs give the same floats, so re-running a
    drive from any step reproduces it.
    """
    line = path.at(path.s, line_offset)
    lx, ly = line[:, 0].tolist(), line[:, 1].tolist()
    arcs, ahead, last = path.s.tolist(), lookahead.tolist(), len(path.s) - 2

    def curvature(x: float, y: float, heading: float, s: float, offset: float, lane_heading: float, i: int) -> float:
        # The arc through the line's point a look-ahead further along the lane, tangent to the ego's heading.
        target = s + ahead[i]
        j = min(max(bisect_right(arcs, target) - 1, 0), last)
        k = min(max((target - arcs[j]) / (arcs[j + 1] - arcs[j]), 0.0), 1.0)
        gx, gy = lx[j] + k * (lx[j + 1] - lx[j]) - x, ly[j] + k * (ly[j + 1] - ly[j]) - y
        left = -gx * math.sin(heading) + gy * math.cos(heading)
        return 2 * left / max(gx * gx + gy * gy, 1e-9)

    return drive_line(path, line_offset, curvature, start_s, end_s, resume)


def stanley(
    path: Path2D,
    line_offset: np.ndarray,
    speed: np.ndarray,
    gain: float,
    start_s: float,
    end_s: float,
    resume: tuple[SteeringTrack, int] | None = None,
) -> SteeringTrack:
    """The ego steered by a Stanley controller (Hoffmann et al. 2007, Stanford's DARPA Grand Challenge car)
    along the line ``line_offset [S]`` feet right of the lane: its steering angle is the heading error to
    the line at its nearest point plus ``atan(gain * cross-track error / speed)``, ``gain`` in 1/s and
    ``speed [S]`` the ft/s it drives at each lane sample; a kinematic bicycle of ``WHEELBASE_FT`` turns it.

    Unlike pure pursuit it looks at no point ahead: it tracks its line's nearest point, so it neither
    starts a turn early nor cuts it; with no feed-forward of the turn's curvature it holds an arc of radius r
    about ``speed * WHEELBASE_FT / (r * gain)`` feet outside its line, and it closes a lateral step over
    about ``speed / gain`` feet.
    Start, end and ``resume`` as ``pursue``'s.
    """
    # The line's heading relative to the lane: its offset grows to the right as it turns clockwise.
    relative = np.arctan(np.gradient(line_offset, path.s)).tolist()
    offsets, speeds, arcs = line_offset.tolist(), speed.tolist(), path.s.tolist()
    max_angle = math.atan(WHEELBASE_FT / MIN_RADIUS_FT)

    def curvature(x: float, y: float, heading: float, s: float, offset: float, lane_heading: float, i: int) -> float:
        k = min(max((s - arcs[i]) / (arcs[i + 1] - arcs[i]), 0.0), 1.0)
        line_offset_here = offsets[i] + k * (offsets[i + 1] - offsets[i])
        line_heading = lane_heading - (relative[i] + k * (relative[i + 1] - relative[i]))
        heading_error = math.remainder(line_heading - heading, math.tau)
        # Right of its line (offset larger than the line's) it steers left: a positive angle.
        angle = heading_error + math.atan(gain * (offset - line_offset_here) / max(speeds[i], STANLEY_SOFT_SPEED_FT_S))
        return math.tan(min(max(angle, -max_angle), max_angle)) / WHEELBASE_FT

    return drive_line(path, line_offset, curvature, start_s, end_s, resume)


#: The ego's wheelbase (ft) for the Stanley controller's bicycle model: a mid-size car's 9 ft.
WHEELBASE_FT = 9.0
#: Speed (ft/s) below which the Stanley cross-track term stops growing (its usual softening constant).
STANLEY_SOFT_SPEED_FT_S = 5.0

#: A steering law: the curvature (1/ft, left positive) the ego steers at pose ``(x, y, heading)``, whose nearest
#: lane point is at arc ``s`` with the ego ``offset`` feet right of it, the lane heading ``lane_heading`` there,
#: on the lane segment starting at sample ``i``.
CurvatureLaw = Callable[[float, float, float, float, float, float, int], float]


def drive_line(
    path: Path2D,
    line_offset: np.ndarray,
    curvature: CurvatureLaw,
    start_s: float,
    end_s: float,
    resume: tuple[SteeringTrack, int] | None = None,
) -> SteeringTrack:
    """The ego steered by ``curvature`` (at most ``1 / MIN_RADIUS_FT``), one ``STEP_FT`` at a time, from lane arc
    ``start_s`` (on its line ``line_offset [S]``, heading along the lane) until its nearest lane point passes
    ``end_s``; with ``resume``, from that track's step (see ``pursue``)."""
    px, py, ph = path.xy[:, 0].tolist(), path.xy[:, 1].tolist(), path.heading.tolist()
    arcs, last = path.s.tolist(), len(path.s) - 2
    if resume is None:
        i = min(max(bisect_right(arcs, start_s) - 1, 0), last)
        x, y = (float(v) for v in path.at(np.array(start_s), float(np.interp(start_s, path.s, line_offset))))
        heading = float(np.interp(start_s, path.s, path.heading))
    else:
        track, step = resume
        x, y, heading, i = float(track.x[step]), float(track.y[step]), float(track.heading[step]), int(track.segment[step])
    rows = []
    while True:
        # The lane segment nearest the ego: move on while it is past the next sample.
        while i < last and (x - px[i + 1]) * (px[i + 2] - px[i + 1]) + (y - py[i + 1]) * (py[i + 2] - py[i + 1]) > 0:
            i += 1
        dx, dy = px[i + 1] - px[i], py[i + 1] - py[i]
        along = ((x - px[i]) * dx + (y - py[i]) * dy) / (dx * dx + dy * dy)
        s = arcs[i] + along * (arcs[i + 1] - arcs[i])
        lane_heading = ph[i] + along * (ph[i + 1] - ph[i])
        offset = (x - px[i] - along * dx) * math.sin(lane_heading) - (y - py[i] - along * dy) * math.cos(lane_heading)
        rows.append((s, offset, x, y, heading, i))
        if s >= end_s or i >= last:
            break
        kappa = min(max(curvature(x, y, heading, s, offset, lane_heading, i), -1 / MIN_RADIUS_FT), 1 / MIN_RADIUS_FT)
        middle = heading + kappa * STEP_FT / 2
        x, y = x + STEP_FT * math.cos(middle), y + STEP_FT * math.sin(middle)
        heading += kappa * STEP_FT
    s, offset, x, y, heading, segment = (np.array(column) for column in zip(*rows))
    return SteeringTrack(s, offset, x, y, heading, segment.astype(int))
