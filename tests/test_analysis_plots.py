import json
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core.scoring.analysis import along_across, error_breakdown, heading_change_degrees
from followme_core.errors import MissingDependencyError
from followme_core.testing import example_batch
from followme_plugins.datasets.followme import window_metadata

matplotlib = pytest.importorskip("matplotlib", reason="matplotlib is not installed: pip install 'followme-drive[plot]'")


def test_heading_change_is_signed_left_positive():
    angle = np.linspace(0, np.pi / 2, 20)
    left = np.stack([np.sin(angle), 1 - np.cos(angle)], axis=1) * 100
    assert heading_change_degrees(left) == pytest.approx(90, abs=5)
    assert heading_change_degrees(left * [1, -1]) == pytest.approx(-90, abs=5)
    assert heading_change_degrees(np.zeros((5, 2))) == 0.0


def test_longitudinal_and_lateral_components_along_the_true_heading():
    truth = np.array([[[10.0, 0.0], [20.0, 0.0]]])  # heading +x
    error = np.array([[[1.0, 2.0], [-3.0, -4.0]]])
    along, across = along_across(error, truth, np.zeros((1, 2)))
    assert along.tolist() == [[1.0, -3.0]] and across.tolist() == [[2.0, -4.0]]


def test_error_breakdown_groups_and_totals():
    batch = example_batch(num_windows=4)
    samples = np.repeat(batch.future[:, None], 3, axis=1) + 1.0
    labels = np.array(["a", "a", "b", "b"])
    breakdown = error_breakdown(samples, batch, {"g": labels})
    assert breakdown["all"]["all"].n_windows == 4 and breakdown["g"]["a"].n_windows == 2
    assert breakdown["all"]["all"].ade == pytest.approx(np.sqrt(2))


def test_followme_windows_carry_their_conditions_and_manoeuvre_and_the_breakdown_groups_by_them():
    batch = example_batch(num_windows=2, pred_len=12)
    angle = np.linspace(0, np.pi / 2, batch.obs_len + batch.pred_len)
    turn = np.stack([np.sin(angle), 1 - np.cos(angle)], axis=1) * 100  # a left turn of the lead
    straight = np.stack([np.linspace(0, 150, len(angle)), np.zeros(len(angle))], axis=1)
    obs = batch.obs.copy()
    obs[:, :, 1] = np.stack([turn, straight])[:, : batch.obs_len]
    names = ("PID06_NSF_CPS_YES30_LR_2021.daq.csv.npy", "PID07_NSF_CPS_NO40_RL_2021.daq.csv.npy")
    batch = replace(batch, obs=obs, sources=names, lead_future=np.stack([turn, straight])[:, batch.obs_len :])
    labels = window_metadata(batch)
    assert {k: v.tolist() for k, v in labels.items()} == {
        "manoeuvre": ["left turn", "straight"],
        "traffic": ["YES", "NO"],
        "lead speed": ["30 mph", "40 mph"],
    }
    breakdown = error_breakdown(np.repeat(batch.future[:, None], 2, axis=1), replace(batch, metadata=labels))
    assert list(breakdown) == ["all", "manoeuvre", "traffic", "lead speed"] and breakdown["traffic"]["NO"].n_windows == 1


def test_plot_draws_exactly_the_inputs(tmp_path):
    from followme_core.scoring.plotting import plot_windows

    batch = example_batch(num_windows=2)
    samples = {
        "a": np.random.default_rng(0).normal(size=(2, 4, 12, 2)) + batch.future[:, None],
        "b": np.repeat(batch.future[:, None], 4, 1),
    }
    out = tmp_path / "fig.png"
    fig = plot_windows(batch, samples, out)
    assert matplotlib.image.imread(out).shape[2] in (3, 4)
    lines = {line.get_gid(): line for line in fig.axes[1].lines}  # window 0, predictor b
    np.testing.assert_array_equal(lines["truth"].get_xydata(), batch.future[0])
    np.testing.assert_array_equal(lines["observed-0"].get_xydata(), batch.obs[0, :, 0])
    np.testing.assert_array_equal(lines["sample-3"].get_xydata(), samples["b"][0, 3])
    assert sum(gid.startswith("sample-") for gid in lines) == 4


