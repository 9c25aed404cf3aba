"""The example third-party package, installed with pip, used through the CLI (CI installs it)."""

import importlib.util
import json

import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core.plugin_system.manager import FollowMePlugins, set_plugin_manager

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("followme_example") is None,
    reason="the example plugin is not installed: pip install ./examples/followme-plugin-example",
)


@pytest.fixture
def with_example(monkeypatch):
    monkeypatch.setenv("FOLLOWME_LOAD_PLUGINS", "ctrv")
    manager = FollowMePlugins()
    set_plugin_manager(manager)
    return manager


def test_plugins_lists_the_example_with_its_distribution(with_example):
    result = CliRunner().invoke(cli, ["plugins", "--json"])
    report = json.loads(result.stdout)
    (plugin,) = [p for p in report["plugins"] if p["name"] == "ctrv"]
    assert plugin["distribution"] == "followme-plugin-example" and plugin["version"] == "0.1.0"
    assert plugin["hooks"] == ["register_commands", "register_datasets", "register_metrics", "register_predictors"]
    assert "ctrv" in [e["name"] for e in report["kinds"]["predictor"]]
    assert "gap-error" in [e["name"] for e in report["kinds"]["metric"]]
    assert "csv-tracks" in [e["name"] for e in report["kinds"]["dataset"]]


def test_eval_with_the_example_predictor_and_metric(with_example, tmp_path):
    samples = tmp_path / "ctrv.npz"
    result = CliRunner().invoke(
        cli,
        ["eval", "--predictor", "ctrv", "--dataset", "synthetic", "--metrics", "ade,miss-rate", "--json", "--save-samples", str(samples)],
    )
    assert result.exit_code == 0, result.output
    metrics = json.loads(result.stdout)["metrics"]
    assert metrics["ade"] > 0 and 0 <= metrics["miss-rate"] <= 1
    curve = CliRunner().invoke(cli, ["miss-curve", str(samples), "--thresholds", "1,1000"])
    assert curve.exit_code == 0, curve.output
    rates = [float(line.split()[-1]) for line in curve.stdout.splitlines()]
    assert rates[0] >= rates[1] == 0.0


def test_example_metric_scores_saved_samples(with_example, tmp_path):
    samples = tmp_path / "ctrv.npz"
    CliRunner().invoke(cli, ["eval", "--predictor", "ctrv", "--dataset", "synthetic", "--metrics", "ade", "--save-samples", str(samples)])
    result = CliRunner().invoke(cli, ["score", str(samples), "--metrics", "gap-error", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["metrics"]["gap-error"] > 0


def test_disabled_example_is_gone(monkeypatch):
    monkeypatch.setenv("FOLLOWME_DISABLE_PLUGINS", "ctrv")
    assert "ctrv" not in FollowMePlugins().names("predictor")
