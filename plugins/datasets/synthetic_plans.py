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
from followme_plugins.datasets.synthetic import SyntheticDataset


class SyntheticPlansDataset(SyntheticDataset):
    """``synthetic`` with varied lead plans; same options (see ``SyntheticDataset``)."""

    name = "synthetic-plans"
    plans = "varied"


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
