"""Randomness keyed to (seed, window), so samples do not depend on batching or order."""

from __future__ import annotations

import numpy as np

from followme_core.scene import Batch


def window_generators(seed: int, batch: Batch, stream: int = 0) -> list[np.random.Generator]:
    """One generator per window of ``batch``, derived from ``seed``, the window's key and ``stream``.

    ``stream`` separates independent uses within one run (an epoch number in training, say).
    """
    return [
        np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, stream, int(crc), int(frame)])))
        for crc, frame in batch.window_keys()
    ]


def standard_normal(seed: int, batch: Batch, shape: tuple[int, ...], stream: int = 0) -> np.ndarray:
    """``[B, *shape]`` standard normal draws, each window's from its own generator."""
    return np.stack([g.standard_normal(shape) for g in window_generators(seed, batch, stream)])
