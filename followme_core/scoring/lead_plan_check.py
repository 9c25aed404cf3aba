"""Does the lead react to the ego? The per-window check of issue 17's data finding.

For each window, the lead's future speed residual is its speed over the predicted frames minus the
mean speed that the leads of the same condition (other recordings, leave-one-recording-out) drove
at the same place along the route. If the lead drives a plan that does not wait for the driver,
the residual does not depend on the ego's gap to the lead; the check regresses it on the gap.
Feet, seconds; positions along the route are the lead's distance driven since its recording began.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from followme_core.errors import OptionError
from followme_core.scene import Batch

#: Width (ft) of the route-position bins of the speed profiles.
BIN_FT = 20.0


@dataclass(frozen=True)
class LeadReactionCheck:
    """The regression of the lead's future speed residual (ft/s) on the ego's gap to the lead, over windows.

    ``slope_per_100ft``: ft/s of residual per 100 ft of along-path gap; ``correlation`` (Pearson) with
    its 95% interval (Fisher z, treating windows as independent, which overlapping windows are not);
    the same for the time gap (s, gap over the ego's speed); the residual's std and the std of the
    lead's speed itself (ft/s), and the windows with no profile to compare (a condition with one recording).
    """

    windows: int
    slope_per_100ft: float
    correlation: float
    correlation_95: tuple[float, float]
    time_gap_slope_per_s: float
    time_gap_correlation: float
    residual_std: float
    lead_speed_std: float
    mean_gap_ft: float
    without_profile: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _lead_track(recording: np.ndarray, frame_rate: float) -> tuple[np.ndarray, np.ndarray]:
    """The lead's (row 1) distance driven ``[T]`` (ft) and speed ``[T]`` (ft/s, central differences)."""
    step = np.linalg.norm(np.diff(recording[:, 1, :2], axis=0), axis=-1)
    arc = np.concatenate([[0.0], np.cumsum(step)])
    return arc, np.gradient(arc) * frame_rate


def lead_reaction_check(
    windows: Batch, recordings: Iterable[tuple[str, np.ndarray]], condition: Callable[[str], str], frame_rate: float, obs_len: int
) -> LeadReactionCheck:
    """The check over ``windows`` (which need ``lead_plan``); ``recordings`` are every recording the profiles
    come from (the windows' own among them), ``condition(name)`` the key of recordings whose leads share a plan."""
    if windows.lead_plan is None:
        raise OptionError("lead-plan check: these windows carry no lead plan")
    tracks = {name: _lead_track(recording, frame_rate) for name, recording in recordings}
    missing = sorted(set(windows.sources) - set(tracks))
    if missing:
        raise OptionError(f"lead-plan check: no recording for window source {missing[0]!r}")
    bins = int(max(arc[-1] for arc, _ in tracks.values()) // BIN_FT) + 1
    sums, counts = {}, {}
    for name, (arc, speed) in tracks.items():
        index = (arc // BIN_FT).astype(int)
        sums[name], counts[name] = np.bincount(index, speed, bins), np.bincount(index, minlength=bins).astype(float)
    keys = {name: condition(name) for name in tracks}
    totals: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, key in keys.items():
        total = totals.setdefault(key, (np.zeros(bins), np.zeros(bins)))
        total[0][:] += sums[name]
        total[1][:] += counts[name]
    residual, lead_speed, keep = [], [], []
    for i, name in enumerate(windows.sources):
        arc, speed = tracks[name]
        others_sum = totals[keys[name]][0] - sums[name]
        others_count = totals[keys[name]][1] - counts[name]
        frames = int(windows.start_frames[i]) + obs_len + np.arange(windows.pred_len)
        index = (arc[frames] // BIN_FT).astype(int)
        have = others_count[index] > 0
        keep.append(bool(have.all()))
        profile = np.where(have, others_sum[index] / np.maximum(others_count[index], 1.0), np.nan)
        residual.append(float(np.mean(speed[frames] - profile)))
        lead_speed.append(float(np.mean(speed[frames])))
    keep_mask = np.array(keep)
    gap = windows.lead_plan.along(windows.last_ego_position)[:, windows.lead_plan.frame_index(0)]
    ego_speed = np.linalg.norm(windows.obs[:, -1, 0] - windows.obs[:, -2, 0], axis=-1) * frame_rate
    time_gap = gap / np.maximum(ego_speed, 1.0)
    r, g, tg = np.array(residual)[keep_mask], gap[keep_mask], time_gap[keep_mask]
    if r.size < 4:
        raise OptionError(f"lead-plan check: only {r.size} windows have a speed profile from other recordings of their condition")
    slope, correlation = _fit(g / 100.0, r)
    time_slope, time_correlation = _fit(tg, r)
    half = 1.96 / np.sqrt(r.size - 3)
    interval = (float(np.tanh(np.arctanh(correlation) - half)), float(np.tanh(np.arctanh(correlation) + half)))
    return LeadReactionCheck(
        int(r.size),
        slope,
        correlation,
        interval,
        time_slope,
        time_correlation,
        float(r.std()),
        float(np.array(lead_speed)[keep_mask].std()),
        float(g.mean()),
        int((~keep_mask).sum()),
    )


def _fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares slope of ``y`` on ``x`` and their Pearson correlation."""
    x0, y0 = x - x.mean(), y - y.mean()
    slope = float((x0 * y0).sum() / max((x0 * x0).sum(), 1e-12))
    correlation = float((x0 * y0).sum() / max(np.sqrt((x0 * x0).sum() * (y0 * y0).sum()), 1e-12))
    return slope, correlation
