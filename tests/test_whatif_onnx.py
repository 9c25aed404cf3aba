"""``whatif`` through an exported plan model: onnxruntime, no torch at run time, one batched call, on the
candidate-plans graph (the scene's part once) where the card names one."""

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

from followme_core import Batch, LeadPlan  # noqa: E402
from followme_core.api import open_dataset, whatif  # noqa: E402
from followme_core.runtime import OnnxPredictor, candidates_path, read_card  # noqa: E402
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


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """An untrained plan model (its plan encoder scaled up) at 3 s, eager and exported, and a scene with candidates.
    Its samples are widened (sample spread 1.6) and moved across the route-follow line (route snap 0.6, lateral scale 1.3), so each
    path below must do both the same way."""
    windows = open_dataset("synthetic", num_recordings=(1, 1, 1), duration_s=40.0).windows("test", HORIZON).batch
    predictor = built(windows[:4])
    predictor.sample_spread = 1.6
    predictor.route_snap, predictor.lateral_scale = 0.6, 1.3
    model = tmp_path_factory.mktemp("whatif") / "stgcnn-plan-3s.onnx"
    export_onnx(predictor, model, HORIZON, windows.obs_len, windows.pred_len, 10.0)
    scene = replace(windows.scene(len(windows) // 2), future=None, lead_future=None)
    grid = {"shift_lateral": [-3.0, 0.0, 3.0], "speed_scale": [0.8, 1.25], "turn_radius_scale": [1.0, 1.4]}
    return predictor, model, scene, edited_candidates(scene.lead_plan, grid)


def test_the_candidates_graph_equals_the_per_candidate_model_within_1e4_ft(exported):
    _, model, scene, candidates = exported
    card = read_card(model)
    assert card["candidates"]["file"] == candidates_path(model).name and candidates_path(model).is_file()
    assert card["candidates"]["inputs"]["plan"]["shape"] == ["batch", "candidates", card["plan"]["frames"], 2]
    batched = whatif(OnnxPredictor(model), scene, candidates, num_samples=20)
    per_candidate = OnnxPredictor(model, candidates=False)
    for result, candidate in zip(batched, candidates):
        (alone,) = whatif(per_candidate, scene, [candidate], num_samples=20)
        np.testing.assert_allclose(result.samples, alone.samples, rtol=0, atol=1e-4)
        for name, value in alone.measures.items():
            assert result.measures[name] == pytest.approx(value, abs=1e-4), name
    assert np.abs(batched[3].samples - batched[0].samples).max() > 1e-2, "the plans must still change the prediction"


def test_the_eager_candidate_path_equals_predict_on_the_repeated_scene(exported):
    predictor, _, scene, candidates = exported
    plans = LeadPlan.concatenate([c.plan for c in candidates])
    together = predictor.predict_plans(scene, plans, num_samples=8, seed=3)
    for i in range(len(candidates)):
        alone = predictor.predict(Batch.for_plans(scene, plans.select(np.array([i]))), num_samples=8, seed=3)[0]
        np.testing.assert_allclose(together[i], alone, rtol=0, atol=1e-4)


def test_a_model_without_its_candidates_graph_runs_whatif_on_the_repeated_scene(exported, tmp_path):
    _, model, scene, candidates = exported
    card = read_card(model)
    del card["candidates"]
    plain = OnnxPredictor(model, card=card)
    assert not plain.use_candidates_graph
    for a, b in zip(
        whatif(plain, scene, candidates[:3], num_samples=5), whatif(OnnxPredictor(model), scene, candidates[:3], num_samples=5)
    ):
        np.testing.assert_allclose(a.samples, b.samples, rtol=0, atol=1e-4)
