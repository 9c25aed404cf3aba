"""Realism of simulated drivers against the real drivers: WOSAC's method adapted to one simulated ego.

The Waymo Open Sim Agents Challenge scores a simulator by how likely the logged behaviour is under
the distribution of its rollouts: per feature, a histogram of the simulated values with fixed bins
and a small pseudocount, the likelihood of the logged value under it, exp(mean log-likelihood),
and a weighted mean over features (the meta score, in [0, 1]). Here the logged behaviour is one
real driver of a FollowMe recording and the rollouts are simulated drivers of that recording:

- every trace is placed on the route by the lead's progress along its path
  (``placement.place_route``); a frame falls into the stretch of route (``STRETCH_FT``) where the
  lead is, so the frames compared are those where the lead was at the same place;
- the rollout's warm start (``Rollouts.warm_frames``, the real driver's) and ``SETTLE_S`` after it,
  while the rollout still carries the real driver's speed and gap, are not scored;
- per frame: the features of ``features.trace_features`` (``FRAME_FEATURES``, each with fixed
  bins); per trace: a collision with the lead or another vehicle (overlapping 15 x 6 ft boxes,
  ``collisions.collisions``) over the scored frames; per trace and stretch: a lane exit (the
  centre more than half a lane from the lead's path); each event a two-bin histogram;
- the reference sets are on one footing: a route and condition has only n = 4-8 real drivers, so
  the **ceiling** scores a real driver against the R = n - 1 others, the simulator is scored with R
  of its rollouts (averaged over subsets), and the **floor** is R copies of one other driver's log
  (a simulator with no spread; averaged over the other drivers). ``normalised`` is
  (sim - floor) / (ceiling - floor): 1 is as realistic as another real driver, 0 no better than
  replaying one of them.

Every constant below is the definition: tests/test_realism.py freezes it (a hand-made set of
traces with their exact scores), so changing a bin, the pseudocount or a weight fails that test.
Feet, seconds, frames at the recording's frame rate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from followme_core.errors import DataError, OptionError
from followme_core.simulation.placement import RoutePlacement, frame_shift, place_route
from followme_core.simulation.collisions import collisions, replayed_others
from followme_core.simulation.features import trace_features
from followme_core.simulation.rollout import DEFAULT_OBS_LEN
from followme_core.whatif import LANE_WIDTH_FT

#: Stretch of route (ft of the lead's progress) that gets its own histograms: about 6 s at 30 mph,
#: short enough to separate a turn from the straight before it.
STRETCH_FT = 250.0
#: Seconds after the warm start that are not scored: the rollout still carries the real driver's
#: speed and gap there (a 3 s horizon and a few re-plans).
SETTLE_S = 10.0
#: Added to every bin's count before normalising (WOSAC's small pseudocount): an empty bin is
#: unlikely, never impossible.
PSEUDOCOUNT = 0.1


@dataclass(frozen=True)
class Bins:
    """``count`` equal bins over ``[low, high]``; finite values outside go to the end bins; NaN and inf
    (no value: ``nearest_other_ft`` where no other vehicle is there) to none, so they are not scored."""

    low: float
    high: float
    count: int

    def index(self, values: np.ndarray) -> np.ndarray:
        """``[...]`` int bin of each value, -1 for NaN and inf."""
        values = np.asarray(values, float)
        width = (self.high - self.low) / self.count
        with np.errstate(invalid="ignore"):
            position = np.clip((np.where(np.isfinite(values), values, self.low) - self.low) / width, 0, self.count - 1)
        return np.where(np.isfinite(values), np.floor(position), -1).astype(np.int64)


#: Per-frame features (``trace_features``' keys) and their fixed bins.
FRAME_FEATURES: dict[str, Bins] = {
    "speed_ft_s": Bins(0.0, 90.0, 30),
    "accel_ft_s2": Bins(-15.0, 15.0, 30),
    "jerk_ft_s3": Bins(-30.0, 30.0, 30),
    "yaw_rate_rad_s": Bins(-0.6, 0.6, 24),
    "time_gap_s": Bins(0.0, 15.0, 30),
    "gap_along_path_ft": Bins(0.0, 600.0, 30),
    "lateral_offset_ft": Bins(-12.0, 12.0, 24),
    "nearest_other_ft": Bins(0.0, 300.0, 30),
}
#: Events, each a two-bin histogram (it happens or not) per trace ("trace": over the scored frames) or
#: per trace and stretch of route ("stretch"). Every real driver's centre leaves the lane somewhere on the
#: route (0.7-9% of frames, at the turns), so a lane exit counts per stretch, where it tells turns apart.
EVENTS: dict[str, str] = {"collision": "trace", "lane_exit": "stretch"}
#: Weights of the meta score (sum 1): following (gaps) and safety (events) weigh most, as WOSAC weighs
#: collisions and off-road most; the jerk and yaw rate, noisy by central differences at 10 Hz, least.
WEIGHTS: dict[str, float] = {
    "speed_ft_s": 0.10,
    "accel_ft_s2": 0.10,
    "jerk_ft_s3": 0.05,
    "yaw_rate_rad_s": 0.05,
    "time_gap_s": 0.15,
    "gap_along_path_ft": 0.10,
    "lateral_offset_ft": 0.10,
    "nearest_other_ft": 0.05,
    "collision": 0.15,
    "lane_exit": 0.15,
}
SCORE_NAMES = (*FRAME_FEATURES, *EVENTS, "meta")


@dataclass(frozen=True)
class PlacedTraces:
    """D traces (real drivers or rollouts) over T frames of one recording, placed on its route.

    Attributes:
        recording: the recording whose frames (lead, other vehicles) the traces are driven against.
        lead_progress_ft: ``[T]`` the lead's route progress at each frame (``placement.lead_progress``).
        features: ``FRAME_FEATURES`` name -> ``[D, T]`` values.
        event_frames: ``EVENTS`` name -> ``[D, T]`` bool, the frames where it happens (counted over
            the frames a score uses).
        scored: ``[D, T]`` bool, the frames that count (after the warm start and settling, and
            where the trace exists).
    """

    recording: str
    lead_progress_ft: np.ndarray
    features: dict[str, np.ndarray]
    event_frames: dict[str, np.ndarray]
    scored: np.ndarray

    @property
    def drivers(self) -> int:
        return int(self.scored.shape[0])

    def rows(self, index: np.ndarray | Sequence[int]) -> PlacedTraces:
        """The traces ``index`` only."""
        index = np.asarray(index, np.int64)
        return replace(
            self,
            features={k: v[index] for k, v in self.features.items()},
            event_frames={k: v[index] for k, v in self.event_frames.items()},
            scored=self.scored[index],
        )

    def scored_from(self, frame: int) -> PlacedTraces:
        """The same traces with the frames before ``frame`` (an index into T) not scored."""
        keep = np.arange(self.scored.shape[1]) >= frame
        return replace(self, scored=self.scored & keep[None])


def event_frames(
    ego: np.ndarray, lead: np.ndarray, others: np.ndarray | None, lateral_offset_ft: np.ndarray, frame_rate: float
) -> dict[str, np.ndarray]:
    """``EVENTS`` -> ``[D, T]`` bool for traces ``ego [D, T, 2]``: a collision (its 15 x 6 ft box overlaps the
    lead's or another vehicle's, ``collisions.collisions``) and out of the lane (``|lateral_offset_ft [D, T]|``
    above half of ``LANE_WIDTH_FT``), at each frame."""
    with_lead, with_other = collisions(ego, lead, others, frame_rate)
    return {"collision": with_lead | with_other, "lane_exit": np.abs(np.nan_to_num(lateral_offset_ft)) > LANE_WIDTH_FT / 2}


def place_traces(
    recording: str,
    ego: np.ndarray,
    lead: np.ndarray,
    others: np.ndarray | None,
    lead_progress_ft: np.ndarray,
    scored: np.ndarray,
    frame_rate: float,
) -> PlacedTraces:
    """Features and events of traces ``ego [D, T, 2]`` (ft) driven against ``lead [T, 2]`` and ``others
    [T, M, 2]`` (or None) of one recording, the lead at route progress ``lead_progress_ft [T]``; ``scored
    [D, T]`` (or ``[T]``) bool marks the frames that count."""
    ego = np.asarray(ego, float)
    if ego.ndim != 3 or ego.shape[-1] != 2 or lead.shape != (ego.shape[1], 2):
        raise DataError(f"{recording}: traces must be [D, T, 2] against a lead of [T, 2]; got {ego.shape} and {lead.shape}")
    if ego.shape[1] < 3:
        raise DataError(f"{recording}: traces of {ego.shape[1]} frames are too short for central differences (at least 3)")
    scored = np.broadcast_to(np.asarray(scored, bool), ego.shape[:2]).copy()
    # The recordings' other rows hold one-frame ghosts: only the vehicles the engine's collision check sees count.
    valid = None if others is None else replayed_others(others, frame_rate)[1]
    computed = trace_features(ego, lead, others, valid, frame_rate)
    features = {name: np.asarray(computed[name], float).reshape(ego.shape[:2]) for name in FRAME_FEATURES}
    events = event_frames(ego, lead, others, features["lateral_offset_ft"], frame_rate)
    return PlacedTraces(recording, np.asarray(lead_progress_ft, float), features, events, scored)


def stretch_of(progress_ft: np.ndarray) -> np.ndarray:
    """``[...]`` int stretch of route (``STRETCH_FT`` each, from the route's start) of each progress."""
    return np.floor(np.maximum(np.asarray(progress_ft, float), 0.0) / STRETCH_FT).astype(np.int64)


def scored_frames(target: PlacedTraces, others: Sequence[PlacedTraces]) -> np.ndarray:
    """``[T]`` bool: the target's scored frames (row 0) whose stretch of route every one of ``others``
    has a scored frame in, at or after the lead's place at the target's first scored frame (so the
    ceiling, the floor and every simulator score the same frames)."""
    mask = target.scored[0].copy()
    if not mask.any():
        return mask
    start = target.lead_progress_ft[np.argmax(mask)]
    stretch = stretch_of(target.lead_progress_ft)
    for other in others:
        frames = other.scored.any(0) & (other.lead_progress_ft >= start)
        mask &= np.isin(stretch, np.unique(stretch_of(other.lead_progress_ft[frames])))
    return mask


def score(target: PlacedTraces, references: Sequence[tuple[PlacedTraces, int]], frames: np.ndarray) -> dict[str, float]:
    """Per-feature and meta realism of the target's trace (row 0) under the reference traces.

    ``references``: (traces, copies) pairs, every row of each counted ``copies`` times. A frame of a
    reference counts where it is scored and the lead is at or past its place at the target's first
    scored frame in ``frames [T]`` (the target's frames to score, ``scored_frames``). Per feature:
    exp(mean over those frames of the log of the probability, under the histogram of the
    references' values in that frame's stretch of route, of the target's value's bin); per event:
    exp(mean log) of the probability of the target's outcome (over ``frames``, per trace or per
    stretch, ``EVENTS``) under the references' two-bin histogram of theirs (each over the frames it
    counts). NaN where the target has no finite value to score; ``meta``: the ``WEIGHTS``-weighted
    mean of the finite ones.
    """
    frames = np.asarray(frames, bool)
    if not frames.any():
        raise DataError(f"{target.recording}: no frame left to score (the trace is too short for the warm start and settling)")
    start = target.lead_progress_ft[np.argmax(frames)]
    target_stretch = stretch_of(target.lead_progress_ft)
    stretches = int(max([target_stretch.max(), *(stretch_of(r.lead_progress_ft).max() for r, _ in references)])) + 1
    scores: dict[str, float] = {}
    used = [traces.scored & (traces.lead_progress_ft >= start)[None] for traces, _ in references]  # [D, T] each
    for name, bins in FRAME_FEATURES.items():
        counts = np.zeros(stretches * bins.count)
        for (traces, copies), frames_used in zip(references, used):
            index = bins.index(traces.features[name])
            keep = frames_used & (index >= 0)
            cells = (stretch_of(traces.lead_progress_ft)[None] * bins.count + index)[keep]
            counts += copies * np.bincount(cells, minlength=counts.size)
        table = counts.reshape(stretches, bins.count) + PSEUDOCOUNT
        probability = table / table.sum(1, keepdims=True)
        index = bins.index(target.features[name][0])
        use = frames & (index >= 0)
        scores[name] = float(np.exp(np.log(probability[target_stretch[use], index[use]]).mean())) if use.any() else math.nan
    for name, scope in EVENTS.items():
        cells = stretches if scope == "stretch" else 1
        happened, present = np.zeros(cells), np.zeros(cells)
        for (traces, copies), frames_used in zip(references, used):
            cell = _event_cells(traces, cells)  # [D, T]: trace and stretch
            happened += copies * np.bincount(np.unique(cell[frames_used & traces.event_frames[name]]) % cells, minlength=cells)
            present += copies * np.bincount(np.unique(cell[frames_used]) % cells, minlength=cells)
        p_event = (happened + PSEUDOCOUNT) / (present + 2 * PSEUDOCOUNT)
        cell = _event_cells(target, cells)[0]
        outcome = np.bincount(cell[frames & target.event_frames[name][0]], minlength=cells) > 0
        likelihood = np.where(outcome, p_event, 1.0 - p_event)[np.unique(cell[frames])]
        scores[name] = float(np.exp(np.log(likelihood).mean()))
    scores["meta"] = meta_score(scores)
    return scores


def _event_cells(traces: PlacedTraces, cells: int) -> np.ndarray:
    """``[D, T]`` int: trace d's cell of each frame, ``d * cells`` plus its stretch of route (0 where ``cells`` is 1)."""
    stretch = stretch_of(traces.lead_progress_ft) if cells > 1 else np.zeros(len(traces.lead_progress_ft), np.int64)
    return np.arange(traces.drivers)[:, None] * cells + stretch[None]


def meta_score(scores: Mapping[str, float]) -> float:
    """The ``WEIGHTS``-weighted mean of the finite per-feature scores (NaN if none is)."""
    finite = {k: w for k, w in WEIGHTS.items() if math.isfinite(scores.get(k, math.nan))}
    if not finite:
        return math.nan
    return float(sum(w * scores[k] for k, w in finite.items()) / sum(finite.values()))


def rollout_subsets(drivers: int, size: int, count: int, seed: int) -> list[np.ndarray]:
    """``count`` subsets of ``size`` of ``drivers`` rollouts (every one when there are at most ``count``),
    each sorted, from ``seed``: the simulator is scored with as many rollouts as the ceiling has real drivers."""
    if size < 1:
        raise OptionError(f"subsets of {size} rollouts: need at least one")
    if drivers < size:
        raise OptionError(
            f"the simulator has {drivers} rollouts, fewer than the R = {size} real drivers it is compared with; simulate more drivers"
        )
    if math.comb(drivers, size) <= count:
        from itertools import combinations

        return [np.array(c) for c in combinations(range(drivers), size)]
    rng = np.random.default_rng(seed)
    return [np.sort(rng.choice(drivers, size, replace=False)) for _ in range(count)]


def _mean_scores(runs: Sequence[Mapping[str, float]]) -> dict[str, float]:
    return {
        name: float(np.nanmean([run[name] for run in runs])) if any(math.isfinite(run[name]) for run in runs) else math.nan
        for name in SCORE_NAMES
    }


@dataclass(frozen=True)
class RecordingRealism:
    """One recording's scores (``SCORE_NAMES`` -> value): its real driver under the simulator's rollouts
    (mean over R-subsets), under the R other real drivers of its route and condition (ceiling), and
    under R copies of one of them (floor, mean over them)."""

    recording: str
    condition: str
    references: int
    frames: int
    simulator: dict[str, float] | None
    ceiling: dict[str, float]
    floor: dict[str, float]


def score_recording(
    target: PlacedTraces,
    others: Sequence[PlacedTraces],
    simulated: PlacedTraces | None,
    condition: str,
    first_scored_frame: int,
    subsets: int = 8,
    seed: int = 0,
) -> RecordingRealism:
    """Score the real driver ``target`` (one row, its whole recording) against the simulator's
    ``simulated`` rollouts of its recording (or None: ceiling and floor only), the ceiling and the
    floor. ``others``: the other real drivers of its route and condition, R = len(others);
    ``first_scored_frame``: index into the target's frames of the first frame that counts."""
    if not others:
        raise DataError(f"{target.recording}: no other real driver of its route and condition ({condition}) to compare with")
    target = target.scored_from(first_scored_frame)
    frames = scored_frames(target, others)
    if not frames.any():
        raise DataError(f"{target.recording}: no frame left to score after the first {first_scored_frame} (the trace is too short)")
    size = len(others)
    ceiling = score(target, [(other, 1) for other in others], frames)
    floor = _mean_scores([score(target, [(other, size)], frames) for other in others])
    sim = None
    if simulated is not None:
        sim = _mean_scores(
            [score(target, [(simulated.rows(rows), 1)], frames) for rows in rollout_subsets(simulated.drivers, size, subsets, seed)]
        )
    return RecordingRealism(target.recording, condition, size, int(frames.sum()), sim, ceiling, floor)


def normalised(simulator: float, ceiling: float, floor: float) -> float:
    """(sim - floor) / (ceiling - floor): 1 as realistic as another real driver, 0 as one replayed log; NaN if ceiling = floor."""
    spread = ceiling - floor
    return float((simulator - floor) / spread) if abs(spread) > 1e-12 else math.nan


@dataclass(frozen=True)
class Interval:
    value: float
    low: float
    high: float

    def to_dict(self) -> dict[str, float]:
        return {"value": self.value, "low": self.low, "high": self.high}


@dataclass(frozen=True)
class SplitRealism:
    """Means over recordings, per score name, with bootstrap 95% intervals (recordings resampled)."""

    recordings: list[RecordingRealism]
    simulator: dict[str, Interval] | None
    ceiling: dict[str, Interval]
    floor: dict[str, Interval]
    normalised: dict[str, Interval] | None
    resamples: int
    seed: int


def summarise(recordings: Sequence[RecordingRealism], resamples: int = 2000, seed: int = 0, level: float = 0.95) -> SplitRealism:
    """Mean of each score over ``recordings`` for the simulator, ceiling and floor, and normalised
    (sim - floor) / (ceiling - floor) of those means, each with a percentile interval over
    ``resamples`` resamplings of the recordings with replacement (``seed``: the same intervals every run)."""
    if not recordings:
        raise DataError("no recording to summarise")
    if resamples < 1:
        raise OptionError(f"resamples: {resamples}, need at least 1")
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(recordings), size=(resamples, len(recordings)))
    has_sim = all(r.simulator is not None for r in recordings)

    def table(kind: str) -> np.ndarray:  # [N, scores]
        return np.array([[getattr(r, kind)[name] for name in SCORE_NAMES] for r in recordings], float)

    tables = {kind: table(kind) for kind in (("simulator",) if has_sim else ()) + ("ceiling", "floor")}
    with np.errstate(invalid="ignore"), _quiet_nanmean():
        means = {kind: np.nanmean(values, axis=0) for kind, values in tables.items()}
        boot = {kind: np.nanmean(values[draws], axis=1) for kind, values in tables.items()}  # [resamples, scores]
        if has_sim:
            spread = means["ceiling"] - means["floor"]
            means["normalised"] = np.where(
                np.abs(spread) > 1e-12, (means["simulator"] - means["floor"]) / np.where(spread == 0, 1, spread), np.nan
            )
            bspread = boot["ceiling"] - boot["floor"]
            boot["normalised"] = np.where(
                np.abs(bspread) > 1e-12, (boot["simulator"] - boot["floor"]) / np.where(bspread == 0, 1, bspread), np.nan
            )
    tail = (1 - level) / 2

    def intervals(kind: str) -> dict[str, Interval]:
        out = {}
        for j, name in enumerate(SCORE_NAMES):
            column = boot[kind][:, j]
            column = column[np.isfinite(column)]
            low, high = np.quantile(column, [tail, 1 - tail]) if column.size else (math.nan, math.nan)
            out[name] = Interval(float(means[kind][j]), float(low), float(high))
        return out

    return SplitRealism(
        list(recordings),
        intervals("simulator") if has_sim else None,
        intervals("ceiling"),
        intervals("floor"),
        intervals("normalised") if has_sim else None,
        resamples,
        seed,
    )


