"""`followme import-checkpoint`: the FollowMe paper's own checkpoints as followme run folders, and the
shipped stgcnn-published-{3s,5s,8s} reproducing the published row."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from click.testing import CliRunner  # noqa: E402

from followme_cli.main import cli  # noqa: E402
from followme_core.api import create_predictor  # noqa: E402
from followme_plugins.predictors.stgcnn import NetworkSettings  # noqa: E402
from followme_plugins.predictors.stgcnn_import import UPSTREAM_NAMES  # noqa: E402
from followme_plugins.predictors.stgcnn_variants.paper import Network as PaperNetwork  # noqa: E402

from .conftest import SHARED_FOLLOWME  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PUBLISHED = SHARED_FOLLOWME / "published"
#: The paper's table (FollowMe-STGCNN, best-of-20 ADE / FDE in feet).
PUBLISHED_ROW = {"3s": (4.57, 10.01), "5s": (7.67, 16.05), "8s": (37.89, 76.16)}


def paper_network(pred_len: int, seed: int = 0) -> PaperNetwork:
    torch.manual_seed(seed)
    return PaperNetwork(NetworkSettings("paper", pred_len=pred_len))


def upstream_file(tmp_path: Path, network: PaperNetwork, **change: np.ndarray | None) -> Path:
    """``network``'s weights as an upstream .npz; ``change`` replaces (None: drops) tensors by upstream name."""
    ours = network.state_dict()
    arrays = {upstream: ours[name].numpy() for upstream, name in UPSTREAM_NAMES.items()}
    for name, value in change.items():
        if value is None:
            arrays.pop(name)
        else:
            arrays[name] = value
    file = tmp_path / "upstream.npz"
    np.savez(file, **arrays)
    return file


def import_cli(file: Path, out: Path, horizon: str = "3s", source: str = "followme-paper"):
    return CliRunner().invoke(
        cli, ["import-checkpoint", "--from", source, str(file), "--horizon", horizon, "--out", str(out), "--dataset", "synthetic"]
    )


def test_mapping_uses_every_parameter_of_the_paper_network_once():
    ours = paper_network(30).state_dict()
    assert sorted(UPSTREAM_NAMES.values()) == sorted(ours) and len(set(UPSTREAM_NAMES.values())) == len(UPSTREAM_NAMES)


def test_imported_run_predicts_with_the_file_weights(tmp_path):
    network = paper_network(30, seed=3)
    result = import_cli(upstream_file(tmp_path, network), tmp_path / "run")
    assert result.exit_code == 0, result.output
    predictor = create_predictor("stgcnn", tmp_path / "run")
    for name, value in network.state_dict().items():
        assert torch.equal(predictor.network.state_dict()[name], value), name
    assert predictor.recipe == "paper" and predictor.settings == network.settings
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["imported"]["licence"] == "MIT" and run["imported"]["tensors"] == len(UPSTREAM_NAMES)
    assert run["config"]["horizon"] == "3s" and run["imported"]["file_sha256"]


@pytest.mark.parametrize(
    "change, message",
    [
        ({"local.tpcnn.weight": None}, "no tensor 'local.tpcnn.weight' \\(the network's temporal.conv.weight\\)"),
        ({"fusion_attn.extra": np.zeros(3, np.float32)}, "tensor 'fusion_attn.extra' has no place in the network"),
        ({"local.w": np.array([np.nan], np.float32)}, "local.w is not finite floats"),
    ],
)
def test_a_file_that_does_not_map_one_to_one_names_the_first_mismatch(tmp_path, change, message):
    result = import_cli(upstream_file(tmp_path, paper_network(30), **change), tmp_path / "run")
    assert result.exit_code != 0
    assert len(result.output.strip().splitlines()) == 1
    assert re.search(message, result.output), result.output
    assert not (tmp_path / "run").exists()


def test_another_horizons_file_is_refused_naming_the_tensor(tmp_path):
    result = import_cli(upstream_file(tmp_path, paper_network(80)), tmp_path / "run", horizon="3s")
    assert result.exit_code != 0
    assert "local.tpcnn.weight has shape (80, 10, 3), the 30-frame network's temporal.conv.weight (30, 10, 3)" in result.output


def test_pickled_truncated_and_missing_files_are_one_line_errors(tmp_path):
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, **{"local.w": np.array([object()], dtype=object)})
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(upstream_file(tmp_path, paper_network(30)).read_bytes()[:200])
    text = tmp_path / "text.npz"
    text.write_text("not an archive\n")
    for file, message in (
        (pickled, "holds Python objects (dtype object)"),
        (truncated, "truncated or corrupt .npz archive"),
        (text, "a text file, not a NumPy .npz archive"),
        (tmp_path / "none.npz", "no such file"),
    ):
        result = import_cli(file, tmp_path / "run")
        assert result.exit_code != 0 and message in result.output and len(result.output.strip().splitlines()) == 1, result.output


def test_an_unknown_source_lists_the_known_ones(tmp_path):
    result = import_cli(tmp_path / "x.npz", tmp_path / "run", source="tensorflow")
    assert result.exit_code != 0 and "available: followme-paper" in result.output


@pytest.mark.parametrize("horizon", PUBLISHED_ROW)
def test_shipped_published_model_is_the_upstream_file(tmp_path, horizon):
    file = PUBLISHED / f"FMSTGCNN_{horizon[0]}0.npz"
    if not file.is_file():
        pytest.skip(f"the paper's converted checkpoints are not at {PUBLISHED}")
    shipped = ROOT / "models_onnx" / "checkpoints" / f"stgcnn-published-{horizon}"
    card = json.loads((shipped / "model_card.json").read_text())
    assert card["imported"]["file_sha256"] == json.loads((shipped / "run.json").read_text())["imported"]["file_sha256"]
    assert import_cli(file, tmp_path / "run", horizon).exit_code == 0
    imported = create_predictor("stgcnn", tmp_path / "run").network.state_dict()
    for name, value in create_predictor("stgcnn", shipped).network.state_dict().items():
        assert torch.equal(imported[name], value), name


@pytest.mark.slow
@pytest.mark.real_data
@pytest.mark.parametrize("horizon", PUBLISHED_ROW)
def test_shipped_published_model_reproduces_the_published_row(real_data, horizon):
    """Best-of-20 ADE and FDE of the authors' own weights within 0.5% of their table."""
    from followme_core.api import create_metrics, open_dataset
    from followme_core.scoring.evaluation import evaluate

    windows = open_dataset("followme", data_dir=real_data).windows("test", horizon).batch
    predictor = create_predictor("stgcnn", ROOT / "models_onnx" / "checkpoints" / f"stgcnn-published-{horizon}")
    metrics = evaluate(predictor, windows, create_metrics(["ade", "fde"]), num_samples=20, seed=0).metrics
    assert metrics["ade"] == pytest.approx(PUBLISHED_ROW[horizon][0], rel=5e-3)
    assert metrics["fde"] == pytest.approx(PUBLISHED_ROW[horizon][1], rel=5e-3)


def test_importing_onto_a_trained_run_is_refused_and_leaves_it_as_it_was(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    for name, text in (("train_state.pt", "state"), ("train_log.jsonl", "{}\n"), ("run.json", "{}")):
        (run / name).write_text(text)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    result = import_cli(upstream_file(tmp_path, paper_network(30)), run)
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert "already holds a run (run.json, train_state.pt); choose another --out" in result.stderr
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before
