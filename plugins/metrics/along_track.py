"""Along-track error: how far ahead of or behind the true ego the best-of-K sample is, in feet."""

from __future__ import annotations

import numpy as np

from followme_core import check_samples, hookimpl

from .following import TrackErrorMetric, best_sample_track_errors


def along_track_error(samples: np.ndarray, truth: np.ndarray, last_observed: np.ndarray) -> np.ndarray:
    """``[B, T]`` absolute along-track error (feet) of the best-of-K sample (lowest ADE) of ``samples [B, K, T, 2]``.

    The error against ``truth [B, T, 2]`` at step t is projected on the true path's local direction:
    from the true position at t - 1 (``last_observed [B, 2]``, the ego's last observed position, for
    t = 0) to the true position at t.
    """
    check_samples(samples, truth)
    along, _ = best_sample_track_errors(samples, truth, last_observed)
    return np.abs(along)


class AlongTrackError(TrackErrorMetric):
    """Mean absolute along-track error of the best-of-K sample over windows and steps (feet): the part of the
    error that is being early or late on the path; ``cross-track-error`` is the rest."""

    name = "along-track-error"
    track_error = staticmethod(along_track_error)


@hookimpl
def register_metrics(register):
    register("along-track-error", AlongTrackError, description="best-of-K sample's mean |error| along the true path (ft)")
