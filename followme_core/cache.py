"""On-disk cache of built windows, keyed by the protocol settings and the recordings' contents.

An entry is a folder of ``.npy`` arrays (``obs``, ``classes``, ``mask``, ``future``,
``start_frames``, ``source_index``, ``source_names``) and ``meta.json``. Loading memory-maps the
arrays (``mmap_mode="r"``, ``allow_pickle=False``: a cache received from someone else cannot run
code), so a million windows cost address space, not resident memory, and data-parallel workers
share the same pages. Entries are written part by part into a temporary folder that is renamed
into place when complete, so a reader never sees half an entry.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from .errors import DataError
from .interfaces import FilterReport, Windows
from .paths import file_sha256
from .scene import Batch, VehicleClass

CACHE_FORMAT = 2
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
    return Batch(
        np.concatenate([p["obs"] for p in padded]), np.concatenate([p["classes"] for p in padded]),
        np.concatenate([p["mask"] for p in padded]), parts[0].pred_len,
        None if parts[0].future is None else np.concatenate([p.future for p in parts]),
        tuple(s for p in parts for s in p.sources), np.concatenate([p.start_frames for p in parts]),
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
        total, width, pred_len, obs_len, shapes = 0, 1, None, None, []
        names: dict[str, int] = {}
        raw = {name: open(staging / f"{name}.raw", "wb") for name in _ARRAYS}
        try:
            for part in parts:
                if part.future is None:
                    raise ValueError("cached windows need the ego's future")
                pred_len, obs_len = part.pred_len, part.obs_len
                index = np.array([names.setdefault(s, len(names)) for s in part.sources], np.int32)
                arrays = {"obs": part.obs, "classes": part.classes, "mask": part.mask, "future": part.future,
                          "start_frames": part.start_frames, "source_index": index}
                for name, array in arrays.items():
                    raw[name].write(np.ascontiguousarray(array).tobytes())
                shapes.append((len(part), part.obs.shape[2]))
                total += len(part)
                width = max(width, part.obs.shape[2])
        finally:
            for handle in raw.values():
                handle.close()
        if not total:
            raise DataError("no windows: every recording was skipped or too short")
        dtypes = {"obs": np.float64, "classes": np.int8, "mask": np.bool_, "future": np.float64, "start_frames": np.int64, "source_index": np.int32}
        row_shapes = {"obs": lambda n: (obs_len, n, 2), "classes": lambda n: (n,), "mask": lambda n: (n,),
                      "future": lambda n: (pred_len, 2), "start_frames": lambda n: (), "source_index": lambda n: ()}
        for name in _ARRAYS:
            with open(staging / f"{name}.raw", "rb") as source, open(staging / f"{name}.npy", "wb") as out:
                _write_npy_header(out, dtypes[name], (total, *row_shapes[name](width)))
                for rows, part_width in shapes:
                    block = np.fromfile(source, dtypes[name], rows * int(np.prod(row_shapes[name](part_width), dtype=int)))
                    block = block.reshape(rows, *row_shapes[name](part_width))
                    if name in _WIDE:
                        block = _pad_rows(name, block, width)
                    out.write(block.tobytes())
            (staging / f"{name}.raw").unlink()
        np.save(staging / "source_names.npy", np.array(sorted(names, key=names.get), dtype=str), allow_pickle=False)
        meta = {"format": CACHE_FORMAT, "windows": total, "protocol": protocol, "report": report.to_dict(), "pred_len": pred_len}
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


def load_windows(path: Path) -> Windows:
    """The cache entry ``path`` with its arrays memory-mapped read-only."""
    meta = json.loads((path / META_FILE).read_text())
    if meta.get("format") != CACHE_FORMAT:
        raise ValueError(f"cache format {meta.get('format')}, expected {CACHE_FORMAT}")
    arrays = {name: np.load(path / f"{name}.npy", mmap_mode="r", allow_pickle=False) for name in _ARRAYS}
    if any(len(a) != meta["windows"] for a in arrays.values()):
        raise ValueError("arrays of different lengths")
    names = np.load(path / "source_names.npy", allow_pickle=False).tolist()
    batch = Batch.trusted(
        arrays["obs"], arrays["classes"], arrays["mask"], meta["pred_len"], arrays["future"],
        tuple(names[i] for i in arrays["source_index"].tolist()), arrays["start_frames"],
    )
    report = meta["report"]
    return Windows(batch, meta["protocol"], FilterReport(report["candidates"], report["removed"], report["skipped_files"]))


def entry_path(cache_root: Path, label: str, settings: dict[str, Any], files: Sequence[Path]) -> Path:
    return cache_root / "windows" / f"{label}-{cache_key(settings, files)[:20]}"


def cached_windows(cache_root: Path, label: str, settings: dict[str, Any], files: Sequence[Path], build: Callable[[], Windows]) -> Windows:
    """Load ``label``'s windows from the cache, or ``build`` and store them.

    An unreadable cache entry is rebuilt; a cache folder that cannot be written is reported and skipped.
    """
    path = entry_path(cache_root, label, settings, files)
    cached = _load_or_none(path)
    if cached is not None:
        return cached
    windows = build()
    try:
        save_windows(path, windows)
    except OSError as exc:
        print(f"followme: could not write cache {path}: {exc}", file=sys.stderr)
    return windows


def cached_window_parts(cache_root: Path, label: str, settings: dict[str, Any], files: Sequence[Path],
                        parts: Callable[[FilterReport], Iterable[Batch]], protocol: dict[str, Any]) -> Windows:
    """Like ``cached_windows`` for windows made part by part: ``parts(report)`` streams straight
    into the cache entry, which is then memory-mapped, so building never holds all windows.

    Where the cache cannot be written the parts are concatenated in memory instead.
    """
    path = entry_path(cache_root, label, settings, files)
    cached = _load_or_none(path)
    if cached is not None:
        return cached
    report = FilterReport()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_windows(path, parts(report), protocol, report)
        return load_windows(path)
    except OSError as exc:
        print(f"followme: could not write cache {path}: {exc}; keeping the windows in memory", file=sys.stderr)
    report = FilterReport()
    batches = list(parts(report))
    if not batches:
        raise DataError("no windows: every recording was skipped or too short")
    return Windows(concatenate_batches(batches), protocol, report)


def _load_or_none(path: Path) -> Windows | None:
    if not (path / META_FILE).exists():
        return None
    try:
        return load_windows(path)
    except Exception as exc:  # a damaged cache is never fatal: it is rebuilt
        print(f"followme: rebuilding damaged cache {path} ({type(exc).__name__}: {exc})", file=sys.stderr)
        shutil.rmtree(path, ignore_errors=True)
        return None
