"""Cutting recordings into observation/prediction windows, as the FollowMe protocol defines them.

A window starting at frame t observes frames t .. t+obs_len-1 of every kept vehicle and
predicts the ego at t+obs_len .. t+obs_len+pred_len-1. Start frames are 0, stride, 2 stride, ...
while t < T - pred_len - obs_len. The ego and lead are always kept; another row only if its mean
distance to the ego over the observed frames is below ``neighbour_radius`` feet.

With ``lead_plan_from`` set (data sets whose row 1 is a lead that drives a plan), each window also
gets the lead's plan (its recorded positions from ``lead_plan_from`` frames before the ego's last
observed frame through the last predicted one, valid from where it passed nearest the ego) and the
lead's true future; see docs/lead-plan.md.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from followme_core.errors import DataError
from followme_core.interfaces import FilterReport, Windows
from followme_core.lead_plan import LeadPlan
from followme_core.data.recordings import check_recording, load_recording
from followme_core.scene import Batch, VehicleClass

#: keep(recording name, recording [T, N, 5], start frames [W]) -> bool [W].
WindowFilter = Callable[[str, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class WindowProtocol:
    """The settings that define a split's windows; part of every cache key and report."""

    pred_len: int
    obs_len: int = 10
    stride: int = 10
    neighbour_radius: float = 1000.0
    #: Name of the window filter applied ("all" for none).
    filter: str = "all"
    #: Number of leading rows always kept (ego, and lead where the data set has one).
    fixed_rows: int = 2
    #: First frame of the lead's plan relative to the ego's last observed frame (e.g. -120), None for no plan.
    lead_plan_from: int | None = None
    #: Frames per second, for the plan's speeds.
    frame_rate: float = 10.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def start_frames(num_frames: int, protocol: WindowProtocol) -> np.ndarray:
    return np.arange(0, max(num_frames - protocol.pred_len - protocol.obs_len, 0), protocol.stride)


