"""A scene cut from a recording by hand goes through the data set's window filter, so it gives the window's samples."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core.data.windows import WindowProtocol, windows_from_recordings
from followme_core.runtime import OnnxPredictor, model_scene, read_scene
from followme_core.scene import Batch, Scene

from .helpers import straight_recording

pytest.importorskip("onnxruntime")

MODEL = Path(__file__).resolve().parents[1] / "models_onnx" / "stgcnn-default-3s.onnx"


def scene_array(scene) -> np.ndarray:
    """``[T_obs, N, 5]``: the scene's positions and one-hot classes, as a scene.npy holds them."""
    array = np.zeros((scene.obs_len, scene.num_vehicles, 5))
    array[..., :2] = scene.obs
    array[:, np.arange(scene.num_vehicles), 2 + scene.classes.astype(int)] = 1.0
    return array


def test_a_raw_slice_gives_the_data_sets_window_samples(tmp_path):
    recording = straight_recording(frames=80, others=3)
    recording[:, 3, :2] = [150.0, 40.0]  # near the ego: kept
    recording[:, 4, :2] = [4000.0, -900.0]  # far from it: the data set's window leaves it out
    window = windows_from_recordings([("rec.npy", recording)], WindowProtocol(pred_len=30)).batch.scene(1)
    assert window.start_frame == 10 and window.num_vehicles == 4
    np.save(tmp_path / "window.npy", scene_array(window))
    np.save(tmp_path / "raw.npy", recording[10:20])
    predictor = OnnxPredictor(MODEL)
    raw = read_scene(tmp_path / "raw.npy")
    kept, dropped, radius = model_scene(raw, predictor)
    assert (dropped, radius) == (1, 1000.0)
    expected = predictor.predict_scene(read_scene(tmp_path / "window.npy"), 20, 0)
    np.testing.assert_allclose(predictor.predict_scene(kept, 20, 0), expected, atol=1e-6, rtol=0)
    np.testing.assert_allclose(predictor.predict_scene(raw, 20, 0), expected, atol=1e-6, rtol=0)  # the API filters too
    # The check can fail: with the far vehicle in, the samples differ.
    unfiltered = predictor.predict(Batch.from_scenes([raw], pred_len=predictor.pred_len), 20, 0)[0]
    assert np.abs(unfiltered - expected).max() > 1e-6
    results = [
        CliRunner().invoke(cli, ["predict", "--model", str(MODEL), "--input", str(tmp_path / f), "--json"])
        for f in ("raw.npy", "window.npy")
    ]
    assert all(r.exit_code == 0 for r in results), [r.output for r in results]
    assert "left out 1 of the scene's vehicles farther than 1000 ft" in results[0].stderr
    np.testing.assert_allclose(*(np.array(json.loads(r.stdout)["samples"]) for r in results), atol=1e-6, rtol=0)


def test_a_trained_runs_radius_filters_whatif_scenes(tmp_path):
    from followme_cli.whatif import _run_radius

    (tmp_path / "run.json").write_text(json.dumps({"protocol": {"neighbour_radius": 50.0}}))
    assert _run_radius(f"stgcnn-plan@{tmp_path}") == 50.0 and _run_radius("route-follow") is None
    recording = straight_recording(frames=10, others=2)
    recording[:, 3, :2] = recording[:, 0, :2] + [30.0, 0.0]  # 30 ft from the ego: kept; the other is 300 ft away
    kept, dropped, radius = model_scene(Scene.from_array(recording), object(), _run_radius(f"x@{tmp_path}"))
    assert (dropped, radius, kept.num_vehicles) == (1, 50.0, 3)
