"""On-disk cache of built windows, keyed by the protocol settings and the recordings' contents.

An entry is a folder of ``.npy`` arrays (``obs``, ``classes``, ``mask``, ``future``,
``start_frames``, ``source_index``, ``source_names``, and where the windows have them
``lead_plan_positions``, ``lead_plan_valid``, ``lead_plan_lane``, ``lead_future``) and ``meta.json``. Loading memory-maps the
arrays (``mmap_mode="r"``, ``allow_pickle=False``: a cache received from someone else cannot run
code), so a million windows cost address space, not resident memory, and data-parallel workers
share the same pages. Entries are written part by part into a temporary folder that is renamed
into place when complete, so a reader never sees half an entry. ``meta.json`` keeps a SHA-256 of
every array file; an entry whose files no longer match (changed in place) is rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
from collections.abc import Callable, Iterable, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from followme_core import __version__
from followme_core.errors import NoWindowsError, OutputError
from followme_core.interfaces import FilterReport, Windows
from followme_core.lead_plan import LeadPlan
from followme_core.locks import folder_lock
from followme_core.paths import file_sha256
from followme_core.scene import Batch, VehicleClass

#: Bumped whenever the stored fields change (2: the lead's plan and true future; 3: a folder of memory-mapped .npy arrays;
#: 4: a SHA-256 of every file in meta.json, checked on loading).
CACHE_FORMAT = 4
META_FILE = "meta.json"
#: Arrays of an entry whose second dimension is the vehicle count, padded to the widest part.
_WIDE = ("obs", "classes", "mask")
_ARRAYS = ("obs", "classes", "mask", "future", "start_frames", "source_index")


def cache_key(settings: dict[str, Any], files: Sequence[Path]) -> str:
    """A digest of ``settings`` and of every file's name and contents."""
    digest = hashlib.sha256(json.dumps({"format": CACHE_FORMAT, **settings}, sort_keys=True).encode())
    for path in files:
        digest.update(path.name.encode())
        digest.update(_contents_digest(path).encode())
    return digest.hexdigest()


_digests: dict[tuple[str, int, int], str] = {}


def _contents_digest(path: Path) -> str:
    """``file_sha256`` of ``path``, remembered for this process while its size and mtime stay the same."""
    stat = path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    if key not in _digests:
        _digests[key] = file_sha256(path)
    return _digests[key]


def pad_vehicles(batch: Batch, width: int) -> dict[str, np.ndarray]:
    """``batch``'s obs ``[B, T, width, 2]``, classes and mask ``[B, width]`` with padding rows added (zero, OTHER, False)."""
    return {name: _pad_rows(name, getattr(batch, name), width) for name in _WIDE}


def concatenate_batches(parts: Sequence[Batch]) -> Batch:
    """One Batch of ``parts`` (same obs and pred lengths), padded to the widest."""
    width = max(p.obs.shape[2] for p in parts)
    padded = [pad_vehicles(p, width) for p in parts]
    plans = [p.lead_plan for p in parts]
    lead_futures = [p.lead_future for p in parts]
    return Batch(
        np.concatenate([p["obs"] for p in padded]),
        np.concatenate([p["classes"] for p in padded]),
        np.concatenate([p["mask"] for p in padded]),
        parts[0].pred_len,
        None if parts[0].future is None else np.concatenate([p.future for p in parts]),
        tuple(s for p in parts for s in p.sources),
        np.concatenate([p.start_frames for p in parts]),
        None if any(p is None for p in plans) else LeadPlan.concatenate(plans),
        None if any(f is None for f in lead_futures) else np.concatenate(lead_futures),
    )


