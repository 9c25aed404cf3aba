"""Best-of-K displacement errors, the one implementation behind the ADE/FDE metrics, the error
breakdowns and the plots. Shapes ``samples [B, K, T, 2]``, ``truth [B, T, 2]``; feet."""

from __future__ import annotations

import numpy as np

from followme_core.interfaces import check_samples


def displacement(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``[B, K, T]`` Euclidean distance of every sample from the truth at every step, feet."""
    return np.linalg.norm(samples - truth[:, None], axis=-1)


def best_of_k_ade(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``[B]`` smallest, over the K samples ``[B, K, T, 2]``, mean displacement from ``truth [B, T, 2]``; feet."""
    check_samples(samples, truth)
    return displacement(samples, truth).mean(-1).min(-1)


def best_of_k_fde(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``[B]`` smallest, over the K samples ``[B, K, T, 2]``, displacement at the last step; feet."""
    check_samples(samples, truth)
    return np.linalg.norm(samples[:, :, -1] - truth[:, None, -1], axis=-1).min(-1)


def best_sample(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``[B, T, 2]`` the sample of ``samples [B, K, T, 2]`` with the lowest ADE per window."""
    check_samples(samples, truth)
    return samples[np.arange(len(samples)), displacement(samples, truth).mean(-1).argmin(1)]
