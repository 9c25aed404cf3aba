"""``whatif`` through an exported plan model: onnxruntime, no torch at run time, one batched call."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("onnx", reason="export needs the train extra: pip install -e '.[train]'")
torch = pytest.importorskip("torch")
pytest.importorskip(
    "followme_plugins.predictors.stgcnn_plan",
    reason="the plan STGCNN and the runtime's plan input (issue 17, branch i17-plan-model) are not merged",
)

from followme_core.api import open_dataset, whatif  # noqa: E402
from followme_core.runtime import OnnxPredictor  # noqa: E402
from followme_core.runtime.export import export_onnx  # noqa: E402
from followme_core.whatif import Candidate, edited_candidates  # noqa: E402
from tests.test_stgcnn_plan import HORIZON, built  # noqa: E402


@pytest.mark.slow
def test_whatif_through_the_onnx_plan_model_matches_eager_and_the_per_candidate_loop(tmp_path):
    windows = open_dataset("synthetic", num_recordings=(1, 1, 1), duration_s=40.0).windows("test", HORIZON).batch
    predictor = built(windows[:4])
    model = tmp_path / "stgcnn-plan-3s.onnx"
    export_onnx(predictor, model, HORIZON, windows.obs_len, windows.pred_len, 10.0)
    scene = replace(windows.scene(len(windows) // 2), future=None, lead_future=None)
    candidates = edited_candidates(scene.lead_plan, {"shift_lateral": [-3.0, 3.0], "speed_scale": [0.8, 1.25]})
    onnx = OnnxPredictor(model, threads=1)
    batched = whatif(onnx, scene, candidates, num_samples=6)
    eager = whatif(predictor, scene, candidates, num_samples=6)
    for a, b in zip(batched, eager):
        np.testing.assert_allclose(a.samples, b.samples, atol=1e-3)
    for result, candidate in zip(batched, candidates):
        (alone,) = whatif(onnx, scene, [Candidate(candidate.label, candidate.plan)], num_samples=6)
        np.testing.assert_allclose(result.samples, alone.samples, atol=1e-4)
    # Different plans give different predictions; the path string works like the predictor.
    assert np.abs(batched[1].samples - batched[0].samples).max() > 1e-3
    by_path = whatif(str(model), scene, candidates[:2], num_samples=6)
    np.testing.assert_allclose(by_path[1].samples, batched[1].samples)
