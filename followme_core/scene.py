"""Typed scenes (one observation window) and batches of them.

Units are feet in the map frame; frames are 10 Hz for FollowMe. Row 0 of every scene is the
ego vehicle, the one whose future is predicted.
"""

from __future__ import annotations

import copy
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import IntEnum

import numpy as np

from followme_core.errors import ShapeError, ValueCheckError
from followme_core.lead_plan import DEFAULT_ROUTE_POINTS, DEFAULT_SPACING_FT, LeadPlan, LeadRoute
from followme_core.validation import as_float_array, check_shape


def _check_plan(plan: object, windows: int, pred_len: int | None) -> None:
    if not isinstance(plan, LeadPlan):
        raise ShapeError(f"lead_plan: expected a LeadPlan, got {type(plan).__name__}")
    if len(plan) != windows:
        raise ShapeError(f"lead_plan: holds {len(plan)} windows, expected {windows}")
    if pred_len is not None and plan.pred_len != pred_len:
        raise ShapeError(f"lead_plan: reaches frame {plan.pred_len}, the horizon is {pred_len} frames (first_frame {plan.first_frame})")


def _checked_metadata(metadata: Mapping[str, Sequence[str] | np.ndarray], size: int) -> dict[str, np.ndarray]:
    labels = {name: np.asarray(values) for name, values in metadata.items()}
    for name, values in labels.items():
        check_shape(f"metadata[{name!r}]", values, (size,))
    return labels


class VehicleClass(IntEnum):
    """The class of a vehicle, as the data set's one-hot columns 2..4 encode it."""

    EGO = 0
    LEAD = 1
    OTHER = 2


def _check_classes(name: str, classes: np.ndarray) -> None:
    valid = np.isin(classes, [c.value for c in VehicleClass])
    if not valid.all():
        raise ValueCheckError(f"{name}: class values must be 0 (ego), 1 (lead) or 2 (other), got {np.unique(classes[~valid]).tolist()}")


def near_ego(obs: np.ndarray, radius: float) -> np.ndarray:
    """``[..., N]``: whether each row's mean distance to row 0 (the ego) over the observed frames of ``obs``
    ``[..., T_obs, N, 2]`` is below ``radius`` (same unit); the data sets' neighbour filter (NaN rows are not near)."""
    with np.errstate(invalid="ignore"):
        return np.linalg.norm(obs - obs[..., :1, :], axis=-1).mean(axis=-2) < radius


