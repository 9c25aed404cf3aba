"""The CLI is a thin layer over followme_core.api (issue 16, item 6): every command's work is
callable from Python, the CLI imports the core only through the API, and shared options are
declared once."""

import ast
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core import api

ROOT = Path(__file__).resolve().parents[1]
CLI_FILES = sorted((ROOT / "cli").glob("*.py"))
#: What the CLI may import besides the API: the error classes it translates, strict JSON, and the
#: FollowMe downloader behind the FollowMe-only `data download`.
CLI_MAY_IMPORT = {"followme_core", "followme_core.api", "followme_core.errors", "followme_core.paths", "followme_plugins.datasets.followme"}


def imported_modules(path: Path) -> set[str]:
    modules = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            modules.add(node.module)
        elif isinstance(node, ast.Import):
            modules.update(alias.name for alias in node.names)
    return modules


def test_the_cli_reaches_the_core_through_the_api_only():
    for path in CLI_FILES:
        core = {m for m in imported_modules(path) if m.startswith("followme_core") or m.startswith("followme_plugins")}
        assert core <= CLI_MAY_IMPORT, f"{path.name} imports {sorted(core - CLI_MAY_IMPORT)}"
        assert "os.environ" not in path.read_text(), f"{path.name} reads the environment itself"


@pytest.mark.parametrize(
    "option", ["--seed", "--samples", "--horizon", "--json", "--predictor-option", "--dataset", "--data", "--checkpoint", "--model"]
)
def test_shared_options_are_declared_once(option):
    declaring = [p.name for p in CLI_FILES if f'"{option}"' in p.read_text()]
    assert declaring == ["options.py"], f"{option} declared in {declaring}"


def test_evaluate_score_and_save_from_python(tmp_path):
    result = api.evaluate("constant-velocity", "synthetic", horizon="3s", metrics=["ade", "fde"], keep_samples=True)
    assert result.report["n_windows"] == len(result.windows.batch) and 0 < result.report["metrics"]["ade"] < result.report["metrics"]["fde"]
    result.save_samples(tmp_path / "preds.npz")
    scored = api.score(tmp_path / "preds.npz", ["ade"])
    assert scored["metrics"]["ade"] == pytest.approx(result.report["metrics"]["ade"])
    cli_report = json.loads(
        CliRunner()
        .invoke(cli, ["eval", "--predictor", "constant-velocity", "--dataset", "synthetic", "--metrics", "ade,fde", "--json"])
        .stdout
    )
    assert cli_report["metrics"] == result.report["metrics"]


def test_plot_and_analyze_from_python(tmp_path):
    pytest.importorskip("matplotlib", reason="plots need the plot extra")
    dataset = api.open_dataset("synthetic")
    predictors = {"cv": api.create_predictor("constant-velocity"), "kalman": api.create_predictor("kalman", frame_rate=dataset.frame_rate)}
    chosen = api.plot_predictions(predictors, tmp_path / "worst.png", dataset, worst=2, num_samples=4)
    assert len(chosen) == 2 and (tmp_path / "worst.png").exists() and ":" in chosen[0]
    assert api.plot_predictions(predictors, tmp_path / "named.png", dataset, window_ids=chosen, num_samples=4) == chosen
    report = api.analyze_errors(predictors, dataset, num_samples=4)
    assert set(report["errors"]) == {"cv", "kalman"} and report["errors"]["cv"]["all"]["all"]["n_windows"] == len(
        dataset.windows("test", "3s").batch
    )
    api.write_error_analysis(report, tmp_path / "errors.png")
    assert json.loads((tmp_path / "errors.json").read_text()) == json.loads(json.dumps(report["errors"]))


def test_export_from_python_writes_the_card_once(tmp_path, monkeypatch):
    pytest.importorskip("onnx", reason="export needs the train extra")
    from followme_core.runtime import export

    writes = []
    real = export.write_card
    monkeypatch.setattr(export, "write_card", lambda path, card: (writes.append(path), real(path, card)))
    card = api.export_model(
        tmp_path / "kalman-3s.onnx",
        predictor="kalman",
        horizon="3s",
        dataset_options={"name": "synthetic"},
        num_samples=4,
        command="followme export ...",
    )
    assert writes == [tmp_path / "kalman-3s.onnx"]
    on_disk = json.loads((tmp_path / "kalman-3s.json").read_text())
    assert (
        on_disk["test_metrics"]["n_windows"] > 0
        and on_disk["export_command"] == "followme export ..."
        and on_disk == json.loads(json.dumps(card))
    )
    model = api.load_model(tmp_path / "kalman-3s.onnx")
    scene = api.open_dataset("synthetic").windows("test", "3s").batch.scene(0)
    assert model.predict_scene(scene, 3).shape == (3, 30, 2)


def test_train_from_python(tmp_path):
    from followme_core import TrainConfig

    run = api.train("kalman", TrainConfig(tmp_path / "run", "3s", threads=1), "synthetic")
    assert run["predictor"] == "kalman" and run["config"]["threads"] == 1 and (tmp_path / "run" / "run.json").exists()
    assert np.isfinite(run["summary"]["val_nll"])