class _quiet_nanmean:
    """Silences numpy's 'Mean of empty slice' for score columns that are NaN everywhere (no traffic)."""

    def __enter__(self) -> None:
        import warnings

        self._catch = warnings.catch_warnings()
        self._catch.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc: object) -> None:
        self._catch.__exit__(*exc)


@dataclass(frozen=True)
class RealDrivers:
    """Every real driver of the given recordings, placed on its route and condition's route axis.

    Attributes:
        recordings: name -> ``[T, N, 5]`` recording (row 0 the driver, row 1 the lead, rows 2.. others).
        conditions: name -> its route and condition (for example "LR NO 30 mph"): drivers compared share one.
        placements: condition -> its ``placement.RoutePlacement``.
        traces: name -> its real driver as ``PlacedTraces`` (one row, every frame scored).
        frame_rate: frames per second.
    """

    recordings: dict[str, np.ndarray]
    conditions: dict[str, str]
    placements: dict[str, RoutePlacement]
    traces: dict[str, PlacedTraces]
    frame_rate: float

    def others(self, name: str) -> list[str]:
        """The other recordings of ``name``'s route and condition, sorted."""
        if name not in self.conditions:
            raise DataError(f"{name}: not among the real recordings placed ({len(self.conditions)} of them)")
        return sorted(other for other, c in self.conditions.items() if c == self.conditions[name] and other != name)


