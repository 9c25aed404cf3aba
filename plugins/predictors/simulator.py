"""``simulator``: a car-following law with learned per-driver parameters, for closed-loop rollouts.

The law (``simulator_network``) drives the ego along the lead's planned path: IDM on the gap along the
path to the lead's planned position, a free-road speed tied to the lead's own speed where the ego is,
and a lateral offset from the lead's path that relaxes to the driver's own. A sample is one driver:
its style vector (desired time headway, standstill gap, maximum acceleration, comfortable braking,
free-road speed ratio, lateral offset, lateral lag) is ``mean + scale_tril @ noise``, a Gaussian fit
(log space) over the training recordings' per-recording fits (``simulator-fit``). The card's
``noise.held = "per_driver"`` tells a closed-loop engine to draw the noise once per driver and keep it,
so a simulated driver keeps one style for a whole route. The samples are trajectories a car drives:
the speed is the law's, continuous, never negative.

Importing this module does not import torch; ``predict``, fitting and export do.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from followme_core import Batch, OptionError, hookimpl
from followme_core.lead_plan import SPACE_TIME
from followme_core.lead_plan import plan_first_frame as default_plan_first_frame
from followme_core.seeding import standard_normal
from followme_plugins.predictors.parameter_file import ParameterFilePredictor

if TYPE_CHECKING:
    import torch

    from followme_plugins.predictors.simulator_network import SimulatorNetwork

#: The style vector's dimensions, in order, and how each maps to the law's parameter (``law_parameters``).
STYLE: tuple[str, ...] = (
    "log_headway_s",  # IDM desired time headway T (s)
    "log_standstill_ft",  # IDM standstill gap s0 (ft, bumper to bumper)
    "log_accel_ft_s2",  # IDM maximum acceleration a (ft/s^2)
    "log_brake_ft_s2",  # IDM comfortable deceleration b (ft/s^2)
    "log_speed_excess",  # free-road speed = (1 + exp(.)) x the lead's speed where the ego is
    "lateral_offset_ft",  # the driver's own offset from the lead's path (ft, left positive)
    "log_lateral_lag_s",  # time constant (s) of the offset's relaxation to it
)

PARAMS_FILE = "simulator.json"
FORMAT = "followme-simulator/1"

#: The untrained style: a driver about the real drivers' median at 30 mph (5.9 s x 44 ft/s = 260 ft centre
#: gap: IDM+'s equilibrium s0 + v T plus a car length), a free-road speed 1.15x the lead's at the same place,
#: moderate acceleration, no lateral offset.
PRIOR_STYLE: dict[str, float] = {
    "log_headway_s": math.log(2.5),
    "log_standstill_ft": math.log(135.0),
    "log_accel_ft_s2": math.log(3.0),
    "log_brake_ft_s2": math.log(5.0),
    "log_speed_excess": math.log(0.15),
    "lateral_offset_ft": 0.0,
    "log_lateral_lag_s": math.log(2.0),
}
#: The untrained spread (standard deviation per style dimension) of ``PRIOR_STYLE``.
PRIOR_SPREAD: dict[str, float] = {
    "log_headway_s": 0.3,
    "log_standstill_ft": 0.3,
    "log_accel_ft_s2": 0.3,
    "log_brake_ft_s2": 0.3,
    "log_speed_excess": 0.3,
    "lateral_offset_ft": 1.0,
    "log_lateral_lag_s": 0.3,
}


def style_names() -> tuple[str, ...]:
    """The style vector's dimensions, in order (``STYLE``)."""
    return STYLE


