"""The plan-using FollowMe-STGCNN (``stgcnn-plan``): shapes and conformance, the plan as an input,
refusal without plans, the recipe, checkpoints, and ONNX parity with the plan as a graph input."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

torch = pytest.importorskip("torch")
pytest.importorskip("onnx", reason="export needs the train extra: pip install -e '.[train]'")

from followme_cli.main import cli  # noqa: E402
from followme_core import Batch, LeadPlan, OptionError, TrainConfig  # noqa: E402
from followme_core.api import check_plan_support, open_dataset  # noqa: E402
from followme_core.lead_plan import plan_to_dict  # noqa: E402
from followme_core.runtime import OnnxPredictor, read_card  # noqa: E402
from followme_core.testing import check_predictor  # noqa: E402
from followme_plugins.predictors.stgcnn import StgcnnPredictor  # noqa: E402
from followme_plugins.predictors.stgcnn_plan import StgcnnPlanPredictor  # noqa: E402
from followme_plugins.trainers.imle import RECIPES, ImleTrainer  # noqa: E402

HORIZON = "3s"


@pytest.fixture(scope="module")
def windows() -> Batch:
    """Synthetic test windows at 3 s, which carry the lead's plan (12 s back)."""
    batch = open_dataset("synthetic", num_recordings=(1, 1, 1), duration_s=40.0).windows("test", HORIZON).batch
    return batch[np.linspace(0, len(batch) - 1, 6).astype(int)]


def built(batch: Batch, seed: int = 0) -> StgcnnPlanPredictor:
    torch.manual_seed(seed)
    predictor = StgcnnPlanPredictor()
    predictor.build(predictor.network_settings(RECIPES["plan"].variant, batch), "plan")
    # Untrained weights leave the plan encoder's share of the output tiny; scale it up so that the
    # tests below see the plan's effect (and parity is checked where it matters).
    with torch.no_grad():
        for parameter in predictor.network.plan_encoder.parameters():
            parameter.mul_(4.0)
    return predictor


def built_settings():
    return StgcnnPlanPredictor.settings_type("plan", 30, 10, -120)


def test_warm_start_from_the_default_model_predicts_what_it_predicts(windows):
    default = StgcnnPredictor()
    torch.manual_seed(1)
    default.build(default.network_settings("ours", windows), "default")
    predictor = built(windows)
    predictor.network.warm_start(default.network)
    np.testing.assert_allclose(predictor.predict(windows, 5, seed=1), default.predict(windows, 5, seed=1), atol=1e-6)
    with pytest.raises(OptionError, match="warm start"):
        predictor.network.warm_start(built(windows).network)


def shifted(batch: Batch, offset_ft: float) -> Batch:
    """``batch`` with every lead plan moved ``offset_ft`` feet along +y (map frame)."""
    plan = batch.lead_plan
    return replace(batch, lead_plan=LeadPlan(plan.positions + [0.0, offset_ft], plan.valid, plan.first_frame, plan.frame_rate))


def test_plan_model_conforms_and_declares_its_plan_form(windows):
    predictor = built(windows)
    assert StgcnnPlanPredictor.plan_form == "space-time" and StgcnnPredictor.plan_form is None
    check_predictor(predictor, windows)
    samples = predictor.predict(windows, num_samples=5, seed=0)
    assert samples.shape == (len(windows), 5, windows.pred_len, 2) and samples.dtype == np.float64
    assert not np.allclose(samples[:, 0], samples[:, 1]), "the noise must make samples differ"


def test_the_plan_is_an_input(windows):
    predictor = built(windows)
    samples = predictor.predict(windows, num_samples=3, seed=0)
    moved = predictor.predict(shifted(windows, 30.0), num_samples=3, seed=0)
    assert np.abs(moved - samples).max() > 1e-3, "moving the plan must move the prediction"
    assert (~windows.lead_plan.valid).any(), "the test windows should have plan frames before the lead passed the ego"
    # Plan frames before the valid part are padding: what they hold changes nothing.
    network = predictor.network
    obs, classes, mask, plan, plan_valid = network.batch_inputs(windows)
    noise = torch.randn(len(windows), 3, 4)
    with torch.no_grad():
        edited = torch.where(plan_valid[..., None] > 0, plan, plan + 500.0)
        torch.testing.assert_close(
            network(obs, classes, mask, edited, plan_valid, noise), network(obs, classes, mask, plan, plan_valid, noise)
        )


def test_windows_without_a_plan_are_refused_in_one_line(windows):
    predictor = built(windows)
    with pytest.raises(OptionError, match="needs the lead's plan \\(space-time\\)"):
        predictor.predict(replace(windows, lead_plan=None))
    with pytest.raises(OptionError, match="needs the lead's plan \\(space-time\\), which data set 'eth_ucy' does not provide"):
        check_plan_support(predictor, open_dataset("eth_ucy"))
    result = CliRunner().invoke(cli, ["eval", "--predictor", "stgcnn-plan", "--dataset", "eth_ucy", "--horizon", "4.8s"])
    assert result.exit_code != 0 and "does not provide" in result.output and len(result.output.strip().splitlines()) == 1


def test_a_plan_of_another_length_is_refused(windows):
    predictor = built(windows)
    plan = windows.lead_plan
    shorter = LeadPlan(plan.positions[:, 20:], plan.valid[:, 20:] | True, plan.first_frame + 20, plan.frame_rate)
    with pytest.raises(OptionError, match="reads plans from frame -120"):
        predictor.predict(replace(windows, lead_plan=shorter))


