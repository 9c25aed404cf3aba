"""``followme whatif``: scenes from a recording or a scene file, candidates from files and edits, --optimise, --json, --plot, one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core import Batch, Predictor, hookimpl
from followme_core.lead_plan import plan_to_dict
from followme_core.seeding import standard_normal
from followme_core.api import scene_from_recording
from followme_plugins.datasets.simulator.drive import simulate_drive

FRAME = 300
#: A window whose lead turns ahead of the ego within 8 s (the recording of the fixture).
TURN_FRAME = 240


class LaggedPlan(Predictor):
    """Test predictor: the ego is where the lead's plan was 20 frames earlier, give or take half a foot."""

    name = "lagged-plan"
    plan_form = "space-time"

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        plan = batch.lead_plan
        columns = plan.frame_index(0) + np.arange(1, batch.pred_len + 1) - 20
        noise = standard_normal(seed, batch, (num_samples, 1, 2))
        return plan.positions[:, None, columns] + 0.5 * noise


class PlanFree(Predictor):
    name = "plan-free"

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        return np.zeros((len(batch), num_samples, batch.pred_len, 2))


class FakePredictorsPlugin:
    @hookimpl
    def register_predictors(self, register):
        register("lagged-plan", LaggedPlan, description="test")
        register("plan-free", PlanFree, description="test")


@pytest.fixture
def recording(tmp_path, builtin_plugins_only):
    builtin_plugins_only.register(FakePredictorsPlugin(), "whatif-test")
    path = tmp_path / "SYN_test00_NO30.npy"
    np.save(path, simulate_drive(3, duration_s=60.0, lead_speed_mph=30.0, traffic=False).recording())
    return path


def run(*args: str):
    return CliRunner().invoke(cli, ["whatif", *args], catch_exceptions=False)


def test_edits_of_the_recorded_plan_make_a_table(recording):
    result = run(
        "--predictor",
        "lagged-plan",
        "--recording",
        str(recording),
        "--frame",
        str(FRAME),
        "--horizon",
        "3s",
        "--shift-lateral",
        "-2",
        "--shift-lateral",
        "2",
        "--speed-scale",
        "1.2",
        "--samples",
        "6",
    )
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].split()[:3] == ["candidate", "lateral", "ft"]
    labels = [line.split("  ")[0] for line in lines[2:]]
    assert labels == ["recorded", "shift_lateral=-2 speed_scale=1.2", "shift_lateral=2 speed_scale=1.2"]


