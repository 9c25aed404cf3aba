"""``--predictor-option [NAME:]KEY=VALUE`` on every command that builds a predictor, validated
against the predictor's factory, and the data's frame rate and length unit given to factories
that ask for them (issue 19, item 4)."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core import OptionError, Predictor, hookimpl
from followme_core.api import create_predictor, predictor_option_names

SYNTHETIC = ("--dataset", "synthetic")


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


class Told(Predictor):
    """Stands still, and remembers what its factory was told."""

    name = "told"
    seen: dict = {}

    def __init__(self, frame_rate: float = 1.0, length_unit: str = "?", gain: float = 1.0, label: str = "") -> None:
        Told.seen = {"frame_rate": frame_rate, "length_unit": length_unit, "gain": gain, "label": label}

    def predict(self, batch, num_samples=20, seed=0):
        last = batch.last_ego_position[:, None, None]
        return np.broadcast_to(last, (len(batch), num_samples, batch.pred_len, 2)).copy()


class ToldPlugin:
    @hookimpl
    def register_predictors(self, register):
        register("told", Told)


@pytest.fixture
def told(builtin_plugins_only):
    builtin_plugins_only.register(ToldPlugin(), "told-plugin")
    Told.seen = {}
    return Told


def test_factories_are_told_the_datas_frame_rate_and_length_unit(told):
    result = run(
        "eval", "--predictor", "told", *SYNTHETIC, "--metrics", "ade", "--predictor-option", "gain=2", "--predictor-option", "label=wide"
    )
    assert result.exit_code == 0, result.output
    assert told.seen == {"frame_rate": 10.0, "length_unit": "ft", "gain": 2.0, "label": "wide"}


def test_an_unknown_option_is_one_line_listing_the_accepted_ones(told):
    for args in (
        ("eval", "--predictor", "kalman", *SYNTHETIC),
        ("train", "--predictor", "kalman", *SYNTHETIC),
        ("plot", "--predictor", "kalman", *SYNTHETIC, "--random", "1", "--out", "x.png"),
    ):
        result = run(*args, "--predictor-option", "accel=3")
        assert result.exit_code == 1, (args, result.output)
        assert (
            result.stderr.strip().splitlines()[-1] == "Error: predictor 'kalman' has no option accel; it accepts: accel_psd, position_std"
        )


def test_options_are_typed_by_the_factorys_defaults_and_data_keys_refused():
    with pytest.raises(OptionError, match="option accel_psd: expected float"):
        create_predictor("kalman", accel_psd="high")
    assert create_predictor("kalman", accel_psd=3).describe()["accel_psd"] == 3.0
    result = run("eval", "--predictor", "kalman", *SYNTHETIC, "--predictor-option", "frame_rate=2.5")
    assert result.exit_code == 2 and "frame_rate comes from the data set" in result.stderr
    result = run("eval", "--predictor", "kalman", *SYNTHETIC, "--predictor-option", "accel_psd")
    assert result.exit_code == 2 and "expected KEY=VALUE or NAME:KEY=VALUE" in result.stderr


def test_an_option_reaches_the_predictor_and_changes_its_samples(tmp_path):
    spreads = {}
    for psd in ("1", "50"):
        result = run("eval", "--predictor", "kalman", *SYNTHETIC, "--metrics", "amv", "--predictor-option", f"accel_psd={psd}", "--json")
        assert result.exit_code == 0, result.output
        report = json.loads(result.stdout)
        assert report["predictor"]["accel_psd"] == float(psd)
        spreads[psd] = report["metrics"]["amv"]["value"]
    assert spreads["50"] > spreads["1"]


def test_a_named_option_applies_to_that_predictor_only(told):
    result = run(
        "analyze",
        "errors",
        "--predictor",
        "told",
        "--predictor",
        "kalman",
        *SYNTHETIC,
        "--samples",
        "2",
        "--predictor-option",
        "told:gain=4",
        "--json",
    )
    assert result.exit_code == 0, result.output
    assert told.seen["gain"] == 4.0


def test_options_do_not_apply_to_a_trained_run(tmp_path):
    assert run("train", "--predictor", "kalman", *SYNTHETIC, "--out", tmp_path / "run").exit_code == 0
    result = run("eval", "--predictor", "kalman", "--checkpoint", tmp_path / "run", *SYNTHETIC, "--predictor-option", "accel_psd=2")
    assert result.exit_code == 1 and "do not apply to a trained run" in result.stderr


def test_plugins_json_lists_each_predictors_options():
    report = json.loads(run("plugins", "--json").stdout)
    options = {e["name"]: e["options"] for e in report["kinds"]["predictor"]}
    assert options["kalman"] == ["accel_psd", "position_std"] == predictor_option_names("kalman")
    assert options["onnx"] == ["model", "threads"]