def test_recipes_belong_to_their_predictor(tmp_path):
    config = TrainConfig(out_dir=tmp_path, horizon=HORIZON, epochs=1)
    trainer = ImleTrainer(config)  # no recipe given: stgcnn-plan gets its own
    trainer.use_recipe_for("stgcnn-plan")
    assert trainer.recipe_name == "plan"
    with pytest.raises(OptionError, match="recipe 'plan' builds predictor 'stgcnn-plan', not 'stgcnn'"):
        ImleTrainer(replace(config, recipe="plan")).use_recipe_for("stgcnn")
    with pytest.raises(OptionError, match="recipe 'default' builds predictor 'stgcnn', not 'stgcnn-plan'"):
        ImleTrainer(replace(config, recipe="default")).use_recipe_for("stgcnn-plan")
    # `plan` is trained as `default` is; its variant is `ours` plus the plan encoder.
    plan, default = RECIPES["plan"], RECIPES["default"]
    assert (plan.loop, plan.selection, plan.samples, plan.loss_on, plan.triplet_weight, plan.all_samples_weight) == (
        default.loop,
        default.selection,
        default.samples,
        default.loss_on,
        default.triplet_weight,
        default.all_samples_weight,
    )
    assert (plan.variant, default.variant) == ("plan", "ours")
    with pytest.raises(OptionError, match="variant: 'ours' is not one of plan"):
        StgcnnPlanPredictor().network_type(replace(built_settings(), variant="ours"))


def test_save_load_round_trip(windows, tmp_path):
    predictor = built(windows)
    predictor.save(tmp_path)
    loaded = StgcnnPlanPredictor.load(tmp_path)
    assert loaded.settings == predictor.settings and loaded.settings.plan_first_frame == -120
    np.testing.assert_array_equal(loaded.predict(windows, 4, seed=2), predictor.predict(windows, 4, seed=2))


@pytest.fixture(scope="module")
def exported(windows, tmp_path_factory):
    from followme_core.runtime.export import export_onnx

    predictor = built(windows)
    out = tmp_path_factory.mktemp("onnx") / "stgcnn-plan-3s.onnx"
    export_onnx(predictor, out, HORIZON, windows.obs_len, windows.pred_len, 10.0)
    return predictor, out


def test_onnx_parity_with_the_plan_input(windows, exported):
    predictor, model = exported
    card = read_card(model)
    assert card["plan"]["first_frame"] == -120 and card["plan"]["frames"] == windows.pred_len + 121
    assert list(card["inputs"]) == ["obs", "classes", "mask", "plan", "plan_valid", "noise"]
    assert card["inputs"]["plan"]["shape"] == ["batch", windows.pred_len + 121, 2]
    runtime = OnnxPredictor(model)
    assert runtime.plan_form == "space-time"
    expected = predictor.predict(windows, 20, seed=3)
    np.testing.assert_allclose(runtime.predict(windows, 20, seed=3), expected, atol=1e-4)
    np.testing.assert_allclose(runtime.predict_scene(windows.scene(2), 20, seed=3), expected[2], atol=1e-4)
    moved = shifted(windows, 30.0)
    np.testing.assert_allclose(runtime.predict(moved, 20, seed=3), predictor.predict(moved, 20, seed=3), atol=1e-4)
    with pytest.raises(OptionError, match="needs the lead's plan"):
        runtime.predict(replace(windows, lead_plan=None))


def scene_and_plan_files(windows, tmp_path, index: int = 1):
    scene = windows.scene(index)
    array = np.zeros((*scene.obs.shape[:2], 5))
    array[..., :2] = scene.obs
    array[:, np.arange(scene.num_vehicles), 2 + scene.classes] = 1.0
    np.save(tmp_path / "scene.npy", array)
    (tmp_path / "plan.json").write_text(json.dumps(plan_to_dict(scene.lead_plan)))
    return tmp_path / "scene.npy", tmp_path / "plan.json"


def test_predict_command_and_embed_example_take_the_plan(windows, exported, tmp_path):
    predictor, model = exported
    scene_path, plan_path = scene_and_plan_files(windows, tmp_path)
    # A scene file carries no recording name or start frame, which key the noise.
    expected = predictor.predict(Batch.from_scenes([replace(windows.scene(1), source="", start_frame=0)]), 20, seed=0)[0]
    result = CliRunner().invoke(
        cli, ["predict", "--model", str(model), "--input", str(scene_path), "--lead-plan", str(plan_path), "--json"]
    )
    assert result.exit_code == 0, result.output
    np.testing.assert_allclose(np.array(json.loads(result.stdout)["samples"]), expected, atol=1e-3)
    missing = CliRunner().invoke(cli, ["predict", "--model", str(model), "--input", str(scene_path)])
    assert missing.exit_code != 0 and "--lead-plan" in missing.output
    plan = json.loads(plan_path.read_text())
    (tmp_path / "short.json").write_text(json.dumps({**plan, "positions": plan["positions"][5:], "valid": plan["valid"][5:]}))
    short = CliRunner().invoke(
        cli, ["predict", "--model", str(model), "--input", str(scene_path), "--lead-plan", str(tmp_path / "short.json")]
    )
    assert short.exit_code != 0 and "frames" in short.output and len(short.output.strip().splitlines()) == 1
    proc = subprocess.run(
        [sys.executable, "examples/embed.py", str(model), str(scene_path), str(plan_path)], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    assert "stgcnn-plan 3s: 20 samples" in proc.stdout
