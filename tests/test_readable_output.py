"""Output a person reads: eval's table (ADE beside FDE, failures only where not zero), train's summary
as lines, predict's JSON one sample a line, and an unfinished run named as such."""

import json

import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_cli.options import echo_json, metric_rows, summary_lines
from followme_core.errors import CheckpointError


def test_metric_rows_put_fde_beside_ade_and_leave_out_zero_failures():
    metrics = {
        "amd": {"value": 1.5, "fit_success": 1.0, "failed_degenerate_samples": 0.0, "not_converged": 0.25, "mean_components": 1.2},
        "fde": 4.0,
        "cross-track-error": 0.5,
        "ade": 2.0,
    }
    rows = metric_rows(metrics, {"ade": "ft", "fde": "ft", "amd": "", "cross-track-error": "ft"})
    assert [row[0] for row in rows] == ["ade", "fde", "amd", "cross-track-error"]
    assert rows[2] == ["amd", 1.5, "", "not_converged 0.250, mean_components 1.200"]


def test_a_metric_with_failures_shows_them():
    (row,) = metric_rows({"amd": {"value": float("nan"), "fit_success": 0.0, "failed_degenerate_samples": 1.0}}, {"amd": ""})
    assert row[3] == "fit_success 0.000, failed_degenerate_samples 1.000"


def test_eval_prints_no_zero_failure_fraction(tmp_path, monkeypatch):
    monkeypatch.setenv("FOLLOWME_CACHE", str(tmp_path))
    result = CliRunner().invoke(
        cli, ["eval", "--predictor", "kalman", "--dataset", "synthetic", "--horizon", "3s", "--metrics", "ade,fde,amd,amv"]
    )
    assert result.exit_code == 0, result.output
    table = result.stdout.splitlines()[1:]
    assert [line.split()[0] for line in table[2:]] == ["ade", "fde", "amd", "amv"]
    assert "failed_" not in result.stdout and "fit_success" not in result.stdout


def test_the_train_summary_is_lines_not_a_dict():
    lines = summary_lines({"epochs": 3, "best": {"epoch": 2, "val": {"ade": 0.51234}}, "tried": [1.0, 1.5]})
    assert lines == ["epochs: 3", "best:", "  epoch: 2", "  val:", "    ade: 0.512", "tried: 1.000, 1.500"]


def test_predict_json_is_one_sample_a_line_and_strict(capsys):
    samples = [[[1.0, 2.0], [3.0, float("nan")]], [[5.0, 6.0], [7.0, 8.0]]]
    echo_json({"model": "m.onnx", "seed": 0, "samples": samples}, one_line=("samples",))
    text = capsys.readouterr().out
    assert json.loads(text)["samples"] == [[[1.0, 2.0], [3.0, None]], [[5.0, 6.0], [7.0, 8.0]]]
    assert len(text.splitlines()) == 2 + 2 + 1 + 2 + 1  # braces, model and seed, `"samples": [`, a line per sample, `]`


def test_an_unfinished_run_says_how_far_it_got(tmp_path):
    pytest.importorskip("torch", reason="checkpoints need the train extra (torch)")
    from followme_core.train.loop import CONFIG_FILE, LOG_FILE, STATE_FILE, load_network

    (tmp_path / STATE_FILE).write_bytes(b"PK\x03\x04")
    (tmp_path / LOG_FILE).write_text('{"epoch": 0}\n{"epoch": 1}\n')
    (tmp_path / CONFIG_FILE).write_text(json.dumps({"loop": {"epochs": 120}}))
    with pytest.raises(CheckpointError, match=r"unfinished \(2 of 120 epochs\): finish it with the same `followme train` and --resume"):
        load_network(tmp_path, "stgcnn", "followme-stgcnn/1")
