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
