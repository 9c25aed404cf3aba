"""whatif against the simulator's re-run of a window under each edited plan (issue 18, item 4), on a small scale;
``benchmarks/whatif_validation.py synthetic`` runs the full comparison."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from followme_core import LeadPlan
from followme_core.api import create_predictor, open_dataset
from followme_core.whatif import edited_candidates, following_measures, spearman, whatif


@pytest.mark.slow
def test_idm_ranks_speed_edits_like_the_resimulated_drivers():
    dataset = open_dataset("synthetic-plans", num_recordings=(1, 1, 2), duration_s=60.0)
    batch = dataset.windows("test", "8s").batch
    gap = following_measures(batch.future[:, None], batch.lead_plan, batch.last_ego_position)["time_gap_s"]
    following = np.flatnonzero((gap > 1.0) & (gap < 6.0))  # windows where the ego follows (not standing at a start)
    predictor = create_predictor("idm")
    within = []
    for row in following[np.linspace(0, len(following) - 1, 4).astype(int)]:
        scene = replace(batch.scene(int(row)), future=None, lead_future=None)
        recorded = dataset.simulate_window(scene.source, scene.start_frame, batch.pred_len)
        np.testing.assert_allclose(recorded, batch.future[row])  # the original plan reproduces the window
        candidates = edited_candidates(scene.lead_plan, {"speed_scale": [0.8, 0.9, 1.1, 1.25]})
        results = whatif(predictor, scene, candidates, num_samples=10)
        outcome = np.stack([dataset.simulate_window(scene.source, scene.start_frame, batch.pred_len, c.plan) for c in candidates])
        start = np.repeat(scene.obs[None, -1, 0], len(candidates), 0)
        truth = following_measures(outcome[:, None], LeadPlan.concatenate([c.plan for c in candidates]), start)
        assert np.ptp(truth["time_gap_s"]) > 0.01, "a faster or slower lead must change the re-simulated time gap"
        within.append(spearman(np.array([r.measures["time_gap_s"] for r in results]), truth["time_gap_s"]))
    # Within a scene the edits move the true gap by hundredths to tenths of a second, so five candidates rank
    # coarsely; the full study (27 candidates in each of 16 scenes) measures 0.80 on average.
    assert np.mean(within) > 0.3, within