def _others_of(recording: np.ndarray) -> np.ndarray | None:
    return recording[:, 2:, :2] if recording.shape[1] > 2 else None


def real_drivers(recordings: Mapping[str, np.ndarray], conditions: Mapping[str, str], frame_rate: float) -> RealDrivers:
    """Place every recording's real driver: ``recordings`` name -> ``[T, N, 5]``, ``conditions`` name -> its
    route and condition. DataError when a condition's leads did not share a plan (``placement.place_route``)."""
    missing = sorted(set(recordings) - set(conditions))
    if missing:
        raise DataError(f"{missing[0]}: no route and condition given for it")
    placements: dict[str, RoutePlacement] = {}
    for condition in sorted(set(conditions[name] for name in recordings)):
        group = {name: recordings[name][:, 1, :2] for name in recordings if conditions[name] == condition}
        placements[condition] = place_route(group, frame_rate)
    traces = {}
    for name, recording in recordings.items():
        progress = placements[conditions[name]].lead_progress_ft[name]
        traces[name] = place_traces(name, recording[None, :, 0, :2], recording[:, 1, :2], _others_of(recording), progress, True, frame_rate)
    return RealDrivers(dict(recordings), {name: conditions[name] for name in recordings}, placements, traces, frame_rate)


def settle_frames(frame_rate: float) -> int:
    """Frames of ``SETTLE_S`` at ``frame_rate``."""
    return int(round(SETTLE_S * frame_rate))


