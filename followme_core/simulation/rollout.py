"""The closed-loop engine: D simulated drivers follow the lead over a whole recording's route.

WOSAC's setting, for one simulated ego: the rollout starts from the real driver's first
``obs_len`` frames (the warm start), then the model predicts the ego from what the simulation has
produced for it, at least once every ``replan_s`` seconds; the frames between two predictions are
the last prediction's. The lead drives its recorded plan, or a whole-route edit of it
(``followme_core.plan_edits``, one candidate per combination), and does not react to the ego, as
FollowMe's lead does not; the other vehicles are replayed from the recording.

Each window the model sees is built as the data set builds its windows, from buffers, not by
re-cutting a recording: the observed rows are the simulated ego, the candidate's lead and the
replayed others within the data set's neighbour radius (``data.windows.nearby_rows``), and the
plan is cut from the candidate's whole-route lead track from ``plan.first_frame`` (-120 at 10 Hz)
through the horizon, valid from where the lead passed nearest the simulated ego
(``data.windows.plan_rows``), so a plan model sees in simulation what it saw in training.

Randomness: driver d has its own stream (seed, d) for the whole rollout, shared by the candidates
(common random numbers: candidates differ by their plans, not their draws). A model whose card's
``noise.held`` is ``"per_driver"`` gets one draw per driver, kept for the whole rollout (a driver's
style; with ``noise.held_dims`` only that many leading dimensions, the rest drawn afresh at each
prediction); otherwise each prediction draws afresh from the driver's stream. Models with explicit noise
(``predict_with_noise``: exported ones) get it from the streams; other predictors draw their own,
keyed per driver (and, for fresh noise, per prediction frame) through the windows' keys.
Feet, seconds, numpy only.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from followme_core.data.recordings import check_recording
from followme_core.data.windows import WindowProtocol, nearby_rows, plan_rows
from followme_core.errors import DataError, OptionError, ShapeError
from followme_core.interfaces import Predictor
from followme_core.lead_plan import LeadPlan, plan_first_frame
from followme_core.paths import CHECKOUT_ROOT, atomic_write_bytes
from followme_core.plan_edits import apply_edits
from followme_core.scene import Batch, VehicleClass
from followme_core.whatif import edit_label, plan_model

#: The simulator model ``followme simulate`` runs when given none (shipped with its card beside it), in the checkout;
#: an install from a wheel looks in the working directory's ``models_onnx/`` (a clone) instead (``api.default_simulator``).
DEFAULT_SIMULATOR = CHECKOUT_ROOT / "models_onnx" / "simulator.onnx"
DEFAULT_REPLAN_S = 1.0
DEFAULT_DRIVERS = 32
#: Most memory (bytes) the rollouts of one call and their measures may take; checked before allocating.
MAX_ROLLOUT_BYTES = 2 * 1024**3
#: Float64 values held per simulated driver-frame by the rollouts and their measures: 2 positions,
#: the features (``features.FEATURES``), the collision flags and the temporaries of the projections.
VALUES_PER_DRIVER_FRAME = 40
#: The ``noise.held`` card value of a model whose noise is one draw per driver, kept for the rollout.
HELD_PER_DRIVER = "per_driver"
#: Observed frames of a plan-reading predictor that does not say (FollowMe's protocol).
DEFAULT_OBS_LEN = WindowProtocol.obs_len


@dataclass(frozen=True)
class Rollouts:
    """C candidates x D drivers driven over frames ``frames`` of one recording.

    Attributes:
        recording: the recording's name (its file stem).
        frames: ``[T]`` int recording frame numbers covered, ``start_frame`` .. the last (the first
            ``warm_frames`` are the real driver's: the warm start).
        warm_frames: how many leading frames are the real driver's, not simulated.
        ego: ``[C, D, T, 2]`` float64 feet, map frame.
        lead: ``[C, T, 2]`` float64 feet: the lead as driven in each candidate.
        labels: ``[C]`` "recorded" for the unedited plan, else the edit label (``whatif.edit_label``).
        edits: ``[C]`` the edits of each candidate (``{}`` for the recorded plan).
        frame_rate: Hz (10 for FollowMe).
        replan_frames: frames between two predictions (the last interval may be shorter).
        model: what drove (``Predictor.describe``), JSON-ready.
    """

    recording: str
    frames: np.ndarray
    warm_frames: int
    ego: np.ndarray
    lead: np.ndarray
    labels: list[str]
    edits: list[dict[str, float]]
    frame_rate: float
    replan_frames: int = 0
    model: dict[str, Any] = field(default_factory=dict)

    @property
    def candidates(self) -> int:
        return self.ego.shape[0]

    @property
    def drivers(self) -> int:
        return self.ego.shape[1]


@dataclass(frozen=True)
class ModelWindow:
    """What the engine needs to know of a model: frames observed and predicted (None: any horizon),
    the plan's first frame, its noise (``noise_dims`` None when the model draws its own) and whether
    that noise is held per driver."""

    obs_len: int
    pred_len: int | None
    plan_first_frame: int
    noise_dims: tuple[int, ...] | None
    held: bool
    #: Leading noise dimensions held per driver where ``held`` (None: all of them).
    held_dims: int | None = None


def model_window(model: Predictor, frame_rate: float, replan_s: float = DEFAULT_REPLAN_S) -> ModelWindow:
    """``model``'s window, from its card (exported models) or its settings (trained predictors); a model that
    predicts any horizon predicts ``replan_s`` seconds at a time."""
    card = getattr(model, "card", None) or {}
    settings = getattr(model, "settings", None)  # an untrained network predictor raises its one-line CheckpointError here

    def read(name: str, default: Any) -> Any:
        for source in (card, vars(settings) if hasattr(settings, "__dict__") else {}):
            if name in source:
                return source[name]
        value = getattr(model, name, None)
        return default if value is None else value

    made_for = getattr(model, "frame_rate", None) or card.get("frame_rate")
    if made_for is not None and abs(float(made_for) - frame_rate) > 1e-9:
        raise OptionError(f"{getattr(model, 'name', 'model')}: made for {float(made_for):g} Hz data; this recording is {frame_rate:g} Hz")
    first = card.get("plan", {}).get("first_frame", read("plan_first_frame", plan_first_frame(frame_rate)))
    noise = card.get("noise", {}) or getattr(model, "noise", {}) or {}
    pred_len = read("pred_len", None)
    dims = getattr(model, "noise_dims", None)
    if callable(dims):  # an eager predictor's noise_dims(pred_len), as export asks it
        dims = dims(int(pred_len) if pred_len is not None else replan_frames(replan_s, frame_rate, None))
    explicit = hasattr(model, "predict_with_noise") and dims is not None
    held = HELD_PER_DRIVER in (noise.get("held"), getattr(model, "noise_held", None))
    held_dims = noise.get("held_dims", getattr(model, "noise_held_dims", None)) if held else None
    noise_dims = tuple(int(d) for d in dims) if explicit else None
    if held_dims is not None and noise_dims is not None and int(held_dims) >= noise_dims[0]:
        held_dims = None  # every dimension held
    return ModelWindow(
        int(read("obs_len", DEFAULT_OBS_LEN)),
        None if pred_len is None else int(pred_len),
        int(first),
        noise_dims,
        held and held_dims is None,
        None if held_dims is None else int(held_dims),
    )


def replan_frames(replan_s: float, frame_rate: float, pred_len: int | None) -> int:
    """``replan_s`` seconds as frames: a whole number, at least one frame, at most the model's horizon."""
    frames = replan_s * frame_rate
    if not np.isfinite(frames) or frames < 1 - 1e-9:
        raise OptionError(f"replan: {replan_s:g} s is shorter than a frame ({1 / frame_rate:g} s at {frame_rate:g} Hz)")
    if abs(frames - round(frames)) > 1e-6:
        raise OptionError(f"replan: {replan_s:g} s is not a whole number of frames ({1 / frame_rate:g} s each at {frame_rate:g} Hz)")
    if pred_len is not None and round(frames) > pred_len:
        raise OptionError(
            f"replan: {replan_s:g} s is longer than the model's horizon ({pred_len} frames, {pred_len / frame_rate:g} s); "
            "a re-plan must come before its prediction runs out"
        )
    return int(round(frames))


def replan_schedule(frames: int, obs_len: int, pred_len: int, every: int) -> list[int]:
    """The trace indices of the last observed frame of each prediction over ``frames`` frames: every ``every``
    frames from the warm start's last (``obs_len - 1``) while the lead's plan still reaches the horizon, and
    a last one ``pred_len`` frames before the end that covers the rest (so the last interval may be shorter)."""
    last_possible = frames - 1 - pred_len
    schedule = list(range(obs_len - 1, last_possible + 1, every))
    if schedule[-1] + every < frames - 1 and schedule[-1] < last_possible:
        schedule.append(last_possible)
    return schedule


def estimate_bytes(candidates: int, drivers: int, frames: int) -> int:
    """Bytes the rollouts of ``candidates x drivers x frames`` and their measures take (an upper estimate)."""
    return candidates * drivers * frames * VALUES_PER_DRIVER_FRAME * 8


def whole_route_plan(recording: np.ndarray, start_frame: int, obs_len: int, frame_rate: float) -> LeadPlan:
    """The lead's recorded track over every frame of ``recording [T, N, 5]`` as one plan (B = 1), frame 0 being the
    warm start's last frame (so a speed edit takes effect from there on, as in ``whatif``)."""
    return LeadPlan(recording[None, :, 1, :2], np.ones((1, len(recording)), bool), -(start_frame + obs_len - 1), frame_rate)


def candidate_leads(
    recording: np.ndarray, start_frame: int, obs_len: int, edits: Sequence[dict[str, float]], frame_rate: float
) -> tuple[np.ndarray, list[str]]:
    """The lead's whole-route track ``[C, T_rec, 2]`` (feet) under each edit combination (``plan_edits.apply_edits``,
    bounds checked there), and the candidates' labels."""
    base = whole_route_plan(recording, start_frame, obs_len, frame_rate)
    leads = np.stack([apply_edits(base, dict(e)).positions[0] for e in edits])
    return leads, [edit_label(e) for e in edits]


def simulate(
    model: Predictor | str | Path,
    recording: np.ndarray,
    name: str,
    *,
    drivers: int = DEFAULT_DRIVERS,
    start_frame: int = 0,
    replan_s: float = DEFAULT_REPLAN_S,
    seed: int = 0,
    edits: Sequence[dict[str, float]] = ({},),
    frame_rate: float = 10.0,
    threads: int = 1,
    max_bytes: int = MAX_ROLLOUT_BYTES,
    require_plan: bool = True,
) -> Rollouts:
    """Closed-loop rollouts of ``drivers`` simulated drivers over ``recording [T_rec, N, 5]`` (the data set's
    layout: row 0 the ego, row 1 the lead, rows 2.. others) from ``start_frame`` to its end, one candidate
    per entry of ``edits`` (``{}``: the recorded plan).

    ``model``: a plan-reading Predictor (eager or ``OnnxPredictor``) or the path of an exported ``.onnx``
    (run with ``threads``). One batched prediction of C x D windows (one sample each) per re-plan.
    Bad input is a one-line DataError (recording) or OptionError (model, options, edits, memory).
    ``require_plan=False`` lets a plan-free predictor drive too (a baseline such as constant velocity,
    which ignores the plan the windows carry); ``max_bytes`` is the memory limit.
    """
    model = plan_model(model, threads)
    if require_plan and getattr(model, "plan_form", None) is None:
        raise OptionError(f"{getattr(model, 'name', 'model')}: reads no lead plan, so it cannot follow the lead's route; use a plan model")
    recording = np.asarray(recording)
    check_recording(recording, name, require_lead=True)
    window = model_window(model, frame_rate, replan_s)
    every = replan_frames(replan_s, frame_rate, window.pred_len)
    pred_len = window.pred_len or every
    obs_len = window.obs_len
    if not 0 <= start_frame < len(recording):
        raise OptionError(f"start frame: {name} has frames 0 .. {len(recording) - 1}, not {start_frame}")
    frames = len(recording) - start_frame
    if frames < obs_len + pred_len:
        raise DataError(
            f"{name}: {frames} frames from frame {start_frame}, fewer than the model's {obs_len} observed + {pred_len} predicted "
            f"(one re-plan needs the lead's plan {pred_len / frame_rate:g} s ahead)"
        )
    if drivers < 1:
        raise OptionError(f"drivers: need at least 1, got {drivers}")
    if not edits:
        raise OptionError("edits: give at least one candidate ({} for the recorded plan)")
    needed = estimate_bytes(len(edits), drivers, frames)
    if needed > max_bytes:
        raise OptionError(
            f"memory: {len(edits)} candidates x {drivers} drivers x {frames} frames need about {needed / 1024**3:.1f} GiB, over the "
            f"{max_bytes / 1024**3:.1f} GiB limit; use fewer --drivers or edit values, or a later --start-frame"
        )
    leads, labels = candidate_leads(recording, start_frame, obs_len, edits, frame_rate)
    ego = _drive(model, window, recording, leads, name, drivers, start_frame, every, pred_len, seed, frame_rate)
    return Rollouts(
        name,
        np.arange(start_frame, len(recording)),
        obs_len,
        ego,
        np.ascontiguousarray(leads[:, start_frame:]),
        labels,
        [dict(e) for e in edits],
        float(frame_rate),
        every,
        model.describe(),
    )


def _drive(
    model: Predictor,
    window: ModelWindow,
    recording: np.ndarray,
    leads: np.ndarray,
    name: str,
    drivers: int,
    start_frame: int,
    every: int,
    pred_len: int,
    seed: int,
    frame_rate: float,
) -> np.ndarray:
    """The rollout loop: ``[C, D, T, 2]`` ego positions (feet), the first ``obs_len`` the real driver's."""
    count, obs_len = len(leads), window.obs_len
    frames = len(recording) - start_frame
    windows = count * drivers
    ego = np.empty((count, drivers, frames, 2))
    ego[:, :, :obs_len] = recording[start_frame : start_frame + obs_len, 0, :2]
    others = recording[:, 2:, :2]
    protocol = WindowProtocol(pred_len=pred_len, obs_len=obs_len, lead_plan_from=window.plan_first_frame, frame_rate=frame_rate)
    schedule = replan_schedule(frames, obs_len, pred_len, every)
    noise = _driver_noise(window, seed, drivers, len(schedule))
    sources = tuple(f"{name}#driver{d}" for _ in range(count) for d in range(drivers))
    rows = 2 + others.shape[1]
    observed = np.empty((count, drivers, obs_len, rows, 2))
    for step, now in enumerate(schedule):
        frame = start_frame + now  # the recording frame of the last observed one
        seen = slice(frame - obs_len + 1, frame + 1)
        observed[:, :, :, 0] = ego[:, :, now - obs_len + 1 : now + 1]
        observed[:, :, :, 1] = leads[:, None, seen]
        observed[:, :, :, 2:] = others[seen]
        obs, mask = nearby_rows(observed.reshape(windows, obs_len, rows, 2), protocol)
        classes = np.full(mask.shape, VehicleClass.OTHER, np.int8)
        classes[:, 0], classes[:, 1] = VehicleClass.EGO, VehicleClass.LEAD
        last = np.full(drivers, frame)
        plans = [plan_rows(leads[c], ego[c, :, now], last, protocol.lead_plan_from, pred_len) for c in range(count)]
        plan = LeadPlan(np.concatenate([p[0] for p in plans]), np.concatenate([p[1] for p in plans]), protocol.lead_plan_from, frame_rate)
        # Keyed draws (predictors without explicit noise): per driver, and per prediction unless held.
        keys = np.full(windows, start_frame if window.held else frame)
        batch = Batch(obs, classes, mask, pred_len, None, sources, keys, plan)
        if noise is None:
            future = model.predict(batch, 1, seed)
        else:
            draw = noise[:, 0 if window.held else step]  # [D, *dims]
            future = model.predict_with_noise(batch, np.tile(draw, (count,) + (1,) * (draw.ndim - 1))[:, None])
        if future.shape != (windows, 1, pred_len, 2):
            raise ShapeError(
                f"{getattr(model, 'name', 'model')}: predicted shape {future.shape} for {windows} windows, expected {(windows, 1, pred_len, 2)}"
            )
        until = schedule[step + 1] if step + 1 < len(schedule) else frames - 1
        ego[:, :, now + 1 : until + 1] = future[:, 0, : until - now].reshape(count, drivers, until - now, 2)
    if not np.isfinite(ego).all():
        raise DataError(f"{getattr(model, 'name', 'model')}: predicted non-finite positions in the rollout of {name}")
    return ego


def _driver_noise(window: ModelWindow, seed: int, drivers: int, predictions: int) -> np.ndarray | None:
    """``[D, draws, *noise_dims]`` standard normal draws, driver d's from its own stream (seed, d): one draw
    (held per driver) or one per prediction, whose first ``held_dims`` are the first prediction's throughout
    where only those are held; None for a model that draws its own."""
    if window.noise_dims is None:
        return None
    draws = 1 if window.held else predictions
    noise = np.stack(
        [
            np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, d]))).standard_normal((draws, *window.noise_dims))
            for d in range(drivers)
        ]
    )
    if window.held_dims is not None:
        noise[:, :, : window.held_dims] = noise[:, :1, : window.held_dims]
    return noise


def save_rollouts(rollouts: Rollouts, path: str | Path) -> None:
    """Write ``rollouts`` to ``path`` (.npz, no pickled objects): ``ego [C, D, T, 2]``, ``frames [T]``, ``lead [C, T, 2]``
    (float64 feet, map frame) and ``labels [C]`` (unicode)."""
    buffer = io.BytesIO()
    np.savez(buffer, ego=rollouts.ego, frames=rollouts.frames, lead=rollouts.lead, labels=np.array(rollouts.labels, dtype=str))
    atomic_write_bytes(Path(path), buffer.getvalue())