@dataclass(frozen=True)
class Scene:
    """One observation window.

    Attributes:
        obs: observed positions ``[T_obs, N, 2]`` in feet; row 0 is the ego.
        classes: ``[N]`` VehicleClass values.
        future: the ego's future positions ``[T_pred, 2]`` in feet, or None when unknown.
        source: the recording the window came from (a file name).
        start_frame: the recording frame of ``obs[0]``.
        lead_plan: the lead's plan for this window, a ``LeadPlan`` with B = 1, or None.
        lead_future: the lead's true positions ``[T_pred, 2]`` over the predicted frames, or None.
    """

    obs: np.ndarray
    classes: np.ndarray
    future: np.ndarray | None = None
    source: str = ""
    start_frame: int = 0
    lead_plan: LeadPlan | None = None
    lead_future: np.ndarray | None = None

    def __post_init__(self) -> None:
        sizes: dict[str, int] = {}
        obs = as_float_array("obs", self.obs, (None, "N", 2), sizes)
        classes = np.asarray(self.classes)
        check_shape("classes", classes, ("N",), sizes)
        if not np.issubdtype(classes.dtype, np.integer):
            raise ShapeError(f"classes: expected integer class ids, got dtype {classes.dtype}")
        _check_classes("classes", classes)
        if classes.size == 0 or classes[0] != VehicleClass.EGO:
            raise ValueCheckError("classes: row 0 must be the ego (class 0)")
        object.__setattr__(self, "obs", obs)
        object.__setattr__(self, "classes", classes.astype(np.int8))
        if self.future is not None:
            object.__setattr__(self, "future", as_float_array("future", self.future, (None, 2)))
        if self.lead_plan is not None:
            _check_plan(self.lead_plan, 1, None if self.future is None else self.future.shape[0])
        if self.lead_future is not None:
            pred_len = None if self.future is None else self.future.shape[0]
            object.__setattr__(self, "lead_future", as_float_array("lead_future", self.lead_future, (pred_len, 2)))

    @classmethod
    def from_array(cls, array: np.ndarray, future: np.ndarray | None = None, source: str = "", start_frame: int = 0) -> Scene:
        """Build a scene from the data set's ``[T_obs, N, 5]`` layout (x, y, one-hot class)."""
        array = as_float_array("scene", array, (None, None, 5))
        onehot = array[..., 2:]
        if not np.isin(onehot, (0.0, 1.0)).all() or not (onehot.sum(-1) == 1).all():
            raise ValueCheckError("scene: columns 2..4 must be a one-hot class in every frame")
        classes = onehot[0].argmax(-1)
        if not (onehot.argmax(-1) == classes).all():
            raise ValueCheckError("scene: a vehicle's class changes within the observation")
        return cls(array[..., :2], classes, future, source, start_frame)

    @property
    def obs_len(self) -> int:
        return self.obs.shape[0]

    @property
    def num_vehicles(self) -> int:
        return self.obs.shape[1]

    def within(self, radius: float) -> Scene:
        """The scene as a data set's window keeps it: the ego, the lead and every other vehicle whose mean
        distance to the ego over the observed frames is below ``radius`` (feet), in their order here."""
        keep = near_ego(self.obs, radius) | (self.classes != VehicleClass.OTHER)
        if keep.all():
            return self
        return replace(self, obs=self.obs[:, keep], classes=self.classes[keep])