def placed_rollouts(rollouts: Any, real: RealDrivers, candidate: int = 0) -> tuple[PlacedTraces, int]:
    """The unedited candidate's rollouts (``Rollouts``, from ``simulate``) placed on their recording's
    route, scored from the warm start plus ``SETTLE_S`` on, and that first scored frame as an index
    into the recording's frames."""
    name = rollouts.recording
    if name not in real.recordings:
        raise DataError(f"{name}: the rollouts' recording is not among the real recordings placed")
    if rollouts.labels[candidate] != "recorded":
        raise OptionError(f"realism scores the unedited candidate; candidate {candidate} is {rollouts.labels[candidate]!r}")
    if abs(rollouts.frame_rate - real.frame_rate) > 1e-9:
        raise DataError(f"{name}: rollouts at {rollouts.frame_rate:g} Hz, the recordings at {real.frame_rate:g} Hz")
    recording = real.recordings[name]
    frames = np.asarray(rollouts.frames, np.int64)
    if frames.min() < 0 or frames.max() >= len(recording):
        raise DataError(f"{name}: the rollouts cover frames {frames.min()}-{frames.max()}, the recording has {len(recording)}")
    first = rollouts.warm_frames + settle_frames(real.frame_rate)
    if first >= len(frames):
        raise DataError(
            f"{name}: rollouts of {len(frames)} frames are too short to score (the warm start and {SETTLE_S:g} s of settling take {first})"
        )
    progress = real.placements[real.conditions[name]].lead_progress_ft[name][frames]
    others = _others_of(recording)
    scored = np.arange(len(frames)) >= first
    traces = place_traces(
        name,
        rollouts.ego[candidate],
        rollouts.lead[candidate],
        None if others is None else others[frames],
        progress,
        scored,
        real.frame_rate,
    )
    return traces, int(frames[0]) + first


