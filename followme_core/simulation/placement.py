"""Placing recordings of one route on a common route axis by the lead's progress along its path.

Every driver of a route and condition followed the same planned lead (../shared/data/README.md):
the same path to within a few feet and the same timing along it to within about a second. The
recordings start at different points of that path (0-390 ft apart), so a frame of one recording
is matched to another's not by frame number but by where the lead is on the route. The route
axis is the arc length along a *reference* lead path, the one of the group that starts earliest;
each recording's lead then has a constant offset on it (its own arc length plus the offset is its
route progress). Feet, frames at the recording's frame rate.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from followme_core.errors import DataError
from followme_core.geometry import arc_lengths, project_onto_path
from followme_core.validation import check_shape

#: Largest spread (s) of the lead's elapsed time along the route across drivers of one condition
#: that placement accepts. Measured on all 50 recordings over 450-14800 ft of route: 0.3-0.9 s,
#: 1.8 s for YES40 LR (docs/realism.md); more means the recordings did not share a lead plan.
TIMING_TOLERANCE_S = 2.5
#: Elapsed times are compared at this many progress points spread over the route all recordings cover.
_TIMING_POINTS = 50
#: Route ends left out of the timing check (ft): the lead stands before its start and after its end.
_TIMING_MARGIN_FT = 200.0


@dataclass(frozen=True)
class RoutePlacement:
    """Where each recording of one route and condition lies on the route.

    Attributes:
        reference: name of the recording whose lead path is the route axis (it starts earliest).
        reference_path: ``[P, 2]`` feet: that lead's positions.
        offsets_ft: per recording, the route progress of its lead's first position (0 for the reference).
        lead_progress_ft: per recording ``[T]``, the lead's route progress at each frame (ft).
        timing_spread_s: largest spread across recordings of the lead's elapsed time between two
            points of the route (s), over the stretch every recording covers.
    """

    reference: str
    reference_path: np.ndarray
    offsets_ft: dict[str, float]
    lead_progress_ft: dict[str, np.ndarray]
    timing_spread_s: float


def lead_progress(lead: np.ndarray, reference_path: np.ndarray) -> np.ndarray:
    """``[T]`` arc length (ft) along ``reference_path [P, 2]`` of the lead's position ``lead [T, 2]`` at each frame."""
    check_shape("lead", lead, ("T", 2))
    check_shape("reference_path", reference_path, ("P", 2))
    if len(reference_path) < 2 or arc_lengths(reference_path)[-1] <= 0:
        raise DataError("reference lead path: the lead never moves, so it gives no route to place traces on")
    arc, _ = project_onto_path(lead[None], reference_path[None])
    return arc[0]


def elapsed_time_at(progress: np.ndarray, points_ft: np.ndarray, frame_rate: float) -> np.ndarray:
    """``[K]`` time (s, from the recording's start) at which a lead with route progress ``progress [T]``
    first reaches each of ``points_ft [K]`` (linear between frames; its running maximum, so a lead
    that stands or jitters back counts once)."""
    reached = np.maximum.accumulate(progress)
    frame = np.searchsorted(reached, points_ft, side="left").astype(float)
    i = np.clip(frame.astype(int), 1, len(reached) - 1)
    step = reached[i] - reached[i - 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.where(step > 0, (points_ft - reached[i - 1]) / step, 1.0)
    return (i - 1 + np.clip(fraction, 0.0, 1.0)) / frame_rate


def place_route(leads: Mapping[str, np.ndarray], frame_rate: float, tolerance_s: float = TIMING_TOLERANCE_S) -> RoutePlacement:
    """Place the recordings of one route and condition, ``leads``: name -> the lead's ``[T, 2]`` positions (ft).

    The reference is the lead path that starts earliest along the route (found by projecting every
    lead's first position onto any one of them). DataError when fewer than one recording is given,
    or when the lead's timing along the route disagrees across recordings by more than ``tolerance_s``.
    """
    if not leads:
        raise DataError("place_route: no recordings to place")
    names = sorted(leads)
    first = leads[names[0]]
    starts = {name: float(lead_progress(leads[name][:1], first)[0]) for name in names}
    reference = min(names, key=lambda name: (starts[name], name))
    path = np.asarray(leads[reference], float)
    progress = {name: lead_progress(np.asarray(leads[name], float), path) for name in names}
    offsets = {name: float(progress[name][0]) for name in names}
    spread = timing_spread(progress, frame_rate)
    if spread > tolerance_s:
        raise DataError(
            f"recordings {', '.join(names)}: the lead's timing along the route differs by {spread:.1f} s "
            f"(more than {tolerance_s} s), so they did not follow one lead plan and cannot be compared by its progress"
        )
    return RoutePlacement(reference, path, offsets, progress, spread)


def timing_spread(progress: Mapping[str, np.ndarray], frame_rate: float) -> float:
    """Largest spread (s) across recordings of the lead's elapsed time from the first common route point
    to each later one, over the stretch of route every recording covers (0 for a single recording)."""
    if len(progress) < 2:
        return 0.0
    low = max(float(p[0]) for p in progress.values()) + _TIMING_MARGIN_FT
    high = min(float(p.max()) for p in progress.values()) - _TIMING_MARGIN_FT
    if high <= low:
        raise DataError("the recordings' leads cover no common stretch of the route")
    points = np.linspace(low, high, _TIMING_POINTS)
    times = np.array([elapsed_time_at(p, points, frame_rate) for p in progress.values()])
    elapsed = times - times[:, :1]
    return float((elapsed.max(0) - elapsed.min(0)).max())


def frame_shift(progress_from: np.ndarray, progress_to: np.ndarray, frame_rate: float) -> int:
    """Frames to add to a frame of the recording with lead progress ``progress_to [T']`` to reach the frame
    of the recording with ``progress_from [T]`` where its lead is at the same place: the median over the
    route both cover of the difference of their elapsed times, rounded to a frame (a constant shift keeps
    the shifted trace's kinematics exactly as driven)."""
    low = max(float(progress_from[0]), float(progress_to[0])) + _TIMING_MARGIN_FT
    high = min(float(progress_from.max()), float(progress_to.max())) - _TIMING_MARGIN_FT
    if high <= low:
        raise DataError("the two recordings' leads cover no common stretch of the route")
    points = np.linspace(low, high, _TIMING_POINTS)
    difference = elapsed_time_at(progress_from, points, frame_rate) - elapsed_time_at(progress_to, points, frame_rate)
    return int(round(float(np.median(difference)) * frame_rate))
