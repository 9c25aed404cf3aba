"""What the built-in data sets share: the data options the CLI gives every data set, and the
window protocol of recordings in the FollowMe layout whose lead drives a plan."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from followme_core.data.windows import WindowProtocol
from followme_core.errors import OptionError
from followme_core.interfaces import Dataset
from followme_core.lead_plan import ROUTE, SPACE_TIME, plan_first_frame


class BaseDataset(Dataset):
    """A built-in data set's data options, checked and kept.

    Args:
        data_dir: the data folder; None: the data set's own search (``followme_core.paths.data_candidates``).
        cache_dir: where built windows are cached; None: the user cache folder.
        windows: one of ``window_modes``; None: the first, the data set's default.
        skip_bad_files: skip a malformed recording with a warning instead of failing.
        use_cache: read and write the window cache.
    """

    #: The ``windows`` values the data set takes, its default first.
    window_modes: ClassVar[tuple[str, ...]] = ("intersections", "all")

    def __init__(
        self,
        data_dir: str | Path | None = None,
        cache_dir: str | Path | None = None,
        windows: str | None = None,
        skip_bad_files: bool = False,
        use_cache: bool = True,
    ) -> None:
        windows = self.window_modes[0] if windows is None else windows
        if windows not in self.window_modes:
            raise OptionError(f"windows: {windows!r} is not one of {', '.join(self.window_modes)} for data set {self.name!r}")
        self._explicit_dir = data_dir
        self._cache_dir = cache_dir
        self.window_mode = windows
        self.skip_bad_files = skip_bad_files
        self.use_cache = use_cache


class LeadPlanDataset(BaseDataset):
    """Recordings in the FollowMe layout (``[T, N, 5]``, row 1 the lead) at 10 Hz: observe 1 s, predict
    the ego 3, 5 or 8 s; each window carries the lead's plan in both forms and its true future."""

    horizons = {"3s": 30, "5s": 50, "8s": 80}
    plan_forms = (SPACE_TIME, ROUTE)
    frame_rate = 10.0

    def protocol(self, horizon: str) -> WindowProtocol:
        return WindowProtocol(
            pred_len=self.pred_len(horizon),
            filter=self.window_mode,
            lead_plan_from=plan_first_frame(self.frame_rate),
            frame_rate=self.frame_rate,
        )