def write_windows(path: Path, parts: Iterable[Batch], protocol: dict[str, Any], report: FilterReport) -> int:
    """Write the windows of ``parts`` as the cache entry ``path``; returns the number of windows.

    Holds one part in memory at a time: parts go to raw files first, then into the padded
    ``.npy`` arrays. ``report`` is read after the last part, so the code making the parts may
    fill it as it goes. Raises DataError (from the parts) or OSError; nothing is left behind then.
    """
    staging = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    try:
        total, width, pred_len, shapes, plan = 0, 1, None, [], None
        names: dict[str, int] = {}
        layout: dict[str, tuple[np.dtype, tuple[int, ...]]] = {}
        raw: dict[str, BinaryIO] = {}
        try:
            for part in parts:
                arrays = _part_arrays(part, names)
                if not layout:
                    layout = {name: (a.dtype, a.shape[1:]) for name, a in arrays.items()}
                    raw = {name: open(staging / f"{name}.raw", "wb") for name in arrays}
                    pred_len = part.pred_len
                    plan = (
                        None
                        if part.lead_plan is None
                        else {"first_frame": part.lead_plan.first_frame, "frame_rate": part.lead_plan.frame_rate}
                    )
                if set(arrays) != set(layout) or any(a.shape[1:] != layout[n][1] for n, a in arrays.items() if n not in _WIDE):
                    raise ValueError("window parts of different layouts")
                for name, array in arrays.items():
                    raw[name].write(np.ascontiguousarray(array, layout[name][0]).tobytes())
                shapes.append((len(part), part.obs.shape[2]))
                total += len(part)
                width = max(width, part.obs.shape[2])
        finally:
            for handle in raw.values():
                handle.close()
        if not total:
            raise NoWindowsError("no windows: every recording was skipped or too short")
        for name, (dtype, row_shape) in layout.items():
            with open(staging / f"{name}.raw", "rb") as source, open(staging / f"{name}.npy", "wb") as out:
                _write_npy_header(out, dtype, (total, *_widened(name, row_shape, width)))
                for rows, part_width in shapes:
                    part_shape = _widened(name, row_shape, part_width)
                    block = np.fromfile(source, dtype, rows * int(np.prod(part_shape, dtype=int))).reshape(rows, *part_shape)
                    out.write(_pad_rows(name, block, width).tobytes() if name in _WIDE else block.tobytes())
            (staging / f"{name}.raw").unlink()
        np.save(staging / "source_names.npy", np.array(sorted(names, key=names.get), dtype=str), allow_pickle=False)
        meta = {
            "format": CACHE_FORMAT,
            "followme_version": __version__,
            "windows": total,
            "arrays": sorted(layout),
            "protocol": protocol,
            "report": report.to_dict(),
            "pred_len": pred_len,
            "lead_plan": plan,
        }
        meta["sha256"] = {file.name: file_sha256(file) for file in sorted(staging.glob("*.npy"))}
        meta["meta_sha256"] = _meta_digest(meta)
        (staging / META_FILE).write_text(json.dumps(meta))
        for file in staging.iterdir():
            with open(file, "rb") as handle:
                os.fsync(handle.fileno())
        try:
            os.replace(staging, path)
        except OSError:
            if not (path / META_FILE).exists():  # another process finished the same entry first: keep its copy
                raise
        return total
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _part_arrays(part: Batch, names: dict[str, int]) -> dict[str, np.ndarray]:
    """The arrays stored for ``part``; its sources are numbered in ``names``."""
    if part.future is None:
        raise ValueError("cached windows need the ego's future")
    arrays = {
        "obs": part.obs,
        "classes": part.classes,
        "mask": part.mask,
        "future": part.future,
        "start_frames": part.start_frames,
        "source_index": np.array([names.setdefault(s, len(names)) for s in part.sources], np.int32),
    }
    if part.lead_plan is not None:
        arrays.update(lead_plan_positions=part.lead_plan.positions, lead_plan_valid=part.lead_plan.valid)
        if part.lead_plan.lane is not None:
            arrays["lead_plan_lane"] = part.lead_plan.lane
    if part.lead_future is not None:
        arrays["lead_future"] = part.lead_future
    return arrays


