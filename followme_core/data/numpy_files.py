"""Reading ``.npy`` and ``.npz`` files without pickle, with errors that say what the file is instead."""

from __future__ import annotations

import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from followme_core.errors import DataError, FollowMeError
from followme_core.memory import MEMORY_ENV, check_memory, format_bytes

_NPY_MAGIC = b"\x93NUMPY"
_ZIP_MAGIC = b"PK\x03\x04"
#: What numpy raises on a damaged file.
READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)


def file_kind(path: Path) -> str:
    """What ``path`` holds, judged from its first bytes: for messages such as "X: a text file, not ..."."""
    with open(path, "rb") as handle:
        start = handle.read(512)
    if not start:
        return "an empty file"
    if start.startswith(_NPY_MAGIC):
        return "a NumPy array (.npy)"
    if start.startswith(_ZIP_MAGIC):
        return "a zip archive"
    try:
        start.decode("utf-8")
    except UnicodeDecodeError:
        return "binary data of an unknown format"
    return "a text file"


def _object_array(exc: Exception) -> bool:
    return isinstance(exc, ValueError) and "allow_pickle" in str(exc)


def _readable_kind(path: Path, error: type[FollowMeError]) -> str:
    """``file_kind(path)``; ``error`` where the file is missing or unreadable."""
    try:
        return file_kind(path)
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror or exc})") from None


def read_npy(path: Path, error: type[FollowMeError] = DataError) -> np.ndarray:
    """The array in the ``.npy`` file ``path``; ``error`` says what is wrong (missing, not .npy, objects, truncated)."""
    path = Path(path)
    kind = _readable_kind(path, error)
    if kind != "a NumPy array (.npy)":
        raise error(f"{path}: {kind}, not a NumPy .npy array (np.save writes one)")
    try:
        return np.load(path, allow_pickle=False)
    except READ_ERRORS as exc:
        if _object_array(exc):
            raise error(f"{path}: holds Python objects (dtype object); expected a numeric array, which loads without pickle") from None
        raise error(f"{path}: truncated or corrupt .npy array ({type(exc).__name__}: {exc})") from None


def npz_array_bytes(path: Path, keys: Sequence[str], error: type[FollowMeError] = FollowMeError) -> dict[str, int]:
    """Bytes each array ``keys`` of the ``.npz`` archive ``path`` would take once read, from its ``.npy`` header
    alone (nothing is decompressed beyond it); arrays absent from the archive are left out."""
    sizes = {}
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            for key in keys:
                if f"{key}.npy" not in names:
                    continue
                with archive.open(f"{key}.npy") as member:
                    version = np.lib.format.read_magic(member)
                    read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                    shape, _, dtype = read_header(member)
                sizes[key] = int(np.prod(shape, dtype=float)) * dtype.itemsize
    except READ_ERRORS as exc:
        raise error(f"{path}: truncated or corrupt .npz archive ({type(exc).__name__}: {exc})") from None
    return sizes


def check_npz_memory(path: Path, keys: Sequence[str], error: type[FollowMeError] = FollowMeError) -> None:
    """MemoryLimitError, before anything is decompressed, where the arrays ``keys`` of ``path`` claim more memory than the limit."""
    sizes = npz_array_bytes(path, keys, error)
    largest = ", ".join(f"{key} {format_bytes(size)}" for key, size in sorted(sizes.items(), key=lambda kv: -kv[1])[:3])
    check_memory(f"{path}: its arrays ({largest})", sum(sizes.values()), f"write fewer windows or samples per file, or raise {MEMORY_ENV}")


def read_npz(path: Path, keys: Sequence[str] | None, error: type[FollowMeError] = FollowMeError) -> dict[str, np.ndarray]:
    """The arrays ``keys`` (None: all) of the ``.npz`` archive ``path`` (other arrays ignored); ``error`` says what is
    wrong. Their sizes are checked against the memory limit from the arrays' headers before any is decompressed."""
    path = Path(path)
    kind = _readable_kind(path, error)
    wanted = ", ".join(keys) if keys is not None else "named arrays"
    if kind == "a NumPy array (.npy)":
        raise error(f"{path}: a single array, not an .npz archive of named arrays ({wanted})")
    if kind != "a zip archive":
        raise error(f"{path}: {kind}, not a NumPy .npz archive (np.savez writes one, holding {wanted})")
    if keys is None:
        try:
            with zipfile.ZipFile(path) as archive:
                keys = [name.removesuffix(".npy") for name in archive.namelist() if name.endswith(".npy")]
        except READ_ERRORS as exc:
            raise error(f"{path}: truncated or corrupt .npz archive ({type(exc).__name__}: {exc})") from None
    check_npz_memory(path, keys, error)
    try:
        archive = np.load(path, allow_pickle=False)
    except READ_ERRORS as exc:
        raise error(f"{path}: truncated or corrupt .npz archive ({type(exc).__name__}: {exc})") from None
    if not isinstance(archive, Mapping):
        raise error(f"{path}: not an .npz archive of named arrays ({wanted})")
    with archive:
        missing = [key for key in keys if key not in archive]
        if missing:
            raise error(f"{path}: missing array(s) {', '.join(missing)}; it holds: {', '.join(archive) or 'nothing'}")
        arrays = {}
        for key in keys:
            try:
                arrays[key] = archive[key]
            except READ_ERRORS as exc:
                if _object_array(exc):
                    raise error(
                        f"{path}: array {key!r} holds Python objects (dtype object); expected a float array, which loads without pickle"
                    ) from None
                raise error(f"{path}: array {key!r} is truncated or corrupt ({type(exc).__name__}: {exc})") from None
    return arrays
