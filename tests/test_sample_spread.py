"""Sample spread: widening about the samples' mean, choosing the factor on validation, storing it
with the model, carrying it into ONNX, and `followme calibrate`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core import OptionError
from followme_core.sample_spread import choose_spread, widen


def test_widen_scales_each_sample_away_from_the_mean_and_keeps_the_mean():
    samples = np.random.default_rng(0).normal(size=(3, 5, 4, 2))
    widened = widen(samples, 2.0)
    centre = samples.mean(axis=1, keepdims=True)
    np.testing.assert_allclose(widened.mean(axis=1, keepdims=True), centre)
    np.testing.assert_allclose(widened - centre, 2.0 * (samples - centre))
    assert widen(samples, 1.0) is samples


def test_widening_displacements_widens_the_positions_they_sum_to():
    steps = np.random.default_rng(1).normal(size=(2, 6, 5, 2))
    np.testing.assert_allclose(np.cumsum(widen(steps, 1.7), axis=2), widen(np.cumsum(steps, axis=2), 1.7), atol=1e-12)


def test_widen_gives_the_same_on_torch_tensors():
    torch = pytest.importorskip("torch")
    samples = np.random.default_rng(2).normal(size=(2, 4, 3, 2))
    np.testing.assert_allclose(widen(torch.from_numpy(samples), 1.5).numpy(), widen(samples, 1.5))


def test_choose_spread_finds_the_factor_that_reaches_the_truth():
    # Two samples 1 ft either side of the mean, the truth 2 ft out: widening by 2 puts one on it.
    samples = np.zeros((1, 2, 3, 2))
    samples[0, 0, :, 0], samples[0, 1, :, 0] = 1.0, -1.0
    truth = np.zeros((1, 3, 2))
    truth[0, :, 0] = 2.0
    choice = choose_spread(samples, truth, grid=[1.0, 1.5, 2.0, 2.5])
    assert choice.spread == 2.0
    assert [row["spread"] for row in choice.tried] == [1.0, 1.5, 2.0, 2.5]
    assert choice.tried[2]["ade"] == pytest.approx(0.0) and choice.tried[0]["ade"] == pytest.approx(1.0)


def test_ties_go_to_the_factor_nearest_one():
    samples = np.zeros((1, 2, 1, 2))
    truth = np.zeros((1, 1, 2))
    assert choose_spread(samples, truth, grid=[3.0, 1.0, 2.0]).spread == 1.0


@pytest.mark.parametrize(
    ("grid", "samples", "message"),
    [([], 2, "grid of factors to try is empty"), ([0.0], 2, "finite number above 0"), ([1.0], 1, "at least 2 samples")],
)
def test_bad_input_is_refused_in_one_line(grid, samples, message):
    with pytest.raises(OptionError, match=message):
        choose_spread(np.zeros((1, samples, 2, 2)), np.zeros((1, 2, 2)), grid)


@pytest.fixture
def trained_run(calibrated_stgcnn_run):
    return calibrated_stgcnn_run


def test_the_default_recipe_calibrates_after_training_and_the_checkpoint_keeps_it(trained_run):
    from followme_plugins.predictors.stgcnn import StgcnnPredictor

    out, report = trained_run
    chosen = report.summary["sample_spread"]
    assert chosen["spread"] == min(chosen["tried"], key=lambda row: row["ade"])["spread"]
    loaded = StgcnnPredictor.load(out)
    assert loaded.sample_spread == chosen["spread"]
    assert json.loads((out / "stgcnn.json").read_text()).get("sample_spread", 1.0) == chosen["spread"]


def test_the_spread_widens_the_loaded_models_samples(trained_run):
    from followme_core.api import open_dataset
    from followme_plugins.predictors.stgcnn import StgcnnPredictor

    out, _ = trained_run
    windows = open_dataset("synthetic").windows("val", "3s").batch[:8]
    model = StgcnnPredictor.load(out)
    model.sample_spread = 1.0
    plain = model.predict(windows, 6, seed=4)
    model.sample_spread = 1.8
    np.testing.assert_allclose(model.predict(windows, 6, seed=4), widen(plain, 1.8), atol=1e-4)
    with pytest.raises(OptionError, match="finite number above 0"):
        model.sample_spread = float("nan")


def test_onnx_export_carries_the_spread(trained_run, tmp_path):
    pytest.importorskip("onnx", reason="export needs the train extra: pip install -e '.[train]'")
    from followme_core.api import open_dataset
    from followme_core.runtime import OnnxPredictor
    from followme_core.runtime.export import export_onnx
    from followme_plugins.predictors.stgcnn import StgcnnPredictor

    out, _ = trained_run
    windows = open_dataset("synthetic").windows("test", "3s").batch[:8]
    model = StgcnnPredictor.load(out)
    model.sample_spread = 2.5
    export_onnx(model, tmp_path / "m.onnx", "3s", windows.obs_len, windows.pred_len, 10.0)
    np.testing.assert_allclose(
        OnnxPredictor(tmp_path / "m.onnx").predict(windows, 20, seed=1), model.predict(windows, 20, seed=1), atol=1e-4
    )


def test_calibrate_command_dry_run_json_and_store(trained_run, tmp_path):
    import shutil

    out, _ = trained_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    base = ["calibrate", "--predictor", "stgcnn", "--checkpoint", str(run), "--dataset", "synthetic", "--horizon", "3s"]
    dry = CliRunner().invoke(cli, [*base, "--grid", "1,2", "--dry-run", "--json"])
    assert dry.exit_code == 0, dry.output
    record = json.loads(dry.stdout)
    assert record["split"] == "val" and [row["spread"] for row in record["tried"]] == [1.0, 2.0]
    assert not (run / "calibration.json").exists()
    stored = CliRunner().invoke(cli, [*base, "--grid", "1,2"])
    assert stored.exit_code == 0, stored.output
    assert json.loads((run / "calibration.json").read_text())["spread"] == record["spread"]
    assert f"sample spread: {record['spread']}" in stored.stdout


@pytest.mark.parametrize(
    ("extra", "message"),
    [(["--grid", "1,x"], "not a comma-separated list of numbers"), (["--grid", "1,-2"], "finite number above 0")],
)
def test_calibrate_command_refuses_bad_grids(trained_run, extra, message):
    out, _ = trained_run
    result = CliRunner().invoke(cli, ["calibrate", "--predictor", "stgcnn", "--checkpoint", str(out), "--dataset", "synthetic", *extra])
    assert result.exit_code != 0 and message in result.output


def test_calibrate_refuses_a_predictor_without_a_spread(tmp_path):
    pytest.importorskip("torch")
    from followme_core.api import open_dataset, train_predictor
    from followme_core import TrainConfig

    train_predictor("kalman", open_dataset("synthetic"), TrainConfig(out_dir=tmp_path, horizon="3s", seed=0))
    result = CliRunner().invoke(cli, ["calibrate", "--predictor", "kalman", "--checkpoint", str(tmp_path), "--dataset", "synthetic"])
    assert result.exit_code != 0 and "has no sample spread" in result.output