@dataclass(frozen=True)
class Batch:
    """B windows padded to the same number of vehicles.

    Attributes:
        obs: ``[B, T_obs, N, 2]`` feet; padded rows are zero.
        classes: ``[B, N]`` VehicleClass values (padding holds OTHER).
        mask: ``[B, N]`` True for real vehicles; ``mask[:, 0]`` (the ego) is always True.
        pred_len: T_pred, the number of future frames to predict.
        future: the ego's future ``[B, T_pred, 2]`` feet, or None when unknown.
        sources: B recording names.
        start_frames: ``[B]`` recording frame of each window's first observed frame.
        lead_plan: the lead's planned trajectory (``LeadPlan``, B windows, reaching frame
            ``pred_len``), or None where the data set has none (see docs/lead-plan.md).
        lead_future: the lead's true positions ``[B, T_pred, 2]`` feet over the predicted frames, or None.
        metadata: per-window labels the data set attaches, name -> ``[B]`` array of strings (FollowMe:
            ``traffic``, ``lead speed``, ``manoeuvre``), which the analyses group errors by; empty where none.
    """

    obs: np.ndarray
    classes: np.ndarray
    mask: np.ndarray
    pred_len: int
    future: np.ndarray | None = None
    sources: tuple[str, ...] = ()
    start_frames: np.ndarray | None = None
    lead_plan: LeadPlan | None = None
    lead_future: np.ndarray | None = None
    metadata: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        sizes: dict[str, int] = {}
        obs = as_float_array("obs", self.obs, ("B", None, "N", 2), sizes)
        classes = np.asarray(self.classes)
        check_shape("classes", classes, ("B", "N"), sizes)
        _check_classes("classes", classes)
        mask = np.asarray(self.mask)
        check_shape("mask", mask, ("B", "N"), sizes)
        if mask.dtype != np.bool_:
            raise ShapeError(f"mask: expected dtype bool, got {mask.dtype}")
        if obs.shape[0] and not (mask[:, 0].all() and (classes[:, 0] == VehicleClass.EGO).all()):
            raise ValueCheckError("classes: row 0 of every window must be a real ego vehicle (class 0)")
        if self.pred_len < 1:
            raise ShapeError(f"pred_len: must be at least 1, got {self.pred_len}")
        if self.future is not None:
            future = as_float_array("future", self.future, ("B", self.pred_len, 2), sizes)
            object.__setattr__(self, "future", future)
        batch_size = obs.shape[0]
        sources = tuple(self.sources) if self.sources else ("",) * batch_size
        if len(sources) != batch_size:
            raise ShapeError(f"sources: expected {batch_size} names, got {len(sources)}")
        start_frames = np.zeros(batch_size, np.int64) if self.start_frames is None else np.asarray(self.start_frames, np.int64)
        check_shape("start_frames", start_frames, ("B",), sizes)
        if self.lead_plan is not None:
            _check_plan(self.lead_plan, batch_size, self.pred_len)
        if self.lead_future is not None:
            object.__setattr__(self, "lead_future", as_float_array("lead_future", self.lead_future, ("B", self.pred_len, 2), sizes))
        object.__setattr__(self, "obs", obs)
        object.__setattr__(self, "classes", classes.astype(np.int8))
        object.__setattr__(self, "mask", mask)
        object.__setattr__(self, "sources", sources)
        object.__setattr__(self, "start_frames", start_frames)
        object.__setattr__(self, "metadata", _checked_metadata(self.metadata, batch_size))

    @classmethod
    def from_scenes(cls, scenes: Sequence[Scene], pred_len: int | None = None) -> Batch:
        """Pad ``scenes`` (same T_obs) to the largest vehicle count."""
        if not scenes:
            raise ShapeError("scenes: cannot batch an empty list")
        obs_lens = {s.obs_len for s in scenes}
        if len(obs_lens) != 1:
            raise ShapeError(f"scenes: observation lengths differ {sorted(obs_lens)}")
        futures = [s.future for s in scenes]
        if pred_len is None:
            if any(f is None for f in futures):
                raise ShapeError("pred_len: required when a scene has no future")
            pred_len = futures[0].shape[0]
        num = max(s.num_vehicles for s in scenes)
        obs = np.zeros((len(scenes), obs_lens.pop(), num, 2))
        classes = np.full((len(scenes), num), VehicleClass.OTHER, np.int8)
        mask = np.zeros((len(scenes), num), bool)
        for i, s in enumerate(scenes):
            obs[i, :, : s.num_vehicles] = s.obs
            classes[i, : s.num_vehicles] = s.classes
            mask[i, : s.num_vehicles] = True
        future = None if any(f is None for f in futures) else np.stack(futures)
        plans = [s.lead_plan for s in scenes]
        lead_plan = None if any(p is None for p in plans) else LeadPlan.concatenate(plans)
        lead_futures = [s.lead_future for s in scenes]
        lead_future = None if any(f is None for f in lead_futures) else np.stack(lead_futures)
        return cls(
            obs,
            classes,
            mask,
            pred_len,
            future,
            tuple(s.source for s in scenes),
            np.array([s.start_frame for s in scenes]),
            lead_plan,
            lead_future,
        )

    @classmethod
    def for_plans(cls, scene: Scene, plans: LeadPlan) -> Batch:
        """``scene`` once per window of ``plans``, each with its plan (``followme whatif``'s candidates):
        the windows share the scene's source and start frame, so a predictor draws them the same noise."""
        count = len(plans)
        return cls(
            np.repeat(scene.obs[None], count, 0),
            np.repeat(scene.classes[None], count, 0),
            np.ones((count, scene.num_vehicles), bool),
            plans.pred_len,
            None,
            (scene.source,) * count,
            np.full(count, scene.start_frame),
            plans,
        )

    @classmethod
    def trusted(
        cls,
        obs: np.ndarray,
        classes: np.ndarray,
        mask: np.ndarray,
        pred_len: int,
        future: np.ndarray | None,
        sources: tuple[str, ...],
        start_frames: np.ndarray,
        lead_plan: LeadPlan | None = None,
        lead_future: np.ndarray | None = None,
        metadata: Mapping[str, np.ndarray] | None = None,
    ) -> Batch:
        """A Batch of arrays that were checked when they were written (the memory-mapped window cache),
        without reading them all again; only their shapes are checked. Selections of it are checked as usual."""
        size = len(obs)
        if (
            obs.ndim != 4
            or classes.shape != obs.shape[:1] + obs.shape[2:3]
            or mask.shape != classes.shape
            or len(sources) != size
            or start_frames.shape != (size,)
            or any(a is not None and a.shape != (size, pred_len, 2) for a in (future, lead_future))
            or (lead_plan is not None and len(lead_plan) != size)
        ):
            raise ShapeError(f"trusted batch: inconsistent shapes obs {obs.shape}, classes {classes.shape}, mask {mask.shape}")
        batch = object.__new__(cls)
        for name, value in (
            ("obs", obs),
            ("classes", classes),
            ("mask", mask),
            ("pred_len", pred_len),
            ("future", future),
            ("sources", sources),
            ("start_frames", start_frames),
            ("lead_plan", lead_plan),
            ("lead_future", lead_future),
            ("metadata", _checked_metadata(metadata or {}, size)),
        ):
            object.__setattr__(batch, name, value)
        return batch

    def with_metadata(self, metadata: Mapping[str, Sequence[str] | np.ndarray]) -> Batch:
        """This batch with the per-window labels ``metadata`` (name -> ``[B]``), sharing its arrays
        unchecked (a memory-mapped batch stays mapped)."""
        batch = copy.copy(self)
        object.__setattr__(batch, "metadata", _checked_metadata(metadata, len(self)))
        return batch

    def __len__(self) -> int:
        return self.obs.shape[0]

    def __getitem__(self, index: slice | np.ndarray | Sequence[int]) -> Batch:
        """Select windows, dropping vehicle columns that are padding in all of them."""
        if isinstance(index, slice):
            rows = np.arange(len(self))[index]
        else:
            rows = np.asarray(index)
            if rows.dtype == np.bool_:
                rows = np.flatnonzero(rows)
        mask = self.mask[rows]
        num = int(mask.sum(1).max()) if len(rows) else 1
        return Batch(
            self.obs[rows][:, :, :num],
            self.classes[rows][:, :num],
            mask[:, :num],
            self.pred_len,
            None if self.future is None else self.future[rows],
            tuple(self.sources[i] for i in rows),
            self.start_frames[rows],
            None if self.lead_plan is None else self.lead_plan.select(rows),
            None if self.lead_future is None else self.lead_future[rows],
            {name: labels[rows] for name, labels in self.metadata.items()},
        )

    def batches(self, size: int) -> Iterator[Batch]:
        """Consecutive sub-batches of at most ``size`` windows."""
        if size < 1:
            raise ShapeError(f"batch size: must be at least 1, got {size}")
        for start in range(0, len(self), size):
            yield self[start : start + size]

    def scene(self, i: int) -> Scene:
        num = int(self.mask[i].sum())
        future = None if self.future is None else self.future[i]
        lead_plan = None if self.lead_plan is None else self.lead_plan.select(np.array([i]))
        lead_future = None if self.lead_future is None else self.lead_future[i]
        return Scene(
            self.obs[i, :, :num], self.classes[i, :num], future, self.sources[i], int(self.start_frames[i]), lead_plan, lead_future
        )

    @property
    def obs_len(self) -> int:
        return self.obs.shape[1]

    @property
    def last_ego_position(self) -> np.ndarray:
        """``[B, 2]`` the ego's last observed position, feet."""
        return self.obs[:, -1, 0]

    def lead_route(self, spacing_ft: float = DEFAULT_SPACING_FT, points: int = DEFAULT_ROUTE_POINTS) -> LeadRoute | None:
        """The route-only form of ``lead_plan``, starting nearest each ego's last observed position; None without a plan."""
        return None if self.lead_plan is None else self.lead_plan.route(spacing_ft, points, start=self.last_ego_position)

    def window_keys(self) -> np.ndarray:
        """``[B, 2]`` uint32 keys that identify each window by its source and start frame."""
        crc = np.array([zlib.crc32(s.encode()) for s in self.sources], np.uint64)
        return np.stack([crc, self.start_frames.astype(np.uint64)], axis=1)
