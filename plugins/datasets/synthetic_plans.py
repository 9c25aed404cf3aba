"""Synthetic scenes whose lead plans vary, so the plan carries information the FollowMe data lacks.

The same simulator, drivers and routes as ``synthetic`` (the same seed gives the same driver and
route), but the lead's plan changes along the route: cruise speed changes, stops, lateral offsets
in its lane and turns taken wider or tighter (``simulator.plans.varied_program``). The ego reacts:
it follows the lead's speed by IDM with a reaction lag and steers along the lead's path, followed
partly (``simulator.steering``). ``simulate_window`` re-simulates a window under an edited plan.
``synthetic-plans-gipps`` is the same scenes driven by the second driver family (Gipps' car following,
a Stanley controller copying the lead's line with a lag: ``simulator.gipps_stanley``), a law no
predictor shares, for validating ``whatif`` on drivers it was not fitted to.
"""

from __future__ import annotations

from followme_core import hookimpl
from followme_plugins.datasets.simulator.plans import CRUISE_FACTORS, MAX_OFFSET_FT, TURN_OFFSET_FT
from followme_plugins.datasets.simulator.roads import LANE_FT, LEFT_RADIUS_FT, RIGHT_RADIUS_FT
from followme_plugins.datasets.synthetic import _SPEEDS_MPH, SyntheticDataset

#: The turn radii of the lane the lead drives (ft): the right lane is inside a right turn, outside a left one.
_LANE_RADII_FT = (RIGHT_RADIUS_FT - LANE_FT, LEFT_RADIUS_FT + LANE_FT)


class SyntheticPlansDataset(SyntheticDataset):
    """``synthetic`` with varied lead plans; same options (see ``SyntheticDataset``)."""

    name = "synthetic-plans"
    plans = "varied"
    #: From the simulator's constants (``simulator.plans``): the lead drives up to ``MAX_OFFSET_FT`` either side
    #: of its lane centre; its speed ranges over ``CRUISE_FACTORS`` of either condition's cruise speed, so two
    #: plans' speeds differ by at most the ratio of the extremes; it takes a turn up to ``TURN_OFFSET_FT[1]``
    #: feet wider or tighter, a radius scale of (r - 5) / r to (r + 5) / r over the lane's turn radii r.
    plan_variation = {
        "shift_lateral": (-MAX_OFFSET_FT, MAX_OFFSET_FT),
        "speed_scale": (
            CRUISE_FACTORS[0] * _SPEEDS_MPH[0] / (CRUISE_FACTORS[1] * _SPEEDS_MPH[-1]),
            CRUISE_FACTORS[1] * _SPEEDS_MPH[-1] / (CRUISE_FACTORS[0] * _SPEEDS_MPH[0]),
        ),
        "turn_radius_scale": (
            min((r - TURN_OFFSET_FT[1]) / r for r in _LANE_RADII_FT),
            max((r + TURN_OFFSET_FT[1]) / r for r in _LANE_RADII_FT),
        ),
    }


class SyntheticPlansGippsDataset(SyntheticPlansDataset):
    """``synthetic-plans`` driven by the ``gipps-stanley`` family; same options."""

    name = "synthetic-plans-gipps"
    default_family = "gipps-stanley"


@hookimpl
def register_datasets(register):
    register(
        "synthetic-plans",
        SyntheticPlansDataset,
        description="synthetic scenes whose lead plans vary (speed changes, stops, lane offsets, wider/tighter turns); the ego reacts (feet, 10 Hz)",
    )
    register(
        "synthetic-plans-gipps",
        SyntheticPlansGippsDataset,
        description="synthetic-plans' scenes driven by Gipps' car following and a Stanley controller copying the lead's line (feet, 10 Hz)",
    )
