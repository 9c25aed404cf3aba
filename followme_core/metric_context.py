"""What a metric may know about the windows it scores besides samples and truth: ``MetricContext``.

A metric that needs more than samples and truth names the fields it reads in
``Metric.context_fields``; ``Metric.__call__`` then checks that the context holds them (one-line
``OptionError`` naming what is missing and who lacks it) and passes the context to ``update``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from followme_core.errors import OptionError, ShapeError
from followme_core.validation import as_float_array, check_shape

if TYPE_CHECKING:
    from followme_core.lead_plan import LeadPlan
    from followme_core.scene import Batch

#: The context fields a metric may need -> how an error message names them.
CONTEXT_FIELDS: dict[str, str] = {
    "obs": "the observed positions (obs)",
    "classes": "the vehicle classes (classes)",
    "mask": "the vehicle mask (mask)",
    "lead_future": "the lead's true future (lead_future)",
    "lead_plan": "the lead's plan (lead_plan)",
    "frame_rate": "the frame rate (frame_rate)",
    "length_unit": "the length unit (length_unit)",
}

#: The .npz array names ``MetricContext.to_arrays`` writes.
CONTEXT_ARRAYS = (
    "obs",
    "classes",
    "mask",
    "lead_future",
    "lead_plan_positions",
    "lead_plan_valid",
    "lead_plan_first_frame",
    "lead_plan_frame_rate",
    "lead_plan_lane",
    "frame_rate",
    "length_unit",
)


@dataclass(frozen=True)
class MetricContext:
    """The batch context of B scored windows; a field is None where the data (or a saved file) lacks it.

    Attributes:
        obs: ``[B, T_obs, N, 2]`` observed positions in the data's length unit; row 0 the ego,
            padded rows zero.
        classes: ``[B, N]`` ``VehicleClass`` values (padding holds OTHER).
        mask: ``[B, N]`` True for real vehicles.
        lead_future: ``[B, T_pred, 2]`` the lead's true positions over the predicted frames.
        lead_plan: the lead's planned trajectory (``LeadPlan`` of B windows), see docs/lead-plan.md.
        frame_rate: frames per second of the data (10 for FollowMe, 2.5 for ETH/UCY).
        length_unit: the unit of every position ("ft" for FollowMe, "m" for ETH/UCY).
        source: what the context came from, for error messages ("data set 'eth_ucy'", "file x.npz").
    """

    obs: np.ndarray | None = None
    classes: np.ndarray | None = None
    mask: np.ndarray | None = None
    lead_future: np.ndarray | None = None
    lead_plan: LeadPlan | None = None
    frame_rate: float | None = None
    length_unit: str = "ft"
    source: str = "the data"

    def __post_init__(self) -> None:
        sizes: dict[str, int] = {}
        if self.obs is not None:
            object.__setattr__(self, "obs", as_float_array("context.obs", self.obs, ("B", None, "N", 2), sizes))
        if self.classes is not None:
            classes = np.asarray(self.classes)
            check_shape("context.classes", classes, ("B", "N"), sizes)
            if not np.issubdtype(classes.dtype, np.integer):
                raise ShapeError(f"context.classes: expected integer class ids, got dtype {classes.dtype}")
        if self.mask is not None:
            mask = np.asarray(self.mask)
            check_shape("context.mask", mask, ("B", "N"), sizes)
            if mask.dtype != np.bool_:
                raise ShapeError(f"context.mask: expected dtype bool, got {mask.dtype}")
        if self.lead_future is not None:
            object.__setattr__(self, "lead_future", as_float_array("context.lead_future", self.lead_future, ("B", None, 2), sizes))
        if self.lead_plan is not None and "B" in sizes and len(self.lead_plan) != sizes["B"]:
            raise ShapeError(f"context.lead_plan: holds {len(self.lead_plan)} windows, the other fields {sizes['B']}")
        if self.frame_rate is not None and not (np.isfinite(self.frame_rate) and self.frame_rate > 0):
            raise OptionError(f"context.frame_rate: must be a positive number, got {self.frame_rate!r}")

    @classmethod
    def from_batch(cls, batch: Batch, frame_rate: float | None = None, length_unit: str = "ft", source: str = "the data") -> MetricContext:
        """The context of ``batch``'s windows, recorded at ``frame_rate`` Hz in ``length_unit``."""
        return cls(batch.obs, batch.classes, batch.mask, batch.lead_future, batch.lead_plan, frame_rate, length_unit, source)

    def __len__(self) -> int:
        for value in (self.obs, self.classes, self.mask, self.lead_future, self.lead_plan):
            if value is not None:
                return len(value)
        return 0

    def __getitem__(self, rows: slice | np.ndarray) -> MetricContext:
        """The context of windows ``rows`` (a slice or indices), as ``samples[rows]`` selects them."""
        index = np.arange(len(self))[rows] if isinstance(rows, slice) else np.asarray(rows)
        obs, classes, mask, lead_future = (
            None if value is None else value[index] for value in (self.obs, self.classes, self.mask, self.lead_future)
        )
        plan = None if self.lead_plan is None else self.lead_plan.select(index)
        return MetricContext(obs, classes, mask, lead_future, plan, self.frame_rate, self.length_unit, self.source)

    def missing(self, fields: Iterable[str], metric_name: str) -> str | None:
        """Why a metric reading ``fields`` cannot score with this context (one line), or None when it can."""
        for name in fields:
            if name not in CONTEXT_FIELDS:
                return f"metric {metric_name!r}: unknown context field {name!r}; known: {', '.join(CONTEXT_FIELDS)}"
            if getattr(self, name) is None:
                return f"metric {metric_name!r} needs {CONTEXT_FIELDS[name]}, which {self.source} does not provide"
        return None

    def require(self, fields: Iterable[str], metric_name: str) -> None:
        """OptionError naming the first of ``fields`` this context lacks."""
        problem = self.missing(fields, metric_name)
        if problem is not None:
            raise OptionError(problem)

    def check_windows(self, samples: np.ndarray) -> None:
        """ShapeError unless this context describes the B windows and T_pred steps of ``samples [B, K, T, 2]``."""
        count = len(self)
        if count and count != samples.shape[0]:
            raise ShapeError(f"context: describes {count} windows, samples hold {samples.shape[0]}")
        if self.lead_future is not None and self.lead_future.shape[1] != samples.shape[2]:
            raise ShapeError(f"context.lead_future: {self.lead_future.shape[1]} steps, samples {samples.shape[2]}")
        if self.lead_plan is not None and self.lead_plan.pred_len != samples.shape[2]:
            raise ShapeError(f"context.lead_plan: reaches frame {self.lead_plan.pred_len}, samples have {samples.shape[2]} steps")

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The fields present, as named arrays for an .npz (``followme eval --save-samples``); see ``from_arrays``."""
        arrays = {name: getattr(self, name) for name in ("obs", "classes", "mask", "lead_future") if getattr(self, name) is not None}
        if self.lead_plan is not None:
            arrays.update(
                lead_plan_positions=self.lead_plan.positions,
                lead_plan_valid=self.lead_plan.valid,
                lead_plan_first_frame=np.array(self.lead_plan.first_frame),
                lead_plan_frame_rate=np.array(self.lead_plan.frame_rate),
            )
            if self.lead_plan.lane is not None:
                arrays["lead_plan_lane"] = self.lead_plan.lane
        if self.frame_rate is not None:
            arrays["frame_rate"] = np.array(self.frame_rate)
        arrays["length_unit"] = np.array(self.length_unit)
        return arrays

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], source: str, length_unit: str | None = None) -> MetricContext:
        """The context ``to_arrays`` wrote, from whichever of its arrays ``arrays`` holds; ``length_unit``
        overrides the stored one (default "ft" where none is stored)."""
        from followme_core.lead_plan import LeadPlan

        plan = None
        if "lead_plan_positions" in arrays:
            plan = LeadPlan(
                arrays["lead_plan_positions"],
                arrays["lead_plan_valid"],
                int(arrays["lead_plan_first_frame"]),
                float(arrays["lead_plan_frame_rate"]),
                arrays.get("lead_plan_lane"),
            )
        frame_rate = float(arrays["frame_rate"]) if "frame_rate" in arrays else None
        unit = length_unit or (str(arrays["length_unit"]) if "length_unit" in arrays else "ft")
        return cls(arrays.get("obs"), arrays.get("classes"), arrays.get("mask"), arrays.get("lead_future"), plan, frame_rate, unit, source)

    @property
    def last_ego_position(self) -> np.ndarray:
        """``[B, 2]`` the ego's last observed position (needs ``obs``)."""
        if self.obs is None:
            raise OptionError(
                f"context: the ego's last observed position needs {CONTEXT_FIELDS['obs']}, which {self.source} does not provide"
            )
        return self.obs[:, -1, 0]
