"""What a new user runs into (issue 15): missing extras, unwritable outputs, strict JSON, edited
cards, scenes without a lead, misleading file errors, training threads.

Runs in the base install too (`.ci/run`: numpy, pluggy, click, onnxruntime; no torch), where the
missing-extra messages are real; with the extras installed they are checked in a subprocess
that hides torch and onnx.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core.errors import CheckpointError, ValueCheckError
from followme_core.runtime import OnnxPredictor

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models_onnx"
CHECKPOINTS = MODELS / "checkpoints"
SYNTHETIC = ("--dataset", "synthetic")


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def last_line(result) -> str:
    return result.stderr.strip().splitlines()[-1]


def strict_loads(text: str):
    """json.loads that refuses NaN and Infinity, as JavaScript's JSON.parse does."""

    def refuse(constant):
        raise ValueError(f"not strict JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


# 1. A command that needs an extra says which, in one line.

HIDE_EXTRAS = """
import sys
for name in ("torch", "onnx"):
    sys.modules[name] = None  # as if not installed: importing it raises ModuleNotFoundError
from followme_cli.main import cli
cli(sys.argv[1:], prog_name="followme")
"""


def run_without_extras(*args, cwd):
    return subprocess.run([sys.executable, "-c", HIDE_EXTRAS, *map(str, args)], capture_output=True, text=True, cwd=cwd)


@pytest.mark.parametrize(
    "args, command, extra",
    [
        (("train", "--predictor", "stgcnn", "--epochs", "1", *SYNTHETIC), "train", "train"),
        (("train", "--predictor", "social-stgcnn", "--epochs", "1", *SYNTHETIC), "train", "train"),
        (("eval", "--predictor", "stgcnn", "--checkpoint", CHECKPOINTS / "stgcnn-default-3s", *SYNTHETIC), "eval", "train"),
        (("export", "--predictor", "kalman", "--horizon", "3s", "--out", "k.onnx", *SYNTHETIC), "export", "train"),
    ],
    ids=["train-stgcnn", "train-social-stgcnn", "eval-stgcnn", "export"],
)
def test_commands_that_need_an_extra_say_which_in_one_line(tmp_path, args, command, extra):
    proc = run_without_extras(*args, cwd=tmp_path)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    module = "torch" if command != "export" else "onnx"
    assert f"`followme {command}` needs " in line and f"pip install 'followme-drive[{extra}]'" in line, line
    assert module in line or "torch" in line


# 2. Unwritable outputs: checked before the work, and what was computed still reaches stdout.


@pytest.fixture
def blocked(tmp_path):
    """A path under a regular file: no one, root included, can create it."""
    (tmp_path / "file").write_text("")
    return tmp_path / "file" / "sub"


@pytest.mark.parametrize(
    "args, option",
    [
        (("train", "--predictor", "kalman", *SYNTHETIC, "--out", "{blocked}/run"), "--out"),
        (("eval", "--predictor", "constant-velocity", *SYNTHETIC, "--save-samples", "{blocked}/s.npz"), "--save-samples"),
        (("analyze", "errors", "--predictor", "constant-velocity", *SYNTHETIC, "--out", "{blocked}/e.png"), "--out"),
        (("export", "--predictor", "kalman", "--horizon", "3s", *SYNTHETIC, "--out", "{blocked}/k.onnx"), "--out"),
        (("plot", "--predictor", "constant-velocity", *SYNTHETIC, "--random", "1", "--out", "{blocked}/p.png"), "--out"),
    ],
    ids=["train", "eval", "analyze", "export", "plot"],
)
def test_an_unwritable_output_is_refused_before_the_work(blocked, args, option):
    result = run(*[a.format(blocked=blocked) for a in args])
    assert result.exit_code == 1 and result.exception is None or isinstance(result.exception, SystemExit), result.output
    assert last_line(result).startswith(f"Error: {option} {blocked}") and "cannot write there" in last_line(result)
    assert result.stdout == "" and "followme: loading" not in result.stderr


def test_eval_prints_its_scores_when_writing_the_samples_fails(monkeypatch, blocked):
    from followme_core import api

    monkeypatch.setattr(api, "check_writable", lambda path, option: Path(path))  # the disk fills up later
    result = run("eval", "--predictor", "constant-velocity", *SYNTHETIC, "--metrics", "ade", "--json", "--save-samples", blocked / "s.npz")
    assert result.exit_code == 1
    assert strict_loads(result.stdout)["metrics"]["ade"] > 0
    assert last_line(result).startswith(f"Error: {blocked / 's.npz'}: cannot write")


# 3. Every --json output is strict JSON.


def test_every_json_output_is_strict_json(tmp_path):
    samples_file = tmp_path / "preds.npz"
    commands = [
        ("plugins", "--json"),
        ("data", "info", *SYNTHETIC, "--json"),
        ("eval", "--predictor", "constant-velocity", *SYNTHETIC, "--json", "--save-samples", samples_file),
        ("score", samples_file, "--json"),
        ("train", "--predictor", "kalman", *SYNTHETIC, "--out", tmp_path / "run", "--json"),
        ("analyze", "errors", "--predictor", "constant-velocity", *SYNTHETIC, "--json"),
        ("predict", "--model", MODELS / "kalman-3s.onnx", "--input", scene_file(tmp_path), "--samples", "2", "--json"),
    ]
    for args in commands:
        result = run(*args)
        assert result.exit_code == 0, (args, result.output)
        report = strict_loads(result.stdout)
        if args[0] == "eval":
            assert report["metrics"]["kde-nll"]["value"] is None and report["metrics"]["amd"]["value"] is None


def test_echo_json_writes_null_for_every_non_finite_number(capsys):
    from followme_cli.options import echo_json

    echo_json({"a": float("nan"), "b": [np.float32("inf"), 1.5], "c": {"d": -float("inf")}, "e": np.int64(3)})
    assert strict_loads(capsys.readouterr().out) == {"a": None, "b": [None, 1.5], "c": {"d": None}, "e": 3}


# 5. A model conditioned on the lead refuses a scene without one, eager and exported alike.


def scene_file(tmp_path, vehicles=2):
    scene = np.zeros((10, vehicles, 5))
    scene[:, :, 0] = np.arange(10)[:, None] * 3.0 + np.arange(vehicles) * 60.0
    scene[:, 0, 2] = 1
    if vehicles > 1:
        scene[:, 1, 3] = 1
    path = tmp_path / f"scene-{vehicles}.npy"
    np.save(path, scene)
    return path


def test_an_ego_only_scene_is_refused_by_the_onnx_stgcnn_in_one_line(tmp_path):
    result = run("predict", "--model", MODELS / "stgcnn-default-3s.onnx", "--input", scene_file(tmp_path, vehicles=1))
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert "stgcnn-default-3s.onnx needs the lead vehicle (class 1) in row 1" in last_line(result)
    assert run("predict", "--model", MODELS / "stgcnn-default-3s.onnx", "--input", scene_file(tmp_path)).exit_code == 0
    for model in ("kalman-3s.onnx", "social-stgcnn-3s.onnx"):  # models that need no lead still predict
        assert run("predict", "--model", MODELS / model, "--input", scene_file(tmp_path, vehicles=1)).exit_code == 0


def test_the_eager_stgcnn_refuses_it_with_the_same_message():
    pytest.importorskip("torch", reason="the eager predictor needs the train extra")
    from followme_core.api import create_predictor
    from followme_core.scene import Batch, Scene

    scene = Scene.from_array(np.load(scene_file(Path(pytest.importorskip("tempfile").mkdtemp()), vehicles=1)))
    predictor = create_predictor("stgcnn", CHECKPOINTS / "stgcnn-default-3s")
    with pytest.raises(ValueCheckError, match=r"stgcnn needs the lead vehicle \(class 1\) in row 1 of every window"):
        predictor.predict(Batch.from_scenes([scene], pred_len=30), 2)


# 6. An edited card is refused when the model loads.


def test_a_card_whose_horizon_disagrees_with_its_frames_is_refused(tmp_path):
    model = tmp_path / "m.onnx"
    shutil.copy(MODELS / "stgcnn-default-3s.onnx", model)
    card = json.loads((MODELS / "stgcnn-default-3s.json").read_text())
    card["horizon"] = "5s"
    model.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(CheckpointError, match=r"horizon 5s at 10 Hz is 50 frames, but the model predicts pred_len 30"):
        OnnxPredictor(model)
    result = run("predict", "--model", model, "--input", scene_file(tmp_path), "--horizon", "5s")
    assert result.exit_code == 1 and "horizon 5s at 10 Hz is 50 frames" in last_line(result)


# 7. File errors say what the file is and what was expected.


def test_a_text_file_named_npy_is_reported_as_text(tmp_path):
    scene = tmp_path / "scene.npy"
    scene.write_text("x,y\n1,2\n")
    result = run("predict", "--model", MODELS / "kalman-3s.onnx", "--input", scene)
    assert result.exit_code == 1
    assert f"{scene}: a text file, not a NumPy .npy array" in last_line(result) and "pickle" not in last_line(result)


def test_a_garbage_checkpoint_is_named_and_torchs_unsafe_advice_never_shown(tmp_path):
    pytest.importorskip("torch", reason="checkpoints need the train extra")
    import torch

    run_dir = tmp_path / "run"
    shutil.copytree(CHECKPOINTS / "stgcnn-default-3s", run_dir)
    (run_dir / "stgcnn.pt").write_bytes(b"\x80\x04garbage" * 10)
    result = run("eval", "--predictor", "stgcnn", "--checkpoint", run_dir, *SYNTHETIC)
    assert result.exit_code == 1
    assert "stgcnn.pt: not a PyTorch checkpoint; expected the zip archive torch.save writes" in last_line(result)

    torch.save({"record": Path("a/python/object")}, run_dir / "stgcnn.pt")  # refused by weights-only loading
    result = run("eval", "--predictor", "stgcnn", "--checkpoint", run_dir, *SYNTHETIC)
    assert result.exit_code == 1 and "not a followme state dict" in last_line(result)
    assert "weights_only" not in result.output


# 8. Training threads: an option, recorded in the run.


def test_train_records_its_thread_count(tmp_path):
    result = run("train", "--predictor", "kalman", *SYNTHETIC, "--out", tmp_path / "run", "--threads", "1", "--json")
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "run" / "run.json").read_text())["config"]["threads"] == 1


