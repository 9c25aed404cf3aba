"""On-disk cache of built windows, keyed by the protocol settings and the recordings' contents.

Stored as ``.npz`` of plain arrays plus a JSON string, loaded with ``allow_pickle=False``:
a cache file received from someone else cannot run code.
"""

from __future__ import annotations

import hashlib
import io
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from followme_core.errors import OutputError
from followme_core.interfaces import FilterReport, Windows
from followme_core.paths import atomic_write_bytes, file_sha256
from followme_core.lead_plan import LeadPlan
from followme_core.scene import Batch

#: Bumped whenever the stored fields change (2: the lead's plan and true future).
CACHE_FORMAT = 2


def cache_key(settings: dict[str, Any], files: Sequence[Path]) -> str:
    """A digest of ``settings`` and of every file's name and contents."""
    digest = hashlib.sha256(json.dumps({"format": CACHE_FORMAT, **settings}, sort_keys=True).encode())
    for path in files:
        digest.update(path.name.encode())
        digest.update(file_sha256(path).encode())
    return digest.hexdigest()


def save_windows(path: Path, windows: Windows) -> None:
    batch = windows.batch
    names = sorted(set(batch.sources))
    index = {name: i for i, name in enumerate(names)}
    meta = {"protocol": windows.protocol, "report": windows.report.to_dict(), "pred_len": batch.pred_len}
    plan: dict[str, np.ndarray] = {}
    if batch.lead_plan is not None:
        meta["lead_plan"] = {"first_frame": batch.lead_plan.first_frame, "frame_rate": batch.lead_plan.frame_rate}
        plan = {"lead_plan_positions": batch.lead_plan.positions, "lead_plan_valid": batch.lead_plan.valid}
    if batch.lead_future is not None:
        plan["lead_future"] = batch.lead_future
    buffer = io.BytesIO()
    np.savez(
        buffer,
        obs=batch.obs.astype(np.float64),
        classes=batch.classes,
        mask=batch.mask,
        future=batch.future,
        start_frames=batch.start_frames,
        source_index=np.array([index[s] for s in batch.sources], np.int32),
        source_names=np.array(names, dtype=str),
        meta=np.array(json.dumps(meta)),
        **plan,
    )
    atomic_write_bytes(path, buffer.getvalue())


def load_windows(path: Path) -> Windows:
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        names = data["source_names"].tolist()
        plan = meta.get("lead_plan")
        lead_plan = None if plan is None else LeadPlan(data["lead_plan_positions"], data["lead_plan_valid"], plan["first_frame"], plan["frame_rate"])
        batch = Batch(
            data["obs"], data["classes"], data["mask"], meta["pred_len"], data["future"],
            tuple(names[i] for i in data["source_index"]), data["start_frames"],
            lead_plan, data["lead_future"] if "lead_future" in data.files else None,
        )
    report = meta["report"]
    return Windows(batch, meta["protocol"], FilterReport(report["candidates"], report["removed"], report["skipped_files"]))


def cached_windows(cache_root: Path, label: str, settings: dict[str, Any], files: Sequence[Path], build: Callable[[], Windows]) -> Windows:
    """Load ``label``'s windows from the cache, or ``build`` and store them.

    An unreadable cache file is rebuilt; a cache folder that cannot be written is reported and skipped.
    """
    path = cache_root / "windows" / f"{label}-{cache_key(settings, files)[:20]}.npz"
    if path.exists():
        try:
            return load_windows(path)
        except Exception as exc:  # a damaged cache is never fatal: it is rebuilt
            print(f"followme: rebuilding damaged cache {path} ({type(exc).__name__}: {exc})", file=sys.stderr)
    windows = build()
    try:
        save_windows(path, windows)
    except (OSError, OutputError) as exc:
        print(f"followme: could not write cache {path}: {exc}", file=sys.stderr)
    return windows