def cut_windows(recording: np.ndarray, protocol: WindowProtocol, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The windows of one recording at ``starts``.

    Returns:
        obs ``[W, obs_len, N_max, 2]`` (kept rows first, then zero padding), mask ``[W, N_max]``,
        future ``[W, pred_len, 2]`` of the ego; feet.
    """
    frames = starts[:, None] + np.arange(protocol.obs_len)
    obs, mask = nearby_rows(recording[frames, :, :2], protocol)
    future_frames = starts[:, None] + protocol.obs_len + np.arange(protocol.pred_len)
    future = recording[future_frames, 0, :2]
    return obs, mask, future


def nearby_rows(obs: np.ndarray, protocol: WindowProtocol) -> tuple[np.ndarray, np.ndarray]:
    """The rows of observed windows ``obs [W, obs_len, N, 2]`` (feet, row 0 the ego) that a window keeps:
    the ``fixed_rows``, and every other whose mean distance to the ego over the observed frames is below
    ``neighbour_radius``; kept rows first in their order, then zero padding, as ``[W, obs_len, N_max, 2]``
    with mask ``[W, N_max]``. The closed-loop simulation keeps its windows' rows with this too."""
    mean_distance = np.linalg.norm(obs - obs[:, :, :1], axis=-1).mean(axis=1)  # [W, N]
    keep = mean_distance < protocol.neighbour_radius
    keep[:, : protocol.fixed_rows] = True
    # Stable sort moves the kept rows to the front, in their recorded order.
    order = np.argsort(~keep, axis=1, kind="stable")
    num = max(int(keep.sum(1).max()), 1) if len(obs) else 1
    order = order[:, :num]
    obs = np.take_along_axis(obs, order[:, None, :, None], axis=2)
    mask = np.take_along_axis(keep, order, axis=1)
    return np.where(mask[:, None, :, None], obs, 0.0), mask


def cut_lead_plans(recording: np.ndarray, protocol: WindowProtocol, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lead's (row 1) plan and true future for the windows of one recording at ``starts``.

    The plan is the lead's recorded track from frame ``lead_plan_from`` to ``pred_len`` (relative to the
    ego's last observed frame); it is valid from the frame, at most 0, where the lead passed nearest
    the ego's last observed position. Frames before the recording starts are invalid; a lead more
    than ``-lead_plan_from`` frames ahead gives a fully valid plan that starts ahead of the ego.

    Returns:
        positions ``[W, P, 2]`` feet, valid ``[W, P]`` bool, lead_future ``[W, pred_len, 2]`` feet.
    """
    assert protocol.lead_plan_from is not None
    last = starts + protocol.obs_len - 1
    positions, valid = plan_rows(recording[:, 1, :2], recording[last, 0, :2], last, protocol.lead_plan_from, protocol.pred_len)
    return positions, valid, positions[:, -protocol.pred_len :]


def plan_rows(lead: np.ndarray, ego_last: np.ndarray, last: np.ndarray, first: int, pred_len: int) -> tuple[np.ndarray, np.ndarray]:
    """Plan windows cut from the lead's track ``lead [F, 2]`` (feet, one row per recording frame) for windows
    whose last observed frame is ``last [W]`` and whose ego was then at ``ego_last [W, 2]``: positions
    ``[W, P, 2]`` of frames ``last + first .. last + pred_len`` and valid ``[W, P]`` from the frame, at most
    ``last``, where the lead passed nearest ``ego_last`` (``cut_lead_plans``' definition, which the
    closed-loop simulation shares so that a plan model sees there what it saw in training)."""
    frames = last[:, None] + np.arange(first, pred_len + 1)  # [W, P]
    positions = lead[np.maximum(frames, 0)]
    distance = np.linalg.norm(positions - ego_last[:, None, :], axis=-1)
    searched = (frames >= 0) & (np.arange(frames.shape[1]) <= -first)
    nearest = np.where(searched, distance, np.inf).argmin(axis=1)
    valid = np.arange(frames.shape[1]) >= nearest[:, None]
    return positions, valid


def build_windows(
    files: Sequence[Path],
    protocol: WindowProtocol,
    window_filter: WindowFilter | None = None,
    skip_bad_files: bool = False,
    require_lead: bool = True,
) -> Windows:
    """Windows of every recording in ``files``, with a report of what each filter removed.

    A bad file raises DataError naming it, or with ``skip_bad_files`` is reported on stderr
    and in ``report.skipped_files``.
    """
    sources = ((path.name, str(path), partial(load_recording, path, require_lead)) for path in files)
    return _build(sources, protocol, window_filter, skip_bad_files)


def windows_from_recordings(
    recordings: Iterable[tuple[str, np.ndarray]],
    protocol: WindowProtocol,
    window_filter: WindowFilter | None = None,
    skip_bad_files: bool = False,
    require_lead: bool = True,
) -> Windows:
    """``build_windows`` for in-memory ``(name, recording [T, N, 5])`` pairs; each is checked like a file."""
    sources = ((name, name, partial(_checked, recording, name, require_lead)) for name, recording in recordings)
    return _build(sources, protocol, window_filter, skip_bad_files)


def _checked(recording: np.ndarray, name: str, require_lead: bool) -> np.ndarray:
    check_recording(recording, name, require_lead)
    return recording


def _build(
    sources: Iterable[tuple[str, str, Callable[[], np.ndarray]]],
    protocol: WindowProtocol,
    window_filter: WindowFilter | None,
    skip_bad_files: bool,
) -> Windows:
    """Windows of each ``(name, label for errors, load)`` source; ``load`` raises DataError on a bad recording."""

    def load(source: tuple[str, str, Callable[[], np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        _, label, read = source
        recording = read()
        starts = start_frames(len(recording), protocol)
        if starts.size == 0:
            raise DataError(
                f"{label}: recording of {len(recording)} frames is shorter than one window "
                f"({protocol.obs_len} observed + {protocol.pred_len} predicted + 1)"
            )
        return recording, starts

    report = FilterReport()
    parts: list[tuple[Any, ...]] = []
    for (name, _, _), (recording, starts) in report.read_each(sources, load, skip_bad_files, name=lambda source: source[0]):
        report.candidates += starts.size
        if window_filter is not None:
            kept = np.asarray(window_filter(name, recording, starts), bool)
            report.removed[protocol.filter] = report.removed.get(protocol.filter, 0) + int((~kept).sum())
            starts = starts[kept]
        if starts.size:
            plan = cut_lead_plans(recording, protocol, starts) if protocol.lead_plan_from is not None else (None, None, None)
            parts.append((*cut_windows(recording, protocol, starts), starts, name, *plan))
    if window_filter is not None:
        report.removed.setdefault(protocol.filter, 0)
    return Windows(_concatenate(parts, protocol), protocol.to_dict(), report)


def _concatenate(parts: list[tuple[Any, ...]], protocol: WindowProtocol) -> Batch:
    if not parts:
        raise DataError("no windows: every recording was skipped or too short")
    num = max(p[0].shape[2] for p in parts)
    total = sum(len(p[3]) for p in parts)
    obs = np.zeros((total, protocol.obs_len, num, 2))
    mask = np.zeros((total, num), bool)
    futures, starts, sources = [], [], []
    row = 0
    for part_obs, part_mask, future, part_starts, name, *_ in parts:
        width = part_obs.shape[2]
        obs[row : row + len(part_starts), :, :width] = part_obs
        mask[row : row + len(part_starts), :width] = part_mask
        row += len(part_starts)
        futures.append(future)
        starts.append(part_starts)
        sources.extend([name] * len(part_starts))
    classes = np.full(mask.shape, VehicleClass.OTHER, np.int8)
    classes[:, 0] = VehicleClass.EGO
    if protocol.fixed_rows > 1:
        classes[:, 1] = VehicleClass.LEAD
    lead_plan = lead_future = None
    if protocol.lead_plan_from is not None:
        lead_plan = LeadPlan(
            np.concatenate([p[5] for p in parts]), np.concatenate([p[6] for p in parts]), protocol.lead_plan_from, protocol.frame_rate
        )
        lead_future = np.concatenate([p[7] for p in parts])
    return Batch(
        obs, classes, mask, protocol.pred_len, np.concatenate(futures), tuple(sources), np.concatenate(starts), lead_plan, lead_future
    )