def test_the_default_thread_count_leaves_cores_free():
    from followme_core.api import default_threads

    assert default_threads() >= 1 and default_threads(workers=64) == 1


# 10. Getting started shows how to make every file its commands read.


def readme_block(after: str) -> str:
    text = (ROOT / "docs" / "getting-started.md").read_text()
    start = text.index("```bash\n", text.index(after)) + len("```bash\n")
    return text[start : text.index("```", start)]


def test_every_file_the_readme_commands_read_is_written_by_an_earlier_one():
    block = readme_block("More commands")
    for name, writer in (("preds.npz", "--save-samples preds.npz"), ("scene.npy", 'np.save("scene.npy"')):
        assert writer in block and block.index(writer) < block.index(f" {name}", block.index(writer) + len(writer)), name


@pytest.mark.real_data
def test_the_readmes_scene_command_makes_a_scene_predict_reads(real_data, tmp_path, monkeypatch):
    block = readme_block("More commands")
    command = block[block.index("python -c '") + len("python -c '") : block.index("'\nfollowme score")]
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("FOLLOWME_DATA", str(real_data))
    subprocess.run([sys.executable, "-c", command], check=True, env=dict(os.environ))
    result = run("predict", "--model", MODELS / "kalman-3s.onnx", "--input", tmp_path / "scene.npy", "--samples", "2", "--json")
    assert result.exit_code == 0, result.output
    assert np.array(strict_loads(result.stdout)["samples"]).shape == (2, 30, 2)
