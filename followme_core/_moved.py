"""Old module paths kept for one minor release after a name moved: attribute access warns and forwards."""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable
from typing import Any


def forwarding(old: str, new: str, removed_in: str) -> Callable[[str], Any]:
    """A module ``__getattr__`` for the deprecated module ``old``: each name is read from ``new`` with a
    DeprecationWarning naming the new home (pointing at the caller's line, e.g. ``from old import Name``)."""

    def __getattr__(name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        value = getattr(importlib.import_module(new), name)
        warnings.warn(f"{old}.{name} moved to {new}.{name}; {old} goes in followme {removed_in}", DeprecationWarning, stacklevel=2)
        return value

    return __getattr__