def replay_rollouts(name: str, real: RealDrivers, warm_frames: int = DEFAULT_OBS_LEN) -> tuple[PlacedTraces, int]:
    """The replay simulator for recording ``name``: each other real driver of its route and condition,
    shifted in time by a constant number of frames so that its lead is where this recording's lead is
    (``placement.frame_shift``), driven against this recording's lead and other vehicles; one row per
    other driver, scored where the shifted log exists from ``warm_frames`` plus ``SETTLE_S`` on (as
    a rollout from the recording's start is), and that first scored frame."""
    others = real.others(name)
    if not others:
        raise DataError(f"{name}: no other real driver of its route and condition ({real.conditions[name]}) to replay")
    recording = real.recordings[name]
    progress = real.placements[real.conditions[name]].lead_progress_ft
    frames = np.arange(len(recording))
    first = warm_frames + settle_frames(real.frame_rate)
    ego, scored = np.empty((len(others), len(recording), 2)), np.empty((len(others), len(recording)), bool)
    for row, other in enumerate(others):
        source = frames + frame_shift(progress[other], progress[name], real.frame_rate)
        scored[row] = (source >= 0) & (source < len(real.recordings[other])) & (frames >= first)
        ego[row] = real.recordings[other][np.clip(source, 0, len(real.recordings[other]) - 1), 0, :2]
    traces = place_traces(name, ego, recording[:, 1, :2], _others_of(recording), progress[name], scored, real.frame_rate)
    return traces, first


