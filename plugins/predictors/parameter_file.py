"""A trainable predictor whose trained state is its ``describe()``, kept as one JSON file in the run folder."""

from __future__ import annotations

from abc import abstractmethod
from pathlib import Path
from typing import Any, ClassVar

from followme_core import TrainablePredictor
from followme_core.paths import read_parameter_file, write_json


class ParameterFilePredictor(TrainablePredictor):
    """``save`` writes ``describe()`` to ``parameter_file``; ``load`` reads it back through ``from_parameters``."""

    parameter_file: ClassVar[str]
    #: Whose parameters the file holds, and how to make one, for the error where it is missing or invalid.
    parameter_kind: ClassVar[str]
    how_to_make: ClassVar[str]
    #: What ``from_parameters`` raises for a file that does not describe a valid predictor.
    invalid_parameters: ClassVar[tuple[type[Exception], ...]] = (ValueError, KeyError, TypeError)

    @classmethod
    @abstractmethod
    def from_parameters(cls, params: dict[str, Any]) -> ParameterFilePredictor:
        """The predictor the ``describe()`` output ``params`` describes."""

    def save(self, path: Path) -> None:
        write_json(Path(path) / self.parameter_file, self.describe())

    @classmethod
    def load(cls, path: Path) -> ParameterFilePredictor:
        return read_parameter_file(
            Path(path) / cls.parameter_file, cls.from_parameters, cls.parameter_kind, cls.how_to_make, cls.invalid_parameters
        )
