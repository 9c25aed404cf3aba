"""The grids of the grid-search trainers (``idm-fit``, ``kalman-noise``): named axes of candidate
values, searched as their product."""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence

from followme_core import OptionError


def grid_points(trainer: str, axes: Mapping[str, Sequence[float]]) -> list[dict[str, float]]:
    """Every point of the product of ``axes`` (``{name: values}``, the first axis slowest) as
    ``{name: value}``; OptionError naming the first empty axis."""
    for name, values in axes.items():
        if len(values) == 0:
            raise OptionError(f"{trainer}: the search grid's {name} axis is empty")
    names = list(axes)
    return [dict(zip(names, map(float, point))) for point in itertools.product(*axes.values())]
