"""Exceptions with one-line messages that name the offending thing."""

from __future__ import annotations


class FollowMeError(Exception):
    """Base class for expected failures; the CLI shows their message without a traceback."""


class ShapeError(FollowMeError, ValueError):
    """An array has the wrong number of dimensions, sizes or dtype."""


class ValueCheckError(FollowMeError, ValueError):
    """An array holds NaN, inf or otherwise impossible values."""


class DataError(FollowMeError):
    """A recording is missing, truncated or malformed."""


class DataNotFoundError(DataError):
    """The data set is not where any of the configured paths point."""


class PluginError(FollowMeError):
    """A plugin could not be loaded, or a name is not registered."""


class CheckpointError(FollowMeError):
    """A checkpoint or saved model is missing, truncated or of the wrong kind."""


class OptionError(FollowMeError, ValueError):
    """An option has a value this predictor, data set or metric does not accept."""


class MissingDependencyError(FollowMeError, ImportError):
    """An optional dependency (an extra) is needed for this command."""


class OutputError(FollowMeError):
    """An output file or folder cannot be written."""


#: Optional modules -> the extra that installs them.
EXTRAS = {"torch": "train", "onnx": "train", "matplotlib": "plot"}


def missing_extra(exc: ImportError, needed_by: str) -> MissingDependencyError | None:
    """The one-line error for ``exc`` when it is a missing optional module, naming the extra; else None."""
    module = (getattr(exc, "name", None) or "").partition(".")[0]
    if not isinstance(exc, ModuleNotFoundError) or module not in EXTRAS:
        return None
    return MissingDependencyError(
        f"{needed_by} needs {module}, which the base install leaves out: pip install 'followme-drive[{EXTRAS[module]}]'"
    )


class TrainingDivergedError(FollowMeError):
    """The training loss became NaN or infinite; the run's last checkpoint is the last good epoch."""


class MemoryLimitError(FollowMeError):
    """A request would need more memory than the limit (FOLLOWME_MEMORY_LIMIT); refused before allocating."""


class NoWindowsError(DataError):
    """A split (at a horizon) has no windows: every recording was skipped, too short or has no ego following a lead."""
