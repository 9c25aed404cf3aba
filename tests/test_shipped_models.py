"""The models shipped in models_onnx/: they load, reproduce their cards' test metrics, match the
torch model they were exported from, and run from examples/embed.py.

Runs in the base install too (numpy + onnxruntime, no torch): the parity test then skips.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from followme_core.runtime import OnnxPredictor, read_card, relative_positions

ROOT = Path(__file__).resolve().parents[1]
#: The models, not the candidate-plans graphs shipped beside plan models (named in their cards).
MODELS = sorted(p for p in (ROOT / "models_onnx").glob("*.onnx") if not p.name.endswith(".candidates.onnx"))
PLAN_MODELS = [p for p in MODELS if "plan" in read_card(p)["inputs"]]


@pytest.fixture(scope="module")
def test_windows(real_data):
    from followme_core.api import open_dataset

    dataset = open_dataset("followme", data_dir=real_data)
    return {h: dataset.windows("test", h).batch for h in dataset.horizons}


def model_id(path: Path) -> str:
    return path.stem


def test_models_are_shipped():
    assert MODELS, "models_onnx/ holds no .onnx model"


@pytest.mark.parametrize("model", MODELS, ids=model_id)
def test_shipped_model_loads_with_its_card(model):
    predictor = OnnxPredictor(model)
    card = read_card(model)
    assert predictor.horizon == card["horizon"] and card["test_metrics"]["split"] == "test"
    assert card["test_metrics"]["measured_with"].startswith("followme eval --predictor onnx")


@pytest.mark.real_data
@pytest.mark.parametrize("model", MODELS, ids=model_id)
def test_shipped_model_reproduces_its_card_metrics(model, test_windows):
    from followme_core.api import create_metrics
    from followme_core.scoring.evaluation import evaluate

    card = read_card(model)
    recorded = card["test_metrics"]
    windows = test_windows[card["horizon"]]
    assert len(windows) == recorded["n_windows"]
    result = evaluate(OnnxPredictor(model), windows, create_metrics(["ade", "fde"]), recorded["num_samples"], recorded["seed"])
    for name in ("ade", "fde"):
        assert result.metrics[name] == pytest.approx(recorded["metrics"][name], rel=1e-4)


def torch_module(card):
    from followme_core.api import create_predictor

    checkpoint = card.get("source_checkpoint")
    settings = {k: v for k, v in card["settings"].items() if k != "name"}
    predictor = create_predictor(card["predictor"], ROOT / checkpoint) if checkpoint else create_predictor(card["predictor"], **settings)
    return predictor.export_module(card["obs_len"], card["pred_len"]).eval()


@pytest.mark.real_data
@pytest.mark.parametrize("model", MODELS, ids=model_id)
def test_onnx_matches_torch_to_float32_precision(model, test_windows):
    """Within 1e-4 ft, or 1e-6 of the window's largest predicted position (8 float32 ulps) where
    positions reach hundreds of feet: there two CPUs' kernels (vector widths, fused multiply-adds)
    round differently, by 1-2 ulps of float32 (6e-5 ft at 512-1024 ft) inside the network."""
    torch = pytest.importorskip("torch", reason="parity needs the train extra (torch)")
    from followme_core.seeding import standard_normal

    card = read_card(model)
    runtime = OnnxPredictor(model)
    batch = test_windows[card["horizon"]][:256]
    origin = batch.last_ego_position
    feeds = {
        "obs": np.where(batch.mask[:, None, :, None], batch.obs - origin[:, None, None], 0.0),
        "classes": batch.classes,
        "mask": batch.mask,
        "noise": standard_normal(0, batch, (20, *card["noise"]["dims"])),
    }
    if "plan" in card["inputs"]:
        feeds["plan"], feeds["plan_valid"] = batch.lead_plan.positions - origin[:, None], batch.lead_plan.valid
    names = list(card["inputs"])
    feeds = {name: feeds[name].astype(card["inputs"][name]["dtype"]) for name in names}
    (onnx_out,) = runtime.session.run(["future"], {n: feeds[n] for n in names})
    with torch.inference_mode():
        module = torch_module(card).to(getattr(torch, card["outputs"]["future"]["dtype"]))
        torch_out = module(*(torch.from_numpy(feeds[n]) for n in names)).numpy()
    expected = relative_positions(card, torch_out)
    scale = np.abs(expected).max(axis=(1, 2, 3), keepdims=True)
    excess = np.abs(relative_positions(card, onnx_out) - expected) - (1e-4 + 1e-6 * scale)
    assert excess.max() <= 0, f"ONNX and torch differ by {excess.max():.2g} ft beyond the bound"


@pytest.mark.parametrize("model", MODELS, ids=model_id)
def test_embed_example_predicts_with_a_shipped_model(model, tmp_path):
    from followme_core.lead_plan import plan_to_dict
    from followme_core.testing import example_batch, following_batch

    card = read_card(model)
    plan_model = "plan" in card["inputs"]
    scene = (
        following_batch(pred_len=card["pred_len"], first_frame=card["plan"]["first_frame"]).scene(3)
        if plan_model
        else example_batch().scene(3)
    )
    array = np.zeros((scene.obs_len, scene.num_vehicles, 5))
    array[..., :2] = scene.obs
    array[np.arange(scene.obs_len)[:, None], np.arange(scene.num_vehicles), 2 + scene.classes] = 1
    path = tmp_path / "scene.npy"
    np.save(path, array)
    plan = []
    if "plan" in card["inputs"]:
        plan = [tmp_path / "plan.json"]
        plan[0].write_text(json.dumps(plan_to_dict(scene.lead_plan)))
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "embed.py"), str(model), str(path), *map(str, plan)], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(model.with_suffix(".json").read_text())["predictor"] in proc.stdout


@pytest.mark.parametrize("model", PLAN_MODELS, ids=model_id)
def test_shipped_plan_models_predict_candidate_plans_on_their_candidates_graph_as_one_by_one(model):
    from followme_core import LeadPlan
    from followme_core.testing import following_batch
    from followme_core.whatif import edited_candidates

    card = read_card(model)
    scene = following_batch(pred_len=card["pred_len"], first_frame=card["plan"]["first_frame"]).scene(3)
    plans = LeadPlan.concatenate(
        [c.plan for c in edited_candidates(scene.lead_plan, {"shift_lateral": [-3.0, 3.0], "speed_scale": [0.8, 1.2]})]
    )
    runtime = OnnxPredictor(model)
    assert runtime.use_candidates_graph and (model.parent / card["candidates"]["file"]).is_file()
    together = runtime.predict_plans(scene, plans, 20, seed=1)
    one_by_one = OnnxPredictor(model, candidates=False)
    for i in range(len(plans)):
        np.testing.assert_allclose(
            together[i], one_by_one.predict_plans(scene, plans.select(np.array([i])), 20, seed=1)[0], rtol=0, atol=1e-4
        )


def test_single_windows_run_on_shape_specialised_sessions_with_the_same_results():
    from followme_core.testing import example_batch

    model = ROOT / "models_onnx" / "stgcnn-default-3s.onnx"
    specialised, dynamic = OnnxPredictor(model), OnnxPredictor(model, specialise=False)
    batch = example_batch(6, pred_len=30)
    for i in range(len(batch)):
        np.testing.assert_array_equal(specialised.predict(batch[i : i + 1], 5), dynamic.predict(batch[i : i + 1], 5))
    np.testing.assert_array_equal(specialised.predict(batch, 5), dynamic.predict(batch, 5))
    vehicle_counts = {int(batch[i : i + 1].mask.shape[1]) for i in range(len(batch))}
    assert specialised.specialised_session_count == len(vehicle_counts) and dynamic.specialised_session_count == 0
