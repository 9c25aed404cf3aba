"""The distribution the README names builds as a wheel that installs, with its commands, in a fresh virtual environment."""

import subprocess
import sys
import venv
from pathlib import Path

import pytest

import followme_core

ROOT = Path(__file__).resolve().parents[1]
DISTRIBUTION = "followme-drive"


@pytest.mark.slow
def test_the_wheel_installs_in_a_fresh_environment_with_its_commands(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w", wheels, ROOT], check=True)
    (wheel,) = wheels.glob("*.whl")
    assert wheel.name.startswith(f"{DISTRIBUTION.replace('-', '_')}-{followme_core.__version__}-"), wheel.name
    env = tmp_path / "env"
    venv.create(env, with_pip=True)
    python, bindir = env / "bin" / "python", env / "bin"
    subprocess.run([python, "-m", "pip", "install", "--quiet", wheel], check=True)
    probe = (
        "import importlib.metadata as m, sys, followme_core, followme_core.runtime, followme_plugins, followme_cli; "
        f"assert m.version({DISTRIBUTION!r}) == followme_core.__version__; assert 'torch' not in sys.modules; "
        "print(followme_core.__file__)"
    )
    where = subprocess.run([python, "-c", probe], check=True, capture_output=True, text=True, cwd=tmp_path).stdout
    assert str(env) in where, f"imported {where.strip()}, not the installed wheel"
    for command in ("followme", "followme-drive"):
        shown = subprocess.run([bindir / command, "--version"], check=True, capture_output=True, text=True).stdout
        assert followme_core.__version__ in shown
    # The base install's one-line hint names this distribution, not the unrelated `followme`.
    train = [bindir / "followme", "train", "--predictor", "stgcnn", "--dataset", "synthetic", "--horizon", "3s", "--out", tmp_path / "run"]
    hint = subprocess.run(train, capture_output=True, text=True, cwd=tmp_path)
    assert hint.returncode != 0 and f"pip install '{DISTRIBUTION}[train]'" in hint.stderr, hint.stderr