def test_plot_and_analyze_commands_on_synthetic_data(tmp_path):
    out = tmp_path / "plot.png"
    result = CliRunner().invoke(
        cli, ["plot", "--predictor", "kalman", "--predictor", "cv", "--dataset", "synthetic", "--worst", "2", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert out.exists() and len(result.stdout.splitlines()) == 2
    result = CliRunner().invoke(
        cli, ["analyze", "errors", "--predictor", "kalman", "--dataset", "synthetic", "--json", "--out", str(tmp_path / "e.png")]
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)["errors"]["kalman"]
    assert set(report) == {"all", "manoeuvre", "traffic", "lead speed"}
    assert sum(g["n_windows"] for g in report["manoeuvre"].values()) == report["all"]["all"]["n_windows"]
    assert json.loads((tmp_path / "e.json").read_text()) == json.loads(result.stdout)["errors"]


def test_window_selection_errors_are_clear(tmp_path):
    args = ["plot", "--predictor", "kalman", "--dataset", "synthetic", "--out", str(tmp_path / "x.png")]
    assert "exactly one of" in CliRunner().invoke(cli, args).output
    result = CliRunner().invoke(cli, [*args, "--window", "nope:3"])
    assert result.exit_code == 1 and "no such window" in result.stderr


def test_missing_matplotlib_is_a_clear_error(monkeypatch):
    import builtins

    from followme_core.scoring import plotting

    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError("no matplotlib")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    with pytest.raises(MissingDependencyError, match=r"pip install 'followme-drive\[plot\]'"):
        plotting.new_figure((2, 2))


def test_analyze_fusion_on_a_short_synthetic_run(tmp_path):
    pytest.importorskip("torch", reason="the fusion analysis runs the torch model")
    run = tmp_path / "run"
    result = CliRunner().invoke(
        cli, ["train", "--predictor", "stgcnn", "--dataset", "synthetic", "--horizon", "3s", "--epochs", "1", "--out", str(run)]
    )
    assert result.exit_code == 0, result.output
    out = tmp_path / "fusion.png"
    result = CliRunner().invoke(cli, ["analyze", "fusion", "--checkpoint", str(run), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert matplotlib.image.imread(out).size > 0
    assert json.loads(out.with_suffix(".json").read_text()) == summary
    assert summary["count"]["lead"] == summary["n_windows"]
    assert sum(summary["histogram"]["lead"]) == pytest.approx(1.0)
    assert len(summary["mean_norm"]["own"]) == len(summary["seconds"]) == 30
    assert 0 <= summary["mean_weight"]["lead"] <= 1
    assert (run / "train_curves.png").exists()
    ablation = summary["ablation"]
    assert list(ablation) == ["all", "lead only", "others only", "none"]
    evaluated = json.loads(
        CliRunner()
        .invoke(
            cli, ["eval", "--predictor", "stgcnn", "--checkpoint", str(run), "--dataset", "synthetic", "--metrics", "ade,fde", "--json"]
        )
        .stdout
    )
    assert ablation["all"]["ade"] == pytest.approx(evaluated["metrics"]["ade"])


def test_fusion_ablation_without_contributions_is_the_own_embedding_alone():
    pytest.importorskip("torch", reason="the fusion ablation runs the torch model")
    import torch

    from followme_plugins.predictors.stgcnn import NetworkSettings, StgcnnPredictor, network_inputs, window_noise
    from followme_plugins.predictors.stgcnn_variants.ours import DISPLACEMENT_SCALE_FT

    torch.manual_seed(0)
    predictor = StgcnnPredictor()
    network = predictor.build(NetworkSettings("ours", pred_len=12, obs_len=10), "default")
    batch = example_batch(4, pred_len=12)
    inputs, noise = network_inputs(batch), window_noise(batch, 3, network.input_channels, 0)
    with torch.no_grad():
        parts = network.fuse(*inputs, noise)
        own_only = network.predict_steps(*inputs, noise, torch.zeros(batch.mask.shape))[0]
        full = network.predict_steps(*inputs, noise)[0]
        expected = (network.head(parts.own) + parts.features[:, None, None, -1, 0, :2]) * DISPLACEMENT_SCALE_FT
    torch.testing.assert_close(own_only, expected)
    assert not torch.allclose(own_only, full)
    everyone = np.ones(batch.mask.shape, bool)
    np.testing.assert_array_equal(predictor.predict_with_contributors(batch, everyone, 3), predictor.predict(batch, 3))
