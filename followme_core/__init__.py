"""followme: trajectory prediction for drivers following a lead vehicle.

The public core API. Importing it is cheap: no torch, no onnx.
"""

__version__ = "0.2.0"

from followme_core.errors import (
    CheckpointError,
    DataError,
    DataNotFoundError,
    FollowMeError,
    OptionError,
    PluginError,
    ShapeError,
    ValueCheckError,
)  # noqa: E402
from followme_core.plugin_system.hookspecs import hookimpl  # noqa: E402
from followme_core.interfaces import Dataset, Metric, Predictor, Sampler, Trainer, TrainablePredictor, TrainConfig, TrainReport, Windows  # noqa: E402
from followme_core.lead_plan import LeadPlan, LeadRoute, load_plan_file  # noqa: E402
from followme_core.scene import Batch, Scene, VehicleClass  # noqa: E402

# What plugin authors use beside the interfaces (docs/plugins.md names nothing outside followme_core and followme_core.testing).
from followme_core.errors import MissingDependencyError, TrainingDivergedError  # noqa: E402
from followme_core.interfaces import FilterReport, check_samples, metric_unit  # noqa: E402
from followme_core.metric_context import MetricContext  # noqa: E402
from followme_core.seeding import standard_normal  # noqa: E402
from followme_core.interfaces import AnalysablePredictor, CandidatePlansPredictor, ExportablePredictor, SamplingPredictor  # noqa: E402

__all__ = [
    "Batch",
    "CheckpointError",
    "DataError",
    "DataNotFoundError",
    "Dataset",
    "FollowMeError",
    "LeadPlan",
    "LeadRoute",
    "Metric",
    "OptionError",
    "PluginError",
    "Predictor",
    "Sampler",
    "Scene",
    "ShapeError",
    "Trainer",
    "TrainablePredictor",
    "TrainConfig",
    "TrainReport",
    "ValueCheckError",
    "VehicleClass",
    "Windows",
    "__version__",
    "hookimpl",
    "load_plan_file",
]
__all__ += [
    "FilterReport",
    "MetricContext",
    "MissingDependencyError",
    "TrainingDivergedError",
    "check_samples",
    "metric_unit",
    "standard_normal",
]
__all__ += ["AnalysablePredictor", "CandidatePlansPredictor", "ExportablePredictor", "SamplingPredictor"]
