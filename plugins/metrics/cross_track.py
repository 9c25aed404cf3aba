"""Cross-track error: how far beside the true ego's path the best-of-K sample is, in feet."""

from __future__ import annotations

import numpy as np

from followme_core import check_samples, hookimpl

from .following import TrackErrorMetric, best_sample_track_errors


def cross_track_error(samples: np.ndarray, truth: np.ndarray, last_observed: np.ndarray) -> np.ndarray:
    """``[B, T]`` absolute cross-track error (feet) of the best-of-K sample (lowest ADE) of ``samples [B, K, T, 2]``.

    The error against ``truth [B, T, 2]`` at step t is projected on the normal of the true path's
    local direction: from the true position at t - 1 (``last_observed [B, 2]``, the ego's last
    observed position, for t = 0) to the true position at t.
    """
    check_samples(samples, truth)
    _, across = best_sample_track_errors(samples, truth, last_observed)
    return np.abs(across)


class CrossTrackError(TrackErrorMetric):
    """Mean absolute cross-track error of the best-of-K sample over windows and steps (feet): the part of the
    error that is beside the true path; ``along-track-error`` is the rest."""

    name = "cross-track-error"
    track_error = staticmethod(cross_track_error)


@hookimpl
def register_metrics(register):
    register("cross-track-error", CrossTrackError, description="best-of-K sample's mean |error| across the true path (ft)")
