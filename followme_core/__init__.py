"""followme: trajectory prediction for drivers following a lead vehicle.

The public core API. Importing it is cheap: no torch, no onnx.
"""

__version__ = "0.1.0"

from followme_core.errors import CheckpointError, DataError, DataNotFoundError, FollowMeError, OptionError, PluginError, ShapeError, ValueCheckError  # noqa: E402
from followme_core.plugin_system.hookspecs import hookimpl  # noqa: E402
from followme_core.interfaces import Dataset, Metric, Predictor, Sampler, Trainer, TrainablePredictor, TrainConfig, TrainReport, Windows  # noqa: E402
from followme_core.scene import Batch, Scene, VehicleClass  # noqa: E402

__all__ = [
    "Batch", "CheckpointError", "DataError", "DataNotFoundError", "Dataset", "FollowMeError", "Metric",
    "OptionError", "PluginError", "Predictor", "Sampler", "Scene", "ShapeError", "Trainer",
    "TrainablePredictor", "TrainConfig", "TrainReport", "ValueCheckError", "VehicleClass", "Windows", "__version__", "hookimpl",
]
