"""Inputs that used to change the numbers silently: float16 recordings and scenes, NaN options, a --grid edit twice."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_cli.whatif import parse_grid
from followme_core.data.recordings import load_recording
from followme_core.errors import DataError, FollowMeError, OptionError
from followme_core.runtime import read_scene

from .helpers import straight_recording


def test_float16_recordings_and_scenes_are_refused(tmp_path):
    np.save(tmp_path / "rec.npy", straight_recording().astype(np.float16))
    with pytest.raises(DataError, match=r"rec\.npy: dtype float16 rounds positions"):
        load_recording(tmp_path / "rec.npy")
    np.save(tmp_path / "scene.npy", straight_recording(10).astype(np.float16))
    with pytest.raises(FollowMeError, match=r"scene\.npy: dtype float16 rounds positions"):
        read_scene(tmp_path / "scene.npy")
    np.save(tmp_path / "scene.npy", straight_recording(10) > 0)
    with pytest.raises(FollowMeError, match=r"scene\.npy: bool values"):
        read_scene(tmp_path / "scene.npy")


@pytest.mark.parametrize(
    "args, option",
    [
        (["whatif", "--lane-width", "nan"], "--lane-width"),
        (["whatif", "--min-time-gap", "nan"], "--min-time-gap"),
        (["whatif", "--min-time-gap", "-1"], "--min-time-gap"),
        (["data", "import", "--format", "tracks", ".", "--out", "x", "--frame-rate", "nan"], "--frame-rate"),
    ],
)
def test_nan_options_are_refused_naming_the_option(args, option):
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2 and f"Invalid value for '{option}'" in result.output, result.output


def test_the_same_grid_edit_twice_is_refused():
    with pytest.raises(OptionError, match="shift-lateral is already searched by another --grid"):
        parse_grid(("shift-lateral=-6:6:13", "shift-lateral=0:1:2"))
    assert parse_grid(("shift-lateral=-1:1:3", "speed-scale=1:2:2")) == {"shift_lateral": [-1.0, 0.0, 1.0], "speed_scale": [1.0, 2.0]}


def test_requests_too_large_for_memory_are_refused_within_seconds(tmp_path, monkeypatch):
    import time

    from followme_plugins.datasets.simulator.drive import simulate_drive

    np.save(tmp_path / "rec.npy", simulate_drive(3, duration_s=40.0, lead_speed_mph=30.0, traffic=False).recording())
    runner = CliRunner()
    started = time.perf_counter()
    grid = ["--grid", "shift-lateral=-6:6:1000", "--grid", "speed-scale=0.5:1.5:1000"]
    args = ["whatif", "--predictor", "route-follow", "--recording", str(tmp_path / "rec.npy"), "--frame", "100", "--horizon", "3s"]
    result = runner.invoke(cli, [*args, "--optimise", *grid])
    assert result.exit_code == 1 and time.perf_counter() - started < 10
    assert "--optimise over 1,000,000 candidates with 20 samples each needs about 116.3 GiB" in result.stderr
    assert "over the memory limit of" in result.stderr and "use fewer values per --grid edit" in result.stderr
    monkeypatch.setenv("FOLLOWME_MEMORY_LIMIT", "1G")
    result = runner.invoke(cli, ["eval", "--predictor", "constant-velocity", "--dataset", "synthetic", "--samples", "100000000"])
    assert result.exit_code == 1 and "100,000,000 samples of one window needs about 178.8 GiB" in result.stderr
    result = runner.invoke(
        cli,
        [
            "eval",
            "--predictor",
            "constant-velocity",
            "--dataset",
            "synthetic",
            "--samples",
            "20000",
            "--save-samples",
            str(tmp_path / "s.npz"),
        ],
    )
    assert result.exit_code == 1 and "--save-samples: keeping 20,000 samples of" in result.stderr and "use fewer --samples" in result.stderr