def definition_dict() -> dict[str, Any]:
    """The frozen definition (``STRETCH_FT``, ``SETTLE_S``, ``PSEUDOCOUNT``, bins, events, weights), JSON-ready."""
    return {
        "stretch_ft": STRETCH_FT,
        "settle_s": SETTLE_S,
        "pseudocount": PSEUDOCOUNT,
        "bins": {name: {"low": b.low, "high": b.high, "count": b.count} for name, b in FRAME_FEATURES.items()},
        "events": dict(EVENTS),
        "weights": dict(WEIGHTS),
    }


def summary_dict(summary: SplitRealism) -> dict[str, Any]:
    """``summarise``'s result, JSON-ready: per score name the simulator, ceiling, floor and normalised
    mean with its interval (``summary``), the meta score's alone (``meta``) and every recording's scores."""
    kinds = {"simulator": summary.simulator, "ceiling": summary.ceiling, "floor": summary.floor, "normalised": summary.normalised}
    table = {name: {kind: (values[name].to_dict() if values else None) for kind, values in kinds.items()} for name in SCORE_NAMES}
    rows = []
    for r in summary.recordings:
        row: dict[str, Any] = {"recording": r.recording, "condition": r.condition, "references": r.references, "frames": r.frames}
        row.update(simulator=r.simulator, ceiling=r.ceiling, floor=r.floor)
        if r.simulator is not None:
            row["normalised"] = {n: normalised(r.simulator[n], r.ceiling[n], r.floor[n]) for n in SCORE_NAMES}
        rows.append(row)
    return {"meta": table["meta"], "summary": table, "recordings": rows, "resamples": summary.resamples, "interval_seed": summary.seed}