class SimulatorPredictor(ParameterFilePredictor):
    """The car-following law with a Gaussian over drivers' styles (see the module docstring).

    Args:
        frame_rate: of the data (Hz).
        style_mean: ``[S]`` the style distribution's mean, in ``STYLE``'s order (default ``PRIOR_STYLE``).
        style_tril: ``[S][S]`` its lower-triangular scale (default diagonal ``PRIOR_SPREAD``).
        plan_first_frame: the plan's first frame the exported graph reads (default 12 s back, as the data sets make plans).
        fit: what the trainer recorded (per-recording styles, the training subset), kept in the parameter file.
        drift_ft_s2: the scale of each driver's acceleration drift about the law (0: none; ``simulator_network``).
        drift_s: the drift's time constant (s).
        lateral_drift_ft: the scale of each driver's wander about its own line (ft; 0: none).
    """

    name = "simulator"
    parameter_file = PARAMS_FILE
    parameter_kind = "simulator"
    how_to_make = "fit them with `followme train --predictor simulator --horizon 3s --windows all`"
    invalid_parameters = (ValueError, KeyError, TypeError, OptionError)
    plan_form = SPACE_TIME
    default_trainer = "simulator-fit"
    #: The style is a driver's: an engine draws it once per driver and keeps it (the card's ``noise.held``); the
    #: drift's dimension after it is drawn afresh at each prediction (``noise.held_dims``: the style's only).
    noise_held = "per_driver"

    def __init__(
        self,
        frame_rate: float = 10.0,
        style_mean: list[float] | None = None,
        style_tril: list[list[float]] | None = None,
        plan_first_frame: int | None = None,
        fit: dict[str, Any] | None = None,
        drift_ft_s2: float = 0.0,
        drift_s: float = 1.0,
        lateral_drift_ft: float = 0.0,
    ) -> None:
        self.frame_rate = float(frame_rate)
        if not (math.isfinite(drift_ft_s2) and drift_ft_s2 >= 0 and math.isfinite(drift_s) and drift_s > 0):
            raise OptionError(f"simulator: drift_ft_s2 must be >= 0 and drift_s > 0, got {drift_ft_s2!r} and {drift_s!r}")
        if not (math.isfinite(lateral_drift_ft) and lateral_drift_ft >= 0):
            raise OptionError(f"simulator: lateral_drift_ft must be >= 0, got {lateral_drift_ft!r}")
        self.drift_ft_s2, self.drift_s, self.lateral_drift_ft = float(drift_ft_s2), float(drift_s), float(lateral_drift_ft)
        names = style_names()
        mean = np.array([PRIOR_STYLE[n] for n in names] if style_mean is None else style_mean, dtype=np.float64)
        tril = np.diag([PRIOR_SPREAD[n] for n in names]) if style_tril is None else np.asarray(style_tril, dtype=np.float64)
        if mean.shape != (len(names),) or tril.shape != (len(names), len(names)):
            raise OptionError(f"simulator: style_mean must have {len(names)} values and style_tril {len(names)}x{len(names)}")
        if not (np.isfinite(mean).all() and np.isfinite(tril).all()) or np.abs(np.triu(tril, 1)).max() > 0 or (np.diag(tril) < 0).any():
            raise OptionError("simulator: style_mean and style_tril must be finite, style_tril lower triangular with a diagonal >= 0")
        self.style_mean, self.style_tril = mean, tril
        self.plan_first_frame = default_plan_first_frame(self.frame_rate) if plan_first_frame is None else int(plan_first_frame)
        self.fit_record = dict(fit or {})

    def set_style(self, mean: np.ndarray, tril: np.ndarray, fit: dict[str, Any]) -> None:
        """Replace the style distribution (``mean [S]``, lower-triangular ``tril [S, S]``) and the fit's record."""
        self.style_mean, self.style_tril, self.fit_record = np.asarray(mean, float), np.asarray(tril, float), dict(fit)

    def set_drift(self, drift_ft_s2: float, drift_s: float, lateral_drift_ft: float = 0.0) -> None:
        """Set the acceleration drift's scale (ft/s^2; 0: none) and time constant (s) and the lateral drift's scale (ft),
        checked as the constructor checks them."""
        checked = type(self)(self.frame_rate, drift_ft_s2=drift_ft_s2, drift_s=drift_s, lateral_drift_ft=lateral_drift_ft)
        self.drift_ft_s2, self.drift_s, self.lateral_drift_ft = checked.drift_ft_s2, checked.drift_s, checked.lateral_drift_ft

    def network(self, pred_len: int, plan_first_frame: int | None = None) -> SimulatorNetwork:
        """The law as a torch module (float64) predicting ``pred_len`` frames from plans starting at ``plan_first_frame``."""
        import torch

        from followme_plugins.predictors.simulator_network import SimulatorNetwork

        first = self.plan_first_frame if plan_first_frame is None else plan_first_frame
        return SimulatorNetwork(
            torch.from_numpy(self.style_mean),
            torch.from_numpy(self.style_tril),
            self.frame_rate,
            pred_len,
            first,
            self.drift_ft_s2,
            self.drift_s,
            self.lateral_drift_ft,
        ).double()

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        """``[B, K, T_pred, 2]`` absolute feet: K drivers drawn from the style distribution (noise keyed to (seed, window))."""
        return self.predict_with_noise(batch, standard_normal(seed, batch, (num_samples, *self.noise_dims(batch.pred_len))))

    def predict_with_noise(self, batch: Batch, noise: np.ndarray) -> np.ndarray:
        """``[B, K, T_pred, 2]`` absolute feet for explicit standard normal draws ``noise [B, K, *noise_dims]``."""
        import torch

        obs, plan, valid = law_inputs(self.name, batch)
        network = self.network(batch.pred_len, batch.lead_plan.first_frame)
        with torch.no_grad():
            future = network(obs, plan, valid, torch.from_numpy(np.asarray(noise, np.float64)))
        return future.numpy() + batch.last_ego_position[:, None, None]

    def export_module(self, obs_len: int, pred_len: int) -> torch.nn.Module:
        if obs_len < 3:
            raise OptionError(f"simulator: needs at least 3 observed frames for the ego's speed, got {obs_len}")
        return self.network(pred_len)

    def candidates_module(self, obs_len: int, pred_len: int) -> torch.nn.Module:
        """The export's candidate-plans graph (``followme_core.runtime``): the law on C plans per window."""
        from followme_plugins.predictors.simulator_network import SimulatorCandidatesNetwork

        return SimulatorCandidatesNetwork(self.export_module(obs_len, pred_len))

    def noise_dims(self, pred_len: int) -> tuple[int, ...]:
        """The style's dimensions, then one per drift the law has (the acceleration's, the lateral one's)."""
        return (len(self.style_mean) + (1 if self.drift_ft_s2 > 0 else 0) + (1 if self.lateral_drift_ft > 0 else 0),)

    @property
    def noise_held_dims(self) -> int:
        """How many leading noise dimensions are a driver's, held for a whole rollout: the style's."""
        return len(self.style_mean)

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "format": FORMAT,
            "plan_form": self.plan_form,
            "frame_rate": self.frame_rate,
            "plan_first_frame": self.plan_first_frame,
            "style_names": list(style_names()),
            "style_mean": self.style_mean.tolist(),
            "style_tril": self.style_tril.tolist(),
            "drift_ft_s2": self.drift_ft_s2,
            "drift_s": self.drift_s,
            "lateral_drift_ft": self.lateral_drift_ft,
            "fit": self.fit_record,
        }

    @classmethod
    def from_parameters(cls, params: dict[str, Any]) -> SimulatorPredictor:
        if params.get("format") != FORMAT:
            raise ValueError(f"format {params.get('format')!r}, expected {FORMAT!r}")
        if list(params["style_names"]) != list(style_names()):
            raise ValueError(f"style dimensions {params['style_names']}, this version has {list(style_names())}")
        return cls(
            float(params["frame_rate"]),
            params["style_mean"],
            params["style_tril"],
            int(params["plan_first_frame"]),
            params.get("fit"),
            float(params.get("drift_ft_s2", 0.0)),  # parameter files before the drift have none
            float(params.get("drift_s", 1.0)),
            float(params.get("lateral_drift_ft", 0.0)),
        )


def law_inputs(predictor_name: str, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The graph's ``obs [B, T_obs, N, 2]``, ``plan [B, P, 2]`` (relative to each window's last observed ego
    position, subtracted in float64, as ``followme_core.runtime`` does) and ``plan_valid [B, P]``, float64 tensors."""
    import torch

    if batch.lead_plan is None:
        raise OptionError(f"predictor {predictor_name!r} needs the lead's plan (space-time), which these windows do not carry")
    if batch.obs_len < 3:
        raise OptionError(f"predictor {predictor_name!r}: needs at least 3 observed frames for the ego's speed, got {batch.obs_len}")
    origin = batch.last_ego_position
    obs = (batch.obs - origin[:, None, None]) * batch.mask[:, None, :, None]
    plan = batch.lead_plan.positions - origin[:, None]
    return torch.from_numpy(obs), torch.from_numpy(plan), torch.from_numpy(batch.lead_plan.valid.astype(np.float64))


@hookimpl
def register_predictors(register):
    register(
        "simulator",
        SimulatorPredictor,
        description="closed-loop driver simulator: IDM along the lead's planned path with per-driver styles (fit with simulator-fit)",
    )
