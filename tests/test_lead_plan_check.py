"""The per-window lead-reaction check on hand-made recordings: a lead on a plan, and one that waits for the ego."""

from __future__ import annotations

import numpy as np
import pytest

from followme_core.data.windows import WindowProtocol, windows_from_recordings
from followme_core.scoring.lead_plan_check import lead_reaction_check

FRAMES = 600


def recording(gap_ft: float, waits: bool, seed: int) -> np.ndarray:
    """Lead and ego on +x; the lead's speed wobbles along the road the same way in every recording,
    and with ``waits`` it also drives slower the further the ego falls behind."""
    rng = np.random.default_rng(seed)
    lead_x = np.zeros(FRAMES)
    ego_x = np.full(FRAMES, -gap_ft)
    ego_speed = 40.0 + 8.0 * np.sin(np.arange(FRAMES) / 40.0 + rng.uniform(0, 6))
    for t in range(FRAMES - 1):
        planned = 40.0 + 5.0 * np.sin(lead_x[t] / 300.0)
        gap = lead_x[t] - ego_x[t]
        lead_x[t + 1] = lead_x[t] + (planned - (0.1 * (gap - 200.0) if waits else 0.0)) / 10
        ego_x[t + 1] = ego_x[t] + ego_speed[t] / 10
    xy = np.zeros((FRAMES, 2, 5))
    xy[:, 0, 0], xy[:, 1, 0] = ego_x, lead_x
    xy[:, 0, 2] = xy[:, 1, 3] = 1.0
    return xy


@pytest.mark.parametrize("waits", [False, True])
def test_the_check_tells_a_planned_lead_from_one_that_waits(waits):
    recordings = [(f"r{i}", recording(150.0 + 40 * i, waits, i)) for i in range(5)]
    protocol = WindowProtocol(pred_len=30, lead_plan_from=-120)
    windows = windows_from_recordings(recordings, protocol).batch
    check = lead_reaction_check(windows, recordings, lambda name: "one condition", 10.0, protocol.obs_len)
    assert check.windows == len(windows) and check.without_profile == 0
    if waits:
        assert check.correlation < -0.25 and check.slope_per_100ft < -1.0
    else:
        assert abs(check.correlation) < 0.2 and check.residual_std < 0.5
