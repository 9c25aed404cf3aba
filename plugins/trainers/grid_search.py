"""The grids of the grid-search trainers (``idm-fit``, ``kalman-noise``): named axes of candidate
values, searched as their product."""

from __future__ import annotations

import itertools
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from typing import TypeVar

from followme_core import OptionError

T = TypeVar("T")


def grid_points(trainer: str, axes: Mapping[str, Sequence[float]]) -> list[dict[str, float]]:
    """Every point of the product of ``axes`` (``{name: values}``, the first axis slowest) as
    ``{name: value}``; OptionError naming the first empty axis."""
    for name, values in axes.items():
        if len(values) == 0:
            raise OptionError(f"{trainer}: the search grid's {name} axis is empty")
    names = list(axes)
    return [dict(zip(names, map(float, point))) for point in itertools.product(*axes.values())]


def searched(trainer: str, stage: str, points: Sequence[T]) -> Iterator[T]:
    """``points`` one by one, telling stderr how far the search of ``stage`` has come (every quarter, and
    the end, with the seconds so far), so a search of half a minute is not silent."""
    step, start = max(1, len(points) // 4), time.perf_counter()
    for done, point in enumerate(points, 1):
        yield point
        if done % step == 0 or done == len(points):
            print(f"followme: {trainer} {stage}: {done}/{len(points)} ({time.perf_counter() - start:.0f} s)", file=sys.stderr)
