"""Boundary checks for arrays, with one-line errors that name the array."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from followme_core.errors import ShapeError, ValueCheckError

#: A dimension spec: an int for a fixed size, a str to name a size that must agree
#: across arrays (``"B"``), or None for any size.
Dim = int | str | None


def _describe(spec: Sequence[Dim]) -> str:
    return "[" + ", ".join("*" if d is None else str(d) for d in spec) + "]"


def check_shape(name: str, array: np.ndarray, spec: Sequence[Dim], sizes: dict[str, int] | None = None) -> None:
    """Raise ShapeError unless ``array`` has ``spec``'s dimensions.

    Named dimensions are recorded in ``sizes`` so that later calls with the same dict
    check that, say, every ``"B"`` agrees.
    """
    sizes = {} if sizes is None else sizes
    if array.ndim != len(spec):
        raise ShapeError(f"{name}: expected {len(spec)} dimensions {_describe(spec)}, got shape {tuple(array.shape)}")
    for axis, (want, got) in enumerate(zip(spec, array.shape)):
        if want is None:
            continue
        if isinstance(want, str):
            seen = sizes.setdefault(want, got)
            if seen != got:
                raise ShapeError(f"{name}: dimension {axis} ({want}) is {got}, but {want} is {seen} elsewhere; shape {tuple(array.shape)}")
        elif want != got:
            raise ShapeError(f"{name}: dimension {axis} must be {want}, got shape {tuple(array.shape)} (expected {_describe(spec)})")


def check_finite(name: str, array: np.ndarray) -> None:
    """Raise ValueCheckError naming the first non-finite entry of ``array``."""
    bad = ~np.isfinite(array)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueCheckError(f"{name}: {int(bad.sum())} non-finite value(s) (NaN or inf), first at index {index}")


def check_real_float(name: str, array: np.ndarray) -> None:
    """ShapeError unless ``array`` holds real floating point numbers of at least 32 bits.

    Read from a file, bools, integers and complex numbers would be converted silently (True as
    1 ft, the imaginary part dropped) and float16 rounds positions (to 4 ft at 5,000 ft): refused.
    """
    dtype = np.asarray(array).dtype
    if dtype.kind != "f":
        kind = {"b": "bool", "c": "complex", "i": "integer", "u": "integer"}.get(dtype.kind, str(dtype))
        raise ShapeError(f"{name}: {kind} values (dtype {dtype}); expected real floating point numbers (float32 or float64)")
    if dtype.itemsize < 4:
        raise ShapeError(f"{name}: dtype {dtype} rounds positions (to 4 ft at 5,000 ft); save float32 or float64")


def as_float_array(name: str, value: object, spec: Sequence[Dim], sizes: dict[str, int] | None = None) -> np.ndarray:
    """Convert ``value`` to a float64 array, then check its shape and that it is finite."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name}: cannot be read as a float array ({exc})") from None
    check_shape(name, array, spec, sizes)
    check_finite(name, array)
    return array
