import json

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli

PAPER_COUNTS = {"3s": 3367, "5s": 3351, "8s": 3327}


def run(*args):
    result = CliRunner().invoke(cli, list(args))
    return result


def test_plugins_json_lists_every_kind_with_its_distribution():
    result = run("plugins", "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert {e["name"] for e in report["kinds"]["predictor"]} >= {"kalman", "constant-velocity"}
    assert all(e["distribution"] == "followme-drive" for e in report["kinds"]["metric"])
    assert report["failed"] == []


def test_unknown_predictor_is_a_one_line_error():
    result = run("eval", "--predictor", "nope", "--dataset", "synthetic")
    assert result.exit_code == 1
    (line,) = result.stderr.strip().splitlines()[-1:]
    assert line.startswith("Error: unknown predictor 'nope'; available: constant-velocity, ") and "kalman" in line


def test_missing_data_is_a_one_line_error(tmp_path):
    result = run("eval", "--predictor", "kalman", "--data", str(tmp_path))
    assert result.exit_code == 1
    assert "followme data download" in result.stderr and "Traceback" not in result.output


@pytest.mark.real_data
@pytest.mark.parametrize("predictor", ["kalman", "constant-velocity"])
@pytest.mark.parametrize("horizon", ["3s", "5s", "8s"])
def test_eval_json_on_the_real_test_split(real_data, predictor, horizon):
    result = run("eval", "--predictor", predictor, "--horizon", horizon, "--data", str(real_data), "--json", "--metrics", "ade,fde")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["n_windows"] == PAPER_COUNTS[horizon]
    assert report["seed"] == 0 and report["protocol"]["pred_len"] == int(horizon[0]) * 10
    assert 0 < report["metrics"]["ade"] < report["metrics"]["fde"]


@pytest.mark.real_data
def test_train_then_eval_kalman_checkpoint(real_data, tmp_path):
    out = tmp_path / "run"
    result = run("train", "--predictor", "kalman", "--horizon", "3s", "--data", str(real_data), "--out", str(out), "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)["summary"]
    assert summary["grid_points"] > 1 and summary["val_nll"] > 0
    assert json.loads((out / "run.json").read_text())["predictor"] == "kalman"
    samples = tmp_path / "samples.npz"
    result = run(
        "eval",
        "--predictor",
        "kalman",
        "--checkpoint",
        str(out),
        "--data",
        str(real_data),
        "--json",
        "--metrics",
        "ade",
        "--save-samples",
        str(samples),
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["predictor"]["accel_psd"] == summary["accel_psd"]
    with np.load(samples, allow_pickle=False) as saved:
        assert saved["samples"].shape == (3367, 20, 30, 2) and saved["gt"].shape == (3367, 30, 2)
        assert saved["obs"].shape[:2] == (3367, 10)


def test_checkpoint_for_an_untrainable_predictor_is_refused(tmp_path):
    result = run("eval", "--predictor", "constant-velocity", "--checkpoint", str(tmp_path), "--dataset", "synthetic")
    assert result.exit_code == 1 and "not trainable" in result.stderr


def test_unknown_horizon_is_refused(real_data):
    result = run("eval", "--predictor", "kalman", "--horizon", "4s", "--data", str(real_data))
    assert result.exit_code == 1 and "horizon: '4s' is not one of 3s, 5s, 8s" in result.stderr


@pytest.mark.real_data
def test_data_info_reports_files_minutes_and_filtered_windows(real_data):
    result = run("data", "info", "--data", str(real_data), "--json")
    assert result.exit_code == 0, result.output
    splits = json.loads(result.stdout)["splits"]
    assert [splits[s]["files"] for s in ("train", "val", "test")] == [26, 9, 15]
    test_3s = splits["test"]["windows"]["3s"]
    assert test_3s == {"candidates": 4686, "removed": {"intersections": 1319}, "kept": 3367, "skipped_files": {}}


def test_train_prints_calibrations_without_their_grids():
    from followme_cli.train import without_tried

    summary = {"spread": 1.5, "tried": [{"spread": 1.0}], "across_path": {"route_snap": 0.9, "tried": [{}]}}
    assert without_tried(summary) == {"spread": 1.5, "across_path": {"route_snap": 0.9}}
    assert without_tried(20) == 20
