"""Choosing windows to look at: named ones, random ones, or those a predictor does worst on."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from followme_core.errors import OptionError
from followme_core.scene import Batch


def window_id(batch: Batch, index: int) -> str:
    """``FILE:FRAME``, the name of window ``index`` (its recording and first observed frame)."""
    return f"{batch.sources[index]}:{batch.start_frames[index]}"


def select_windows(
    batch: Batch,
    window_ids: Sequence[str] = (),
    random: int | None = None,
    worst: int | None = None,
    seed: int = 0,
    scores: Callable[[], np.ndarray] | None = None,
) -> np.ndarray:
    """Row indices of ``batch``: the named ``FILE:FRAME`` windows, ``random`` ones (seeded), or the
    ``worst`` ones by ``scores()`` (``[B]``, larger is worse); exactly one of the three."""
    if sum(bool(x) for x in (window_ids, random, worst)) != 1:
        raise OptionError("windows: choose exactly one of named windows (--window), --random N or --worst N")
    if window_ids:
        index = {(source, int(frame)): i for i, (source, frame) in enumerate(zip(batch.sources, batch.start_frames))}
        rows = []
        for name in window_ids:
            source, _, frame = name.rpartition(":")
            if not frame.isdigit() or (source, int(frame)) not in index:
                raise OptionError(f"--window {name}: no such window (FILE:FRAME, e.g. {window_id(batch, 0)})")
            rows.append(index[source, int(frame)])
        return np.array(rows)
    if random:
        return np.sort(np.random.default_rng(seed).choice(len(batch), size=min(random, len(batch)), replace=False))
    if scores is None:
        raise OptionError("windows: --worst needs a predictor to score the windows")
    return np.argsort(-scores())[:worst]