def _widened(name: str, row_shape: tuple[int, ...], width: int) -> tuple[int, ...]:
    """``row_shape`` (one window's shape of array ``name``) with the vehicle dimension set to ``width``."""
    if name not in _WIDE:
        return row_shape
    return (row_shape[0], width, 2) if name == "obs" else (width,)


def _pad_rows(name: str, block: np.ndarray, width: int) -> np.ndarray:
    """``block`` (obs ``[B, T, n, 2]``, classes or mask ``[B, n]``) with padding vehicles up to ``width``."""
    extra = width - block.shape[2 if name == "obs" else 1]
    if extra == 0:
        return block
    if name == "obs":
        return np.pad(block, ((0, 0), (0, 0), (0, extra), (0, 0)))
    return np.pad(block, ((0, 0), (0, extra)), constant_values=VehicleClass.OTHER if name == "classes" else False)


def _write_npy_header(handle: BinaryIO, dtype: type, shape: tuple[int, ...]) -> None:
    header = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False, "shape": shape}
    np.lib.format.write_array_header_2_0(handle, header)


def save_windows(path: Path, windows: Windows) -> None:
    write_windows(path, [windows.batch], windows.protocol, windows.report)


def _meta_digest(meta: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps({k: v for k, v in meta.items() if k != "meta_sha256"}, sort_keys=True).encode()).hexdigest()


#: Entries whose contents were hashed in this process, with their files' (name, size, mtime) then.
_verified: dict[str, tuple[tuple[str, int, int], ...]] = {}


def verify_entry(path: Path, meta: dict[str, Any]) -> None:
    """ValueError unless every file of the entry ``path`` has the SHA-256 its ``meta.json`` recorded.

    The cache key covers the settings and the recordings, not the entry itself: an array changed
    in place (a disk error, an edit, a copy gone wrong) would be used as it is. Hashing reads the
    entry once per process (while sizes and mtimes stay the same).
    """
    recorded = meta.get("sha256")
    if not isinstance(recorded, dict) or meta.get("meta_sha256") != _meta_digest(meta):
        raise ValueError("meta.json has no content hashes or was changed")
    files = sorted(recorded)
    stamp = tuple((name, (path / name).stat().st_size, (path / name).stat().st_mtime_ns) for name in files)
    if _verified.get(str(path)) == stamp:
        return
    for name in files:
        if file_sha256(path / name) != recorded[name]:
            raise ValueError(f"{name} does not match its content hash (changed since it was written)")
    _verified[str(path)] = stamp


def load_windows(path: Path) -> Windows:
    """The cache entry ``path`` with its arrays memory-mapped read-only, once its files match their content hashes."""
    meta = json.loads((path / META_FILE).read_text())
    if meta.get("format") != CACHE_FORMAT:
        raise ValueError(f"cache format {meta.get('format')}, expected {CACHE_FORMAT}")
    verify_entry(path, meta)
    arrays = {name: np.load(path / f"{name}.npy", mmap_mode="r", allow_pickle=False) for name in meta["arrays"]}
    if any(len(a) != meta["windows"] for a in arrays.values()) or not set(_ARRAYS) <= set(arrays):
        raise ValueError("arrays missing or of different lengths")
    names = np.load(path / "source_names.npy", allow_pickle=False).tolist()
    plan = meta.get("lead_plan")
    lead_plan = (
        None
        if plan is None
        else LeadPlan(
            arrays["lead_plan_positions"], arrays["lead_plan_valid"], plan["first_frame"], plan["frame_rate"], arrays.get("lead_plan_lane")
        )
    )
    batch = Batch.trusted(
        arrays["obs"],
        arrays["classes"],
        arrays["mask"],
        meta["pred_len"],
        arrays["future"],
        tuple(names[i] for i in arrays["source_index"].tolist()),
        arrays["start_frames"],
        lead_plan,
        arrays.get("lead_future"),
    )
    report = meta["report"]
    return Windows(batch, meta["protocol"], FilterReport(report["candidates"], report["removed"], report["skipped_files"]))


