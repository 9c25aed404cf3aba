"""How the synthetic ego steers: pure pursuit of its own line through the lane; feet, radians.

Its line is the lead's path followed only partly (``Driver.lane_keeping``: 0 drives the lead's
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
    px, py, ph = path.xy[:, 0].tolist(), path.xy[:, 1].tolist(), path.heading.tolist()
    arcs, ahead, last = path.s.tolist(), lookahead.tolist(), len(path.s) - 2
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
        target = s + ahead[i]
        j = min(max(bisect_right(arcs, target) - 1, 0), last)
        k = min(max((target - arcs[j]) / (arcs[j + 1] - arcs[j]), 0.0), 1.0)
        gx, gy = lx[j] + k * (lx[j + 1] - lx[j]) - x, ly[j] + k * (ly[j + 1] - ly[j]) - y
        left = -gx * math.sin(heading) + gy * math.cos(heading)
        curvature = min(max(2 * left / max(gx * gx + gy * gy, 1e-9), -1 / MIN_RADIUS_FT), 1 / MIN_RADIUS_FT)
        middle = heading + curvature * STEP_FT / 2
        x, y = x + STEP_FT * math.cos(middle), y + STEP_FT * math.sin(middle)
        heading += curvature * STEP_FT
    s, offset, x, y, heading, segment = (np.array(column) for column in zip(*rows))
    return SteeringTrack(s, offset, x, y, heading, segment.astype(int))
