"""Every command of the README and of docs/getting-started.md runs as written, block by block, in a
fresh folder beside the shipped models (training shortened to one epoch), the recordings where
`followme data download` puts them: a page that shows a command a user cannot run fails here."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = ("README.md", "docs/getting-started.md", "docs/whatif.md")
#: Lines a test cannot run as written, and why: they are left out of the run, never rewritten.
NOT_RUN = {
    "followme data download": "downloads from the network; the test reads the recordings already present",
    'pip install -e ".[dev]"': "the environment the tests run in",
    'python -m pytest -m "not slow"': "the test suite itself",
}


def blocks(page: str) -> list[tuple[str, str]]:
    """The page's ```bash and ```python blocks, in page order, as (language, text)."""
    return re.findall(r"^```(bash|python)\n(.*?)^```", (ROOT / page).read_text(), flags=re.S | re.M)


def bash_blocks(page: str) -> list[str]:
    return [text for language, text in blocks(page) if language == "bash"]


def runnable(block: str) -> str:
    """``block`` as a bash script: each `followme train` for one epoch, the NOT_RUN lines left out."""
    lines = []
    for line in block.splitlines():
        if any(line.startswith(skipped) for skipped in NOT_RUN):
            continue
        if line.startswith("followme train ") and "--epochs" not in line:
            line = f"{line.split('  #')[0].rstrip()} --epochs 1"
        lines.append(line)
    return "\n".join(lines)


def test_every_page_has_its_commands():
    assert all(bash_blocks(page) for page in PAGES)


def test_a_train_command_is_shortened_and_a_comment_dropped():
    assert runnable("followme train --predictor stgcnn --out runs/x   # IMLE\nfollowme data download") == (
        "followme train --predictor stgcnn --out runs/x --epochs 1"
    )


@pytest.mark.slow
@pytest.mark.real_data
@pytest.mark.parametrize("page", PAGES)
def test_the_commands_run_as_written(page, real_data, tmp_path):
    """The page's shell and Python blocks in order in one folder, as a reader goes down the page."""
    (tmp_path / "models_onnx").symlink_to(ROOT / "models_onnx")
    user_data = tmp_path / "home" / ".local" / "share" / "followme"
    user_data.mkdir(parents=True)
    (user_data / "followme").symlink_to(real_data)  # the user data folder, as after `followme data download`
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
        "HOME": str(tmp_path / "home"),
        "XDG_DATA_HOME": str(tmp_path / "home" / ".local" / "share"),
        "FOLLOWME_CACHE": str(tmp_path / "cache"),
        "MPLBACKEND": "Agg",
        "OMP_NUM_THREADS": "1",
    }
    env.pop("FOLLOWME_DATA", None)  # the data where a user's is, not where this machine's tests point
    for number, (language, block) in enumerate(blocks(page), 1):
        script = runnable(block) if language == "bash" else block
        command = ["bash", "-euo", "pipefail", "-c", script] if language == "bash" else [sys.executable, "-c", script]
        result = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True)
        assert result.returncode == 0, f"{page} block {number} failed:\n{script}\n--- stderr ---\n{result.stderr[-3000:]}"
