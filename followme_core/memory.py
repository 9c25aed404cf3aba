"""Memory estimates, checked before a big allocation so that a request too large is refused in one line.

The limit is ``FOLLOWME_MEMORY_LIMIT`` (a size such as ``8G``, ``512M`` or a number of bytes), by
default half of the machine's physical memory.
"""

from __future__ import annotations

import os
import re

from followme_core.errors import MemoryLimitError, OptionError

MEMORY_ENV = "FOLLOWME_MEMORY_LIMIT"
_UNITS = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}


def memory_limit_bytes() -> int:
    """The limit in bytes: ``FOLLOWME_MEMORY_LIMIT``, else half the physical memory (8 GiB where unknown)."""
    text = os.environ.get(MEMORY_ENV, "").strip()
    if text:
        match = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([KMGT]?)i?B?", text, re.IGNORECASE)
        if not match or float(match[1]) <= 0:
            raise OptionError(f"{MEMORY_ENV}: {text!r} is not a size such as 8G, 512M or a number of bytes")
        return int(float(match[1]) * _UNITS[match[2].upper()])
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2
    except (ValueError, OSError, AttributeError):
        return 8 << 30


def format_bytes(nbytes: float) -> str:
    for unit, size in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if nbytes >= size:
            return f"{nbytes / size:.1f} {unit}"
    return f"{int(nbytes)} bytes"


def check_memory(what: str, nbytes: float, advice: str) -> None:
    """Refuse (MemoryLimitError) where ``what`` would need ``nbytes`` over the limit; ``advice`` says how to go under it."""
    limit = memory_limit_bytes()
    if nbytes > limit:
        raise MemoryLimitError(
            f"{what} needs about {format_bytes(nbytes)}, over the memory limit of {format_bytes(limit)} "
            f"({MEMORY_ENV}, default half the machine's memory); {advice}"
        )
