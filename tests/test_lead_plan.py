"""The lead's plan: validation, batching, the route form, plan files and the refusal without plans."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from followme_core import Batch, LeadPlan, LeadRoute, Predictor, Scene, load_plan_file
from followme_core.api import check_plan_support, open_dataset
from followme_core.errors import DataError, OptionError, ShapeError, ValueCheckError
from followme_core.scoring.evaluation import evaluate
from followme_core.lead_plan import plan_to_dict
from followme_cli.main import cli

PRED_LEN = 5
FIRST = -4


def straight_plan(windows: int = 1, speed: float = 40.0) -> LeadPlan:
    """A lead driving +x at ``speed`` ft/s (10 Hz), at x = 100 ft at frame 0; frames -4 .. 5."""
    frames = np.arange(FIRST, PRED_LEN + 1)
    xy = np.stack([100.0 + frames * speed / 10, np.zeros(frames.size)], axis=-1)
    return LeadPlan(np.repeat(xy[None], windows, 0), np.ones((windows, frames.size), bool), FIRST)


def scene(plan: LeadPlan | None = None) -> Scene:
    obs = np.zeros((3, 2, 2))
    obs[:, 0, 0] = [-8.0, -4.0, 0.0]
    obs[:, 1, 0] = [92.0, 96.0, 100.0]
    future = np.stack([4.0 * np.arange(1, PRED_LEN + 1), np.zeros(PRED_LEN)], axis=-1)
    lead_future = None if plan is None else plan.future[0]
    return Scene(obs, np.array([0, 1]), future, "s", 0, plan, lead_future)


def test_plan_layout_and_padding_copies_the_first_valid_position():
    plan = straight_plan()
    valid = plan.valid.copy()
    valid[0, :2] = False
    padded = LeadPlan(plan.positions, valid, FIRST)
    assert padded.pred_len == PRED_LEN and padded.positions.shape == (1, PRED_LEN - FIRST + 1, 2)
    assert np.array_equal(padded.positions[0, 0], plan.positions[0, 2])
    assert np.array_equal(padded.future, plan.positions[:, -PRED_LEN:])


def test_with_positions_keeps_the_frames_and_pads_and_refuses_nan():
    plan = straight_plan()
    valid = plan.valid.copy()
    valid[0, :2] = False
    padded = LeadPlan(plan.positions, valid, FIRST)
    moved = padded.with_positions(padded.positions + [0.0, 3.0])
    assert np.array_equal(moved.valid, valid) and moved.first_frame == FIRST
    assert np.array_equal(moved.positions, LeadPlan(padded.positions + [0.0, 3.0], valid, FIRST).positions)
    with pytest.raises(ValueCheckError, match="lead_plan.positions"):
        padded.with_positions(np.full_like(padded.positions, np.nan))


@pytest.mark.parametrize(
    ("change", "error", "words"),
    [
        (lambda p: {"positions": p.positions[:, :, :1]}, ShapeError, "lead_plan.positions"),
        (lambda p: {"positions": np.where(np.arange(10)[None, :, None] == 7, np.nan, p.positions)}, ValueCheckError, "lead_plan.positions"),
        (lambda p: {"valid": p.valid.astype(int)}, ShapeError, "lead_plan.valid"),
        (lambda p: {"valid": np.arange(10)[None] < 8}, ValueCheckError, "False then True"),
        (lambda p: {"valid": np.arange(10)[None] > 6}, ValueCheckError, "predicted ones"),
        (lambda p: {"first_frame": 2}, ValueCheckError, "first_frame"),
        (lambda p: {"positions": p.positions[:, :4], "valid": p.valid[:, :4]}, ShapeError, "do not reach frame 1"),
    ],
)
def test_a_bad_plan_is_one_line_naming_the_field(change, error, words):
    plan = straight_plan()
    fields = {"positions": plan.positions, "valid": plan.valid, "first_frame": FIRST, **change(plan)}
    with pytest.raises(error, match=words) as info:
        LeadPlan(**fields)
    assert "\n" not in str(info.value)


def test_plan_of_the_wrong_length_for_the_horizon_is_refused():
    plan = straight_plan()
    with pytest.raises(ShapeError, match="expected 11 frames"):
        LeadPlan.from_frames(plan.positions[:, :-1], PRED_LEN + 1, FIRST)
    with pytest.raises(ShapeError, match="horizon is 6 frames"):
        s = scene(plan)
        Batch(s.obs[None], s.classes[None], np.ones((1, 2), bool), PRED_LEN + 1, lead_plan=plan)
    with pytest.raises(ShapeError, match="lead_future"):
        Batch(s.obs[None], s.classes[None], np.ones((1, 2), bool), PRED_LEN, lead_future=np.zeros((1, 3, 2)))


def test_batches_carry_plans_and_lead_futures():
    scenes = [scene(straight_plan()), scene(straight_plan(speed=30.0))]
    batch = Batch.from_scenes(scenes)
    assert len(batch.lead_plan) == 2 and batch.lead_future.shape == (2, PRED_LEN, 2)
    assert np.array_equal(batch[1:].lead_plan.positions, scenes[1].lead_plan.positions)
    back = batch.scene(1)
    assert np.array_equal(back.lead_plan.positions, scenes[1].lead_plan.positions)
    assert np.array_equal(back.lead_future, scenes[1].lead_future)
    assert Batch.from_scenes([scene(), scenes[0]]).lead_plan is None


def test_route_starts_nearest_the_ego_with_the_planned_speed():
    plan = straight_plan(speed=40.0)
    route = plan.route(spacing_ft=2.0, points=40, start=np.array([[90.0, 3.0]]))
    assert isinstance(route, LeadRoute)
    assert np.allclose(route.path[0, 0], [90.0, 0.0])
    assert np.allclose(np.diff(route.path[0, route.valid[0]], axis=0), [2.0, 0.0])
    assert np.allclose(route.speed[route.valid], 40.0)
    # The plan ends at x = 120: 15 points from x = 90 are valid, the rest copy the end.
    assert route.valid[0].sum() == 16 and np.allclose(route.path[0, -1], [120.0, 0.0])


def test_plan_files_both_forms_round_trip(tmp_path):
    plan = straight_plan()
    file = tmp_path / "plan.json"
    file.write_text(json.dumps(plan_to_dict(plan)))
    loaded = load_plan_file(file, pred_len=PRED_LEN, frame_rate=10.0)
    assert isinstance(loaded, LeadPlan) and np.array_equal(loaded.positions, plan.positions)
    route = plan.route(5.0, 8)
    file.write_text(json.dumps({"spacing": 5.0, "path": route.path[0].tolist(), "speed": route.speed[0].tolist()}))
    loaded_route = load_plan_file(file)
    assert isinstance(loaded_route, LeadRoute) and np.allclose(loaded_route.path, route.path)


@pytest.mark.parametrize(
    ("content", "error", "words"),
    [
        ({"frame_rate": 10, "first_frame": -4, "positions": [[0.0, 0.0]] * 9}, ShapeError, "expected 10 frames"),
        ({"frame_rate": 10, "first_frame": -4, "positions": [[0.0, 0.0]] * 9 + [[None, 0.0]]}, ValueCheckError, "null"),
        ({"frame_rate": 10, "positions": [[0.0, 0.0]] * 10}, DataError, "missing key.*first_frame"),
        ({"frame_rate": 25, "first_frame": -4, "positions": [[0.0, 0.0]] * 10}, OptionError, "25 Hz"),
        ({"spacing": 5.0, "path": [[0.0, 0.0], [5.0, 0.0]], "speed": [1.0]}, ShapeError, "speed"),
        ({"spacing": 5.0, "path": [[0.0, 0.0], [5.0, 0.0]]}, DataError, "missing key.*speed"),
        ({"route": []}, DataError, "neither found"),
    ],
)
def test_a_bad_plan_file_is_one_line_naming_the_file(tmp_path, content, error, words):
    file = tmp_path / "plan.json"
    file.write_text(json.dumps(content))
    with pytest.raises(error, match=words) as info:
        load_plan_file(file, pred_len=PRED_LEN, frame_rate=10.0)
    assert str(file) in str(info.value) and "\n" not in str(info.value)


def test_nan_in_a_plan_file_and_a_missing_file(tmp_path):
    file = tmp_path / "plan.json"
    file.write_text('{"frame_rate": 10, "first_frame": -4, "positions": [[NaN, 0.0]' + ", [0.0, 0.0]" * 9 + "]}")
    with pytest.raises(ValueCheckError, match="non-finite"):
        load_plan_file(file, pred_len=PRED_LEN)
    with pytest.raises(DataError, match="no such plan file"):
        load_plan_file(tmp_path / "absent.json")
    file.write_text("{not json")
    with pytest.raises(DataError, match="not a JSON plan file"):
        load_plan_file(file)


class PlanUser(Predictor):
    name = "plan-user"
    plan_form = "space-time"

    def predict(self, batch, num_samples=20, seed=0):
        return np.repeat(batch.lead_plan.future[:, None], num_samples, axis=1)


def test_a_plan_using_predictor_is_refused_on_a_data_set_without_plans(tmp_path):
    eth = open_dataset("eth_ucy", data_dir=tmp_path)
    with pytest.raises(
        OptionError, match=r"^predictor 'plan-user' needs the lead's plan \(space-time\), which data set 'eth_ucy' does not provide$"
    ):
        check_plan_support(PlanUser(), eth)
    check_plan_support(PlanUser(), open_dataset("synthetic"))
    batch = Batch.from_scenes([scene()])
    with pytest.raises(OptionError, match="which these windows do not carry"):
        evaluate(PlanUser(), batch, {})


@pytest.mark.parametrize(("command", "predictor", "form"), [("eval", "route-follow", "route"), ("train", "idm", "space-time")])
def test_the_cli_refuses_a_plan_using_predictor_on_eth_ucy_in_one_line(tmp_path, command, predictor, form):
    result = CliRunner().invoke(
        cli,
        [command, "--predictor", predictor, "--dataset", "eth_ucy", "--data", str(tmp_path), "--out", str(tmp_path / "run")]
        if command == "train"
        else [command, "--predictor", predictor, "--dataset", "eth_ucy", "--data", str(tmp_path)],
    )
    assert result.exit_code != 0
    assert (
        result.output.strip().splitlines()[-1]
        == f"Error: predictor '{predictor}' needs the lead's plan ({form}), which data set 'eth_ucy' does not provide"
    )


def test_synthetic_windows_carry_plans_that_start_where_the_lead_passed_the_ego():
    batch = open_dataset("synthetic", num_recordings=(1, 1, 1), duration_s=40.0).windows("test", "3s").batch
    plan = batch.lead_plan
    assert plan.first_frame == -120 and plan.pred_len == 30
    assert np.array_equal(plan.future, batch.lead_future)
    first = plan.positions[np.arange(len(plan)), plan.valid.argmax(1)]
    gap = np.linalg.norm(first - batch.last_ego_position, axis=1)
    assert np.median(gap) < 5.0


def test_the_window_cache_carries_plans_their_lanes_and_lead_futures(tmp_path):
    from followme_core.data.cache import load_windows, save_windows

    windows = open_dataset("synthetic-plans", num_recordings=(1, 1, 1), duration_s=40.0).windows("test", "3s")
    save_windows(tmp_path / "w.npz", windows)
    loaded = load_windows(tmp_path / "w.npz").batch
    assert np.array_equal(loaded.lead_plan.positions, windows.batch.lead_plan.positions)
    assert np.array_equal(loaded.lead_plan.valid, windows.batch.lead_plan.valid) and loaded.lead_plan.first_frame == -120
    assert np.array_equal(loaded.lead_plan.lane, windows.batch.lead_plan.lane)
    assert np.array_equal(loaded.lead_future, windows.batch.lead_future)