def following_medians(ego: np.ndarray, lead: np.ndarray, frame_rate: float) -> dict[str, float]:
    """Median time gap (s: distance to the lead / own speed, speed floored at 5 ft/s, as
    ``trace_features``) and distance gap (ft, centre to centre) over the frames of ``ego [D, T, 2]``
    (per trace, then the median over the D traces) behind ``lead [T, 2]``."""
    ego = np.asarray(ego, float)
    features = trace_features(ego, lead, None, None, frame_rate)
    time_gap = np.median(np.asarray(features["time_gap_s"]).reshape(len(ego), -1), axis=1)
    distance = np.median(np.linalg.norm(ego - lead[None], axis=-1), axis=1)
    return {"time_gap_s": float(np.median(time_gap)), "distance_gap_ft": float(np.median(distance))}


def paired_speed_effect(
    medians: Mapping[str, Mapping[str, float]], conditions: Mapping[str, Mapping[str, Any]], resamples: int = 2000, seed: int = 0
) -> dict[str, Any]:
    """The effect of the lead's speed on following, paired within participants: for each participant
    who drove at both 30 and 40 mph, the mean over its recordings at 40 mph of ``medians`` (recording ->
    measure -> per-recording median, e.g. ``following_medians``) less the mean at 30 mph; the mean over
    participants, a bootstrap 95% interval (participants resampled, ``seed``) and how many are negative.

    ``conditions``: recording -> ``{"participant", "speed_mph", ...}`` (``recording_conditions``).
    Used for the real drivers and for simulators' rollouts alike, so the two effects compare.
    """
    by_participant: dict[int, dict[int, list[Mapping[str, float]]]] = {}
    for name, values in medians.items():
        c = conditions[name]
        by_participant.setdefault(int(c["participant"]), {}).setdefault(int(c["speed_mph"]), []).append(values)
    paired = sorted(p for p, speeds in by_participant.items() if {30, 40} <= set(speeds))
    if len(paired) < 2:
        raise DataError(f"{len(paired)} participant(s) drove at both 30 and 40 mph; a paired effect needs at least 2")
    measures = sorted(next(iter(medians.values())))
    effects = np.array(
        [
            [np.mean([v[m] for v in by_participant[p][40]]) - np.mean([v[m] for v in by_participant[p][30]]) for m in measures]
            for p in paired
        ]
    )
    draws = np.random.default_rng(seed).integers(0, len(paired), size=(resamples, len(paired)))
    boot = effects[draws].mean(axis=1)
    low, high = np.quantile(boot, [0.025, 0.975], axis=0)
    return {
        "participants": paired,
        "measures": {
            m: {
                "effect": float(effects[:, j].mean()),
                "low": float(low[j]),
                "high": float(high[j]),
                "negative": int((effects[:, j] < 0).sum()),
                "per_participant": {str(p): float(e) for p, e in zip(paired, effects[:, j])},
            }
            for j, m in enumerate(measures)
        },
        "resamples": resamples,
        "seed": seed,
    }


def condition_spread(
    medians: Mapping[str, Mapping[str, float]], conditions: Mapping[str, str], measure: str = "time_gap_s"
) -> dict[str, dict[str, float]]:
    """Per route and condition: how many recordings, and the mean and SD (ddof 1) of their per-recording ``measure``."""
    groups: dict[str, list[float]] = {}
    for name, values in medians.items():
        groups.setdefault(conditions[name], []).append(values[measure])
    return {
        c: {"recordings": len(v), "mean": float(np.mean(v)), "sd": float(np.std(v, ddof=1)) if len(v) > 1 else math.nan}
        for c, v in sorted(groups.items())
    }
