"""Export to ONNX and the torch-free runtime: parity, card checks, the predict command."""

import json
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core.errors import CheckpointError, OptionError
from followme_core.runtime import OnnxPredictor, read_card
from followme_core.testing import check_predictor, example_batch
from followme_plugins.predictors.kalman import KalmanPredictor
from tests.helpers import assert_runs_without

pytest.importorskip("onnx", reason="export needs the train extra: pip install -e '.[train]'")


@pytest.fixture(scope="module")
def kalman_model(tmp_path_factory):
    from followme_core.runtime.export import export_onnx

    out = tmp_path_factory.mktemp("onnx") / "kalman-1s.onnx"
    export_onnx(KalmanPredictor(), out, "1.2s", 10, 12, 10.0)
    return out


def test_exported_kalman_matches_the_numpy_filter(kalman_model):
    batch = example_batch()
    onnx_samples = OnnxPredictor(kalman_model).predict(batch, 20, seed=5)
    np.testing.assert_allclose(onnx_samples, KalmanPredictor().predict(batch, 20, seed=5), atol=1e-3)


def test_onnx_predictor_conforms(kalman_model):
    check_predictor(OnnxPredictor(kalman_model))


def test_card_records_the_graph_contract(kalman_model):
    card = read_card(kalman_model)
    assert card["inputs"]["noise"]["shape"] == ["batch", "samples", 13, 4]
    assert card["outputs"]["future"]["shape"] == ["batch", "samples", 12, 2]
    assert card["pred_len"] == 12 and card["predictor"] == "kalman"


def test_missing_or_disagreeing_card_is_refused(kalman_model, tmp_path):
    copy = tmp_path / "m.onnx"
    copy.write_bytes(kalman_model.read_bytes())
    with pytest.raises(CheckpointError, match="model card missing"):
        OnnxPredictor(copy)
    card = read_card(kalman_model)
    card["outputs"]["future"]["shape"][2] = 30
    card["pred_len"], card["horizon"] = 30, "3s"
    (tmp_path / "m.json").write_text(json.dumps(card))
    with pytest.raises(CheckpointError, match="future has shape"):
        OnnxPredictor(copy)
    copy.write_bytes(b"not onnx")
    with pytest.raises(CheckpointError, match="not a loadable ONNX model"):
        OnnxPredictor(copy)


def test_wrong_horizon_is_refused(kalman_model):
    with pytest.raises(OptionError, match="predicts 12 frames"):
        OnnxPredictor(kalman_model).predict(example_batch(pred_len=30))


def test_runtime_imports_no_torch(kalman_model):
    assert_runs_without(
        ("torch", "onnx"),
        (
            "from followme_core.runtime import OnnxPredictor\nfrom followme_core.testing import example_batch\n"
            f"OnnxPredictor({str(kalman_model)!r}).predict(example_batch(), 3)\n"
        ),
    )


def scene_file(tmp_path, mutate=None):
    batch = example_batch()
    array = np.zeros((10, 3, 5))
    array[..., :2] = batch.obs[2, :, :3]
    array[:, 0, 2] = array[:, 1, 3] = array[:, 2, 4] = 1
    if mutate:
        mutate(array)
    path = tmp_path / "scene.npy"
    np.save(path, array)
    return path, batch.scene(2)


def test_predict_command_json_and_plot(kalman_model, tmp_path):
    path, scene = scene_file(tmp_path)
    result = CliRunner().invoke(
        cli, ["predict", "--model", str(kalman_model), "--input", str(path), "--json", "--samples", "4", "--plot", str(tmp_path / "p.png")]
    )
    assert result.exit_code == 0, result.output
    samples = np.array(json.loads(result.stdout)["samples"])
    assert samples.shape == (4, 12, 2) and (tmp_path / "p.png").exists()
    positions = tmp_path / "scene.json"
    positions.write_text(json.dumps({"positions": scene.obs.tolist(), "classes": scene.classes.tolist()}))
    again = CliRunner().invoke(cli, ["predict", "--model", str(kalman_model), "--input", str(positions), "--json", "--samples", "4"])
    assert again.exit_code == 0 and np.array(json.loads(again.stdout)["samples"]).shape == (4, 12, 2)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda a: a.__setitem__((3, 1, 0), np.nan), "non-finite"),
        (lambda a: a.__setitem__((3, 1, 3), 0.5), "one-hot"),
    ],
)
def test_predict_command_rejects_bad_scenes(kalman_model, tmp_path, mutate, message):
    path, _ = scene_file(tmp_path, mutate)
    result = CliRunner().invoke(cli, ["predict", "--model", str(kalman_model), "--input", str(path)])
    assert result.exit_code == 1 and message in result.stderr


def test_predict_command_rejects_wrong_shape_and_horizon(kalman_model, tmp_path):
    path = tmp_path / "short.npy"
    short = np.zeros((4, 2, 5))
    short[:, 0, 2] = short[:, 1, 3] = 1
    np.save(path, short)
    result = CliRunner().invoke(cli, ["predict", "--model", str(kalman_model), "--input", str(path)])
    assert result.exit_code == 1 and "observes 10 frames, got 4" in result.stderr
    good, _ = scene_file(tmp_path)
    result = CliRunner().invoke(cli, ["predict", "--model", str(kalman_model), "--input", str(good), "--horizon", "3s"])
    assert result.exit_code == 1 and "predicts 1.2s, not 3s" in result.stderr


def test_embed_example_runs_with_numpy_and_onnxruntime_only(kalman_model, tmp_path):
    from followme_core.paths import CHECKOUT_ROOT

    path, _ = scene_file(tmp_path)
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", str(CHECKOUT_ROOT / "examples" / "embed.py"), str(kalman_model), str(path)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert "mean final position" in proc.stdout
    imported = {line.split("|")[-1].strip().split(".")[0] for line in proc.stderr.splitlines() if "|" in line}
    assert not imported & {"torch", "followme_core", "onnx"}


def test_embed_example_asks_for_the_plan_of_a_plan_model(kalman_model, tmp_path):
    import shutil

    from followme_core.paths import CHECKOUT_ROOT

    model = tmp_path / "planned.onnx"
    shutil.copy(kalman_model, model)
    card = json.loads(kalman_model.with_suffix(".json").read_text())
    card["inputs"]["plan"] = {"dtype": "float32", "shape": ["batch", 151, 2]}
    model.with_suffix(".json").write_text(json.dumps(card))
    path, _ = scene_file(tmp_path)
    proc = subprocess.run(
        [sys.executable, str(CHECKOUT_ROOT / "examples" / "embed.py"), str(model), str(path)], capture_output=True, text=True
    )
    assert proc.returncode == 1 and proc.stderr.strip() == f"{model} reads the lead's plan: pass plan.json as the third argument"