def test_json_and_plot(recording, tmp_path):
    out = tmp_path / "whatif.png"
    result = run(
        "--predictor",
        "lagged-plan",
        "--recording",
        str(recording),
        "--frame",
        str(FRAME),
        "--horizon",
        "3s",
        "--shift-lateral",
        "3",
        "--samples",
        "4",
        "--json",
        "--plot",
        str(out),
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    recorded, shifted = report["candidates"]
    assert np.shape(recorded["samples"]) == (4, 30, 2)
    # The predictor follows the plan: a 3 ft shift moves its samples by 3 ft, and the deviation stays.
    moved = np.linalg.norm(np.array(shifted["samples"]) - np.array(recorded["samples"]), axis=-1)
    np.testing.assert_allclose(moved, 3.0, atol=0.05)
    assert shifted["measures"]["lateral_deviation_ft"] == pytest.approx(recorded["measures"]["lateral_deviation_ft"], abs=0.1)
    assert out.stat().st_size > 0


def test_scene_file_with_plan_files(recording, tmp_path):
    scene = scene_from_recording(recording, FRAME, 30)
    array = np.concatenate([scene.obs, np.eye(3)[np.minimum(scene.classes, 2)][None].repeat(10, 0)], axis=-1)
    np.save(tmp_path / "scene.npy", array)
    (tmp_path / "recorded.json").write_text(json.dumps(plan_to_dict(scene.lead_plan)))
    result = run(
        "--predictor",
        "lagged-plan",
        "--input",
        str(tmp_path / "scene.npy"),
        "--plan",
        str(tmp_path / "recorded.json"),
        "--turn-radius-scale",
        "1.2",
        "--json",
    )
    assert result.exit_code == 0, result.output
    assert [c["label"] for c in json.loads(result.stdout)["candidates"]] == ["recorded", "turn_radius_scale=1.2"]


def test_optimise_reports_the_best_candidate(recording):
    result = run(
        "--predictor",
        "lagged-plan",
        "--recording",
        str(recording),
        "--frame",
        str(FRAME),
        "--horizon",
        "3s",
        "--optimise",
        "--grid",
        "speed-scale=0.8:1.2:5",
        "--min-time-gap",
        "1.0",
        "--samples",
        "4",
        "--json",
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["search"] == "exhaustive grid" and report["evaluated"] == 5
    assert report["best"]["measures"]["time_gap_min_s"] >= 1.0
    assert report["improvement"] >= 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--predictor", "plan-free"], "plan-free takes no lead plan"),
        (["--predictor", "lagged-plan", "--shift-lateral", "40"], "shift_lateral: 40.0 ft is outside its bounds [-12, 12] ft"),
        (["--predictor", "lagged-plan", "--speed-scale", "nan"], "speed_scale: nan is outside its bounds"),
        (
            ["--predictor", "lagged-plan", "--optimise", "--grid", "speed=1:2:3"],
            "'speed' is not one of shift-lateral, speed-scale, turn-radius-scale",
        ),
        (["--predictor", "lagged-plan", "--plan", "PLAN"], "PLAN_SHORT"),
        (["--predictor", "lagged-plan", "--plan", "NAN"], "non-finite"),
        (["--predictor", "route-follow", "--predictor-option", "lane_keeping=2"], "lane_keeping from 0 to 1"),
    ],
)
def test_bad_input_is_one_line(recording, tmp_path, args, message):
    plan = plan_to_dict(scene_from_recording(recording, FRAME, 30).lead_plan)
    short = dict(plan, positions=plan["positions"][:-3], valid=plan["valid"][:-3])
    (tmp_path / "short.json").write_text(json.dumps(short))
    (tmp_path / "nan.json").write_text(json.dumps(plan).replace(str(plan["positions"][5][0]), "NaN", 1))
    args = [{"PLAN": str(tmp_path / "short.json"), "NAN": str(tmp_path / "nan.json")}.get(a, a) for a in args]
    message = message.replace("PLAN_SHORT", "expected 151 frames (-120 .. 30) for a 30-frame horizon")
    result = CliRunner().invoke(cli, ["whatif", "--recording", str(recording), "--frame", str(FRAME), "--horizon", "3s", *args])
    assert result.exit_code != 0
    assert message in result.output, result.output
    assert len(result.output.strip().splitlines()) == 1 and "Traceback" not in result.output


def test_predictor_options_reach_the_predictor_and_a_turn_taken_wider_moves_a_lane_keeping_driver_less(recording):
    """route-follow keeping half its lane follows half of the lead's widened turn: its lateral deviation from
    that turn grows, where a driver keeping none traces the new turn."""

    def lateral(*options):
        args = ["--predictor", "route-follow", *options, "--recording", str(recording), "--frame", str(TURN_FRAME)]
        result = run(*args, "--horizon", "8s", "--turn-radius-scale", "1.5", "--samples", "4", "--json")
        assert result.exit_code == 0, result.output
        return {c["label"]: c["measures"]["lateral_deviation_ft"] for c in json.loads(result.stdout)["candidates"]}

    tracing, keeping = lateral(), lateral("--predictor-option", "lane_keeping=0.5")
    assert keeping["recorded"] == pytest.approx(tracing["recorded"])  # the recorded plan drives its lane's centre
    assert keeping["turn_radius_scale=1.5"] > tracing["turn_radius_scale=1.5"] + 0.5


def test_the_plan_command_writes_the_recorded_plan_and_its_edits(recording, tmp_path):
    """`followme plan` writes what whatif's own candidates are: the recorded plan, and an edit of it."""
    for name, extra in (("as-recorded.json", []), ("wider.json", ["--shift-lateral", "2"])):
        args = ["plan", "--recording", str(recording), "--frame", str(FRAME), "--horizon", "3s", "--out", str(tmp_path / name), *extra]
        result = CliRunner().invoke(cli, args, catch_exceptions=False)
        assert result.exit_code == 0, result.output
    plans = ["--plan", str(tmp_path / "as-recorded.json"), "--plan", str(tmp_path / "wider.json")]
    both = run(
        "--predictor",
        "lagged-plan",
        "--recording",
        str(recording),
        "--frame",
        str(FRAME),
        "--horizon",
        "3s",
        *plans,
        "--shift-lateral",
        "2",
        "--json",
    )
    assert both.exit_code == 0, both.output
    candidates = {c["label"]: c["measures"] for c in json.loads(both.stdout)["candidates"]}
    assert list(candidates) == ["recorded", "as-recorded", "wider", "shift_lateral=2"]
    assert (
        candidates["as-recorded"] == candidates["recorded"]
        and candidates["wider"] == candidates["shift_lateral=2"] != candidates["recorded"]
    )