def entry_path(cache_root: Path, label: str, settings: dict[str, Any], files: Sequence[Path]) -> Path:
    return cache_root / "windows" / f"{label}-{cache_key(settings, files)[:20]}"


def cached_windows(cache_root: Path, label: str, settings: dict[str, Any], files: Sequence[Path], build: Callable[[], Windows]) -> Windows:
    """Load ``label``'s windows from the cache, or ``build`` and store them.

    An unreadable cache entry is rebuilt; a cache folder that cannot be written is reported and skipped.
    """
    path, cached = _entry(cache_root, label, settings, files)
    if cached is not None:
        return cached
    with ExitStack() as held:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            held.enter_context(folder_lock(path, "building windows", wait=True))
        except OSError as exc:
            print(f"followme: could not write cache {path}: {exc}", file=sys.stderr)
            return build()
        cached = _load_or_none(path)
        if cached is not None:
            return cached
        remove_stale_staging(path)
        windows = build()
        try:
            save_windows(path, windows)
        except (OSError, OutputError) as exc:
            print(f"followme: could not write cache {path}: {exc}", file=sys.stderr)
        return windows


def cached_window_parts(
    cache_root: Path,
    label: str,
    settings: dict[str, Any],
    files: Sequence[Path],
    parts: Callable[[FilterReport], Iterable[Batch]],
    protocol: dict[str, Any],
) -> Windows:
    """Like ``cached_windows`` for windows made part by part: ``parts(report)`` streams straight
    into the cache entry, which is then memory-mapped, so building never holds all windows.

    Where the cache cannot be written the parts are concatenated in memory instead.
    """
    path, cached = _entry(cache_root, label, settings, files)
    if cached is not None:
        return cached
    report = FilterReport()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # One build per entry: a second process waits for the first and then loads its entry.
        with folder_lock(path, "building windows", wait=True):
            cached = _load_or_none(path)
            if cached is not None:
                return cached
            remove_stale_staging(path)
            write_windows(path, parts(report), protocol, report)
            return load_windows(path)
    except OSError as exc:
        print(f"followme: could not write cache {path}: {exc}; keeping the windows in memory", file=sys.stderr)
    return windows_in_memory(parts, protocol)


def remove_stale_staging(path: Path) -> None:
    """Remove the staging folders (``.NAME.PID.tmp``) that builds of entry ``path`` killed before finishing left;
    the caller holds the entry's lock, so no build of it is running."""
    for stale in path.parent.glob(f".{path.name}.*.tmp"):
        shutil.rmtree(stale, ignore_errors=True)


def windows_in_memory(parts: Callable[[FilterReport], Iterable[Batch]], protocol: dict[str, Any]) -> Windows:
    """The windows of ``parts(report)`` concatenated in memory (no cache)."""
    report = FilterReport()
    batches = list(parts(report))
    if not batches:
        raise NoWindowsError("no windows: every recording was skipped, too short or has no ego following a lead")
    return Windows(concatenate_batches(batches), protocol, report)


def _entry(cache_root: Path, label: str, settings: dict[str, Any], files: Sequence[Path]) -> tuple[Path, Windows | None]:
    """The cache entry of ``label``'s windows, and those windows; None where it is absent or damaged."""
    path = entry_path(cache_root, label, settings, files)
    return path, _load_or_none(path)


def _load_or_none(path: Path) -> Windows | None:
    if not (path / META_FILE).exists():
        return None
    try:
        return load_windows(path)
    except Exception as exc:  # a damaged cache is never fatal: it is rebuilt
        print(f"followme: rebuilding damaged cache {path} ({type(exc).__name__}: {exc})", file=sys.stderr)
        shutil.rmtree(path, ignore_errors=True)
        return None
