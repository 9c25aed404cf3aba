"""Reading ``.npy`` and ``.npz`` files without pickle, with errors that say what the file is instead."""

from __future__ import annotations

import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from followme_core.errors import DataError, FollowMeError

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


def read_npz(path: Path, keys: Sequence[str], error: type[FollowMeError] = FollowMeError) -> dict[str, np.ndarray]:
    """The arrays ``keys`` of the ``.npz`` archive ``path`` (other arrays ignored); ``error`` says what is wrong."""
    path = Path(path)
    kind = _readable_kind(path, error)
    if kind == "a NumPy array (.npy)":
        raise error(f"{path}: a single array, not an .npz archive of named arrays ({', '.join(keys)})")
    if kind != "a zip archive":
        raise error(f"{path}: {kind}, not a NumPy .npz archive (np.savez writes one, holding {', '.join(keys)})")
    try:
        archive = np.load(path, allow_pickle=False)
    except READ_ERRORS as exc:
        raise error(f"{path}: truncated or corrupt .npz archive ({type(exc).__name__}: {exc})") from None
    if not isinstance(archive, Mapping):
        raise error(f"{path}: not an .npz archive of named arrays ({', '.join(keys)})")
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
