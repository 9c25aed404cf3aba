"""Closed-loop simulation (``followme simulate``): the engine, the features, the boxes, the measures, the CLI, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core import Batch, Predictor, hookimpl
from followme_core.data.windows import WindowProtocol, windows_from_recordings
from followme_core.errors import DataError, OptionError
from followme_core.lead_plan import plan_first_frame
from followme_core.plan_edits import apply_edits
from followme_core.seeding import standard_normal
from followme_core.simulation import rollout
from followme_core.simulation.collisions import boxes_overlap, collisions, replayed_others
from followme_core.simulation.features import headings, project_onto_route, trace_features
from followme_core.simulation.measures import driver_measures, recorded_driver_measures, rollout_measures
from followme_core.simulation.rollout import estimate_bytes, replan_schedule, simulate, whole_route_plan
from followme_plugins.datasets.simulator.drive import simulate_drive

from tests.helpers import straight_recording

ROOT = Path(__file__).resolve().parents[1]
PLAN_MODEL = ROOT / "models_onnx" / "stgcnn-plan-3s.onnx"
PRED_LEN = 30


class DriftingPlan(Predictor):
    """Test plan model: the ego goes on at its last velocity, moved sideways by a keyed draw (half a foot)."""

    name = "drifting-plan"
    plan_form = "space-time"
    pred_len = PRED_LEN
    obs_len = 10

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        velocity = batch.obs[:, -1, 0] - batch.obs[:, -2, 0]
        steps = np.arange(1, batch.pred_len + 1)[:, None]
        noise = standard_normal(seed, batch, (num_samples, 1, 2))
        return batch.last_ego_position[:, None, None] + velocity[:, None, None] * steps + 0.5 * noise


class NoiseEcho(Predictor):
    """Test plan model with explicit noise: constant velocity plus the draw it is given, which it records."""

    name = "noise-echo"
    plan_form = "space-time"
    pred_len = PRED_LEN
    obs_len = 10
    noise_dims = (2,)

    def __init__(self, held: bool = True, held_dims: int | None = None) -> None:
        self.card = {"noise": {"dims": [2], "held": "per_driver" if held else "per_prediction"}}
        if held_dims is not None:
            self.card["noise"]["held_dims"] = held_dims
        self.seen: list[np.ndarray] = []

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        raise AssertionError("the engine gives models with explicit noise their draws")

    def predict_with_noise(self, batch: Batch, noise: np.ndarray) -> np.ndarray:
        self.seen.append(noise.copy())
        velocity = batch.obs[:, -1, 0] - batch.obs[:, -2, 0]
        steps = np.arange(1, batch.pred_len + 1)[:, None]
        return batch.last_ego_position[:, None, None] + velocity[:, None, None] * steps + noise[:, :, None, :]


class Oracle(Predictor):
    """Test plan model that knows the recording: predicts the real driver's future, and keeps every batch."""

    name = "oracle"
    plan_form = "space-time"
    pred_len = PRED_LEN
    obs_len = 10

    def __init__(self, recording: np.ndarray) -> None:
        self.recording = recording
        self.batches: list[Batch] = []

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        self.batches.append(batch)
        frames = batch.start_frames[:, None] + 1 + np.arange(batch.pred_len)  # start_frames: the last observed frame
        return np.repeat(self.recording[frames, 0, :2][:, None], num_samples, axis=1)


class PlanFree(Predictor):
    name = "plan-free-sim"

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        return np.zeros((len(batch), num_samples, batch.pred_len, 2))


class FakePredictorsPlugin:
    @hookimpl
    def register_predictors(self, register):
        register("drifting-plan", DriftingPlan, description="test")
        register("plan-free-sim", PlanFree, description="test")


@pytest.fixture(scope="module")
def drive() -> np.ndarray:
    """A synthetic 40 s drive (10 Hz) with a turn and traffic: ``[400, N, 5]``."""
    return simulate_drive(3, duration_s=40.0, lead_speed_mph=30.0, traffic=True).recording()


@pytest.fixture
def recording_file(tmp_path, drive, builtin_plugins_only) -> Path:
    builtin_plugins_only.register(FakePredictorsPlugin(), "simulate-test")
    path = tmp_path / "SYN_sim00_YES30.npy"
    np.save(path, drive)
    return path


# The engine


def test_rollouts_have_the_contract_shapes_and_dtypes(drive):
    out = simulate(DriftingPlan(), drive, "syn", drivers=3, edits=({}, {"shift_lateral": 2.0}), start_frame=20)
    frames = len(drive) - 20
    assert out.ego.shape == (2, 3, frames, 2) and out.ego.dtype == np.float64
    assert out.lead.shape == (2, frames, 2) and out.lead.dtype == np.float64
    assert out.frames.tolist() == list(range(20, len(drive))) and np.issubdtype(out.frames.dtype, np.integer)
    assert out.labels == ["recorded", "shift_lateral=2"] and out.edits == [{}, {"shift_lateral": 2.0}]
    assert out.warm_frames == 10 and out.frame_rate == 10.0 and out.replan_frames == 10
    assert np.isfinite(out.ego).all()


def test_the_warm_start_is_the_real_driver_and_the_rest_is_simulated(drive):
    out = simulate(DriftingPlan(), drive, "syn", drivers=2, start_frame=5)
    assert np.array_equal(out.ego[0, :, :10], np.broadcast_to(drive[5:15, 0, :2], (2, 10, 2)))
    assert not np.allclose(out.ego[0, 0, 10:], drive[15:, 0, :2])


def test_an_oracle_reproduces_the_real_driver_and_sees_the_data_sets_windows(drive):
    """With the real future predicted, every window the model sees is the data set's window at that frame."""
    oracle = Oracle(drive)
    out = simulate(oracle, drive, "syn", drivers=1, replan_s=0.7)
    assert np.allclose(out.ego[0, 0], drive[:, 0, :2])
    protocol = WindowProtocol(pred_len=PRED_LEN, stride=1, lead_plan_from=plan_first_frame(10.0))
    starts = np.array([int(b.start_frames[0]) - 9 for b in oracle.batches])
    windows = windows_from_recordings([("syn", drive)], protocol, lambda name, rec, s: np.isin(s, starts)).batch
    # The data set cuts no window whose future reaches the recording's last frame; the simulation's last one does.
    assert windows.start_frames.tolist() == starts[:-1].tolist()
    for i, batch in enumerate(oracle.batches[:-1]):
        width = int(windows.mask[i].sum())
        assert np.allclose(batch.obs[0, :, :width], windows.obs[i, :, :width]) and batch.mask[0].sum() == width
        assert np.allclose(batch.lead_plan.positions[0], windows.lead_plan.positions[i])
        assert np.array_equal(batch.lead_plan.valid[0], windows.lead_plan.valid[i])


def test_re_plans_come_at_least_every_replan_interval_and_cover_the_end():
    schedule = replan_schedule(frames=100, obs_len=10, pred_len=30, every=10)
    assert schedule[0] == 9 and schedule[-1] == 100 - 1 - 30
    assert max(np.diff(schedule)) <= 10 and schedule[-1] + 30 >= 99


def test_a_seed_gives_the_same_rollouts_and_drivers_differ(drive):
    first = simulate(DriftingPlan(), drive, "syn", drivers=3, seed=4)
    again = simulate(DriftingPlan(), drive, "syn", drivers=3, seed=4)
    other = simulate(DriftingPlan(), drive, "syn", drivers=3, seed=5)
    assert np.array_equal(first.ego, again.ego)
    assert not np.allclose(first.ego, other.ego)
    assert not np.allclose(first.ego[0, 0, 10:], first.ego[0, 1, 10:])


def test_candidates_share_each_drivers_draws(drive):
    """Common random numbers: a candidate whose edit changes nothing the model reads drives the same."""
    out = simulate(NoiseEcho(held=False), drive, "syn", drivers=2, edits=({}, {"shift_lateral": 3.0}))
    assert np.allclose(out.ego[0], out.ego[1])


def test_held_noise_is_one_draw_per_driver_kept_for_the_rollout(drive):
    held = NoiseEcho(held=True)
    simulate(held, drive, "syn", drivers=3)
    seen = np.stack(held.seen)  # [predictions, D, 1, 2]
    assert len(seen) > 3 and np.array_equal(seen, np.broadcast_to(seen[:1], seen.shape))
    assert len(np.unique(seen[0, :, 0, 0])) == 3
    fresh = NoiseEcho(held=False)
    simulate(fresh, drive, "syn", drivers=3)
    assert not np.allclose(fresh.seen[0], fresh.seen[1])


def test_held_dims_hold_the_leading_dimensions_and_draw_the_rest_afresh(drive):
    """A card's noise.held_dims: a driver's style in the first dimensions, held; the rest fresh at each prediction."""
    partly = NoiseEcho(held=True, held_dims=1)
    simulate(partly, drive, "syn", drivers=3)
    seen = np.stack(partly.seen)  # [predictions, D, 1, 2]
    assert np.array_equal(seen[..., 0], np.broadcast_to(seen[:1, ..., 0], seen[..., 0].shape))
    assert not np.allclose(seen[0, ..., 1], seen[1, ..., 1])
    assert len(np.unique(seen[0, :, 0, 0])) == 3


def test_edits_change_the_lead_as_apply_edits_does(drive):
    edits = [{}, {"speed_scale": 1.2}, {"shift_lateral": -3.0, "turn_radius_scale": 1.5}]
    out = simulate(DriftingPlan(), drive, "syn", drivers=1, edits=edits, start_frame=30)
    base = whole_route_plan(drive, 30, 10, 10.0)
    for c, edit in enumerate(edits):
        assert np.allclose(out.lead[c], apply_edits(base, edit).positions[0, 30:])
    assert np.allclose(out.lead[0], drive[30:, 1, :2])
    assert not np.allclose(out.lead[1], out.lead[0]) and not np.allclose(out.lead[2], out.lead[0])
    # A speed edit starts after the warm start, where the rollout takes over.
    assert np.allclose(out.lead[1, :10], out.lead[0, :10])


def test_an_exported_plan_model_drives_with_explicit_noise(drive):
    out = simulate(PLAN_MODEL, drive, "syn", drivers=2, seed=1)
    again = simulate(PLAN_MODEL, drive, "syn", drivers=2, seed=1)
    assert np.array_equal(out.ego, again.ego) and np.isfinite(out.ego).all()
    assert out.model["predictor"] == "stgcnn-plan"


def test_onnx_predict_with_noise_is_predict_on_the_same_draws(drive):
    from followme_core.errors import ShapeError
    from followme_core.runtime import OnnxPredictor

    model = OnnxPredictor(PLAN_MODEL)
    protocol = WindowProtocol(pred_len=PRED_LEN, stride=50, lead_plan_from=plan_first_frame(10.0))
    batch = windows_from_recordings([("syn", drive)], protocol).batch[:4]
    noise = standard_normal(3, batch, (5, *model.noise_dims))
    assert np.array_equal(model.predict_with_noise(batch, noise), model.predict(batch, 5, seed=3))
    with pytest.raises(ShapeError, match=r"noise: stgcnn-plan-3s.onnx reads noise \[4, K, 4\]"):
        model.predict_with_noise(batch, noise[:, :, :2])


# Features


def test_features_of_constant_speed_and_constant_acceleration_by_central_differences():
    t = np.arange(50) / 10.0
    direction = np.array([0.6, 0.8])
    steady = (20.0 * t)[:, None] * direction
    speeding = (3.0 + 0.5 * 4.0 * t**2)[:, None] * direction
    lead = steady + 100 * direction
    f = trace_features(np.stack([steady, speeding]), lead, None, None, 10.0)
    assert np.allclose(f["speed_ft_s"][0], 20.0) and np.allclose(f["accel_ft_s2"][0], 0.0) and np.allclose(f["jerk_ft_s3"][0], 0.0)
    assert np.allclose(f["speed_ft_s"][1, 1:-1], 4.0 * t[1:-1])  # central differences are exact on a parabola
    assert np.allclose(f["accel_ft_s2"][1, 2:-2], 4.0) and np.allclose(f["jerk_ft_s3"][1, 4:-4], 0.0)
    assert np.allclose(f["yaw_rate_rad_s"], 0.0)
    assert np.allclose(f["lateral_offset_ft"], 0.0) and np.allclose(f["gap_along_path_ft"][0], 100.0)
    assert np.allclose(f["time_gap_s"][0], 100.0 / 20.0)
    assert np.allclose(f["progress_ft"][0], -100.0 + 20.0 * t)  # behind the lead's first frame: negative
    assert np.isinf(f["nearest_other_ft"]).all()


def test_yaw_rate_on_a_circle_is_speed_over_radius():
    radius, speed = 80.0, 30.0
    angle = speed / radius * np.arange(60) / 10.0
    circle = radius * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    f = trace_features(circle, circle, None, None, 10.0)
    assert np.allclose(f["yaw_rate_rad_s"][2:-2], speed / radius)  # the ends' headings are one-sided
    clockwise = circle * [1, -1]
    assert np.allclose(headings(clockwise, 10.0)[2:-2], -(angle[2:-2] + np.pi / 2))


def test_lateral_offset_is_signed_left_of_the_lead_and_nearest_other_is_centre_to_centre():
    lead = np.stack([np.arange(40) * 5.0, np.zeros(40)], axis=-1)
    ego = lead - [50.0, -2.5]  # 50 ft behind, 2.5 ft to the left
    others = np.array([[[0.0, 10.0], [1e4, 0.0]]]).repeat(40, 0)
    valid = np.ones((40, 2), bool)
    valid[:, 0] = False
    f = trace_features(ego, lead, others, valid, 10.0)
    assert np.allclose(f["lateral_offset_ft"], 2.5) and np.allclose(f["gap_along_path_ft"], 50.0)
    assert np.allclose(f["nearest_other_ft"], np.hypot(1e4 - ego[:, 0], ego[:, 1]))


def test_the_route_projection_matches_the_exact_one_on_a_long_path():
    s = np.linspace(0, 3000, 1500)
    path = np.stack([s, 200 * np.sin(s / 400)], axis=-1)
    rng = np.random.default_rng(0)
    points = path[rng.integers(0, 1500, 300)] + rng.normal(0, 5, (300, 2))
    arc, offset = project_onto_route(points, path)
    from followme_core.geometry import project_onto_path

    exact_arc, exact_offset = project_onto_path(points[None], path[None])
    assert np.allclose(arc, exact_arc[0], atol=1e-6) and np.allclose(offset, exact_offset[0], atol=1e-6)


# Boxes


def _dense_overlap(a: tuple[float, float, float], b: tuple[float, float, float]) -> bool:
    """Independent check: does any point of a fine grid over box b fall inside box a (15 x 6 ft)."""
    u, v = np.meshgrid(np.linspace(-7.5, 7.5, 301), np.linspace(-3, 3, 121))
    hb = b[2]
    x = b[0] + u * np.cos(hb) - v * np.sin(hb)
    y = b[1] + u * np.sin(hb) + v * np.cos(hb)
    dx, dy = x - a[0], y - a[1]
    along = dx * np.cos(a[2]) + dy * np.sin(a[2])
    across = -dx * np.sin(a[2]) + dy * np.cos(a[2])
    return bool(((np.abs(along) <= 7.5) & (np.abs(across) <= 3.0)).any())


@pytest.mark.parametrize(
    ("b", "expected"),
    [
        ((0.0, 5.9, 0.0), True),  # side by side, touching widths
        ((0.0, 6.1, 0.0), False),
        ((14.9, 0.0, 0.0), True),  # nose to tail
        ((15.1, 0.0, 0.0), False),
        ((10.4, 0.0, np.pi / 2), True),  # a T: b's side across a's nose
        ((10.6, 0.0, np.pi / 2), False),
        ((14.7, 0.0, np.pi / 4), True),  # 45 degrees: a's corner meets b's long side
        ((14.8, 0.0, np.pi / 4), False),
        ((9.0, 8.0, np.pi / 6), True),
        ((9.0, 9.5, np.pi / 6), False),
    ],
)
def test_rotated_boxes_overlap_by_the_separating_axes(b, expected):
    a = (3.0, -2.0, 0.4)
    # Move both by a's pose so that a is rotated too.
    c, s = np.cos(a[2]), np.sin(a[2])
    centre = (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])
    got = bool(boxes_overlap(np.array(a[:2]), a[2], np.array(centre[:2]), centre[2]))
    assert got is expected
    assert _dense_overlap(a, centre) is expected


def test_a_box_of_unknown_heading_is_its_circumscribed_disc():
    radius = np.hypot(7.5, 3.0)
    assert boxes_overlap(np.zeros(2), 0.0, np.array([0.0, 3.0 + radius - 0.01]), np.nan)
    assert not boxes_overlap(np.zeros(2), 0.0, np.array([0.0, 3.0 + radius + 0.01]), np.nan)
    assert boxes_overlap(np.zeros(2), np.nan, np.array([2 * radius - 0.01, 0.0]), np.nan)


def test_replayed_others_are_matched_frame_to_frame_and_one_frame_ghosts_are_absent():
    frames = 20
    moving = np.stack([np.arange(frames) * 4.0, np.full(frames, 50.0)], axis=-1)
    parked = np.tile([200.0, -30.0], (frames, 1))
    others = np.stack([moving, parked], axis=1)
    others[[5, 9]] = others[[5, 9]][:, ::-1]  # rows swapped, as the recordings re-sort them
    ghost_frame = 12
    others[ghost_frame, 1] = [-900.0, 900.0]  # a one-frame ghost where the parked car was
    heading, present = replayed_others(others, 10.0)
    moving_rows = np.argmin(np.abs(others[..., 1] - 50.0), axis=1)
    assert np.allclose(heading[np.arange(frames), moving_rows], 0.0)
    assert not present[ghost_frame, 1] and present[np.arange(frames) != ghost_frame].all()
    parked_rows = 1 - moving_rows
    keep = np.arange(frames) != ghost_frame
    assert np.isnan(heading[np.arange(frames), parked_rows][keep]).all()
    ego = np.tile(others[ghost_frame, 1], (frames, 1))
    _, with_other = collisions(ego[None], ego + 500.0, others, 10.0)
    assert not with_other.any()


# Measures and bad input


def test_measures_per_candidate_and_the_real_driver(drive):
    out = simulate(DriftingPlan(), drive, "syn", drivers=3, edits=({}, {"speed_scale": 1.3}))
    measures = rollout_measures(out, drive)
    real = recorded_driver_measures(out, drive)
    assert [m.label for m in measures] == ["recorded", "speed_scale=1.3"]
    summary = measures[0].to_dict()
    assert summary["drivers"] == 3 and summary["overall"]["lane_exit"].keys() == {"count", "fraction"}
    assert summary["overall"]["time_gap_s"].keys() == {"median", "min", "max"}
    assert len(summary["turns"]) == 1 and summary["turns"][0]["heading_change_deg"] != 0
    # The real driver follows its lead at a few seconds, never hits it, and is measured on the same frames.
    assert 0.5 < real.per_driver["time_gap_s"][0] < 10 and real.per_driver["collision_lead"][0] == 0
    assert real.per_driver["lateral_deviation_ft"][0] < 3.0
    # A faster lead pulls away from drivers who keep their speed.
    assert np.median(measures[1].per_driver["distance_gap_ft"]) > np.median(measures[0].per_driver["distance_gap_ft"])


def test_driver_measures_on_hand_made_traces():
    """Three drivers behind a lead on a straight at 40 ft/s: 10 ft behind it (boxes overlap), 200 ft behind
    and 8 ft to the left (out of a 12 ft lane), 200 ft behind on its line; a parked car beside the second."""
    frames = 100
    t = np.arange(frames) / 10.0
    lead = np.stack([40.0 * t + 200.0, np.zeros(frames)], axis=-1)
    ego = np.stack([lead - [10.0, 0.0], lead - [200.0, -8.0], lead - [200.0, 0.0]])
    parked = np.tile([ego[1, 60, 0], 14.0], (frames, 1))[:, None]  # 6 ft left of the second driver at frame 60
    per_driver, turns = driver_measures(ego, lead, lead, parked, 10, 10.0)
    assert per_driver["collision_lead"].tolist() == [1.0, 0.0, 0.0]
    assert per_driver["collision_other"].tolist() == [0.0, 1.0, 0.0]
    assert per_driver["lane_exit"].tolist() == [0.0, 1.0, 0.0] and per_driver["lane_exit_frames"][1] == 1.0
    assert np.allclose(per_driver["closest_approach_ft"], [10.0, np.hypot(200, 8), 200.0])
    assert np.allclose(per_driver["lateral_deviation_ft"], [0.0, 8.0, 0.0])
    assert np.allclose(per_driver["time_gap_s"], [10 / 40, np.hypot(200, 8) / 40, 200 / 40])
    assert np.allclose(per_driver["speed_ft_s"], 40.0) and np.allclose(per_driver["accel_std_ft_s2"], 0.0)
    assert turns == []


def test_bad_input_is_one_line(drive):
    cases = [
        (lambda: simulate(DriftingPlan(), drive[:39], "short"), DataError, "fewer than the model's 10 observed + 30 predicted"),
        (lambda: simulate(DriftingPlan(), drive[:, [0, 2]], "nolead"), DataError, "row 1 must be the lead"),
        (lambda: simulate(PlanFree(), drive, "syn"), OptionError, "reads no lead plan"),
        (lambda: simulate(DriftingPlan(), drive, "syn", replan_s=3.5), OptionError, "longer than the model's horizon"),
        (lambda: simulate(DriftingPlan(), drive, "syn", replan_s=0.05), OptionError, "shorter than a frame"),
        (lambda: simulate(DriftingPlan(), drive, "syn", replan_s=0.25), OptionError, "whole number of frames"),
        (lambda: simulate(DriftingPlan(), drive, "syn", drivers=10**7), OptionError, "GiB limit; use fewer --drivers"),
        (lambda: simulate(DriftingPlan(), drive, "syn", edits=({"shift_lateral": 40.0},)), OptionError, "outside its bounds"),
        (lambda: simulate(DriftingPlan(), drive, "syn", start_frame=len(drive)), OptionError, "start frame"),
    ]
    for call, error, text in cases:
        with pytest.raises(error) as caught:
            call()
        assert text in str(caught.value) and "\n" not in str(caught.value)
    assert estimate_bytes(1, 32, 3000) < rollout.MAX_ROLLOUT_BYTES


def test_a_memory_estimate_comes_before_any_allocation(drive, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("allocated before the estimate")

    monkeypatch.setattr(rollout, "_drive", refuse)
    with pytest.raises(OptionError, match="limit"):
        simulate(DriftingPlan(), drive, "syn", drivers=10**6)


def test_the_memory_estimate_bounds_what_a_rollout_and_its_measures_take(drive):
    import tracemalloc

    tracemalloc.start()
    try:
        out = simulate(NoiseEcho(), drive, "syn", drivers=256)
        rollout_measures(out, drive)
        recorded_driver_measures(out, drive)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= estimate_bytes(1, 256, len(drive))


def test_a_plan_free_baseline_drives_when_asked_to(drive):
    from followme_core.api import create_predictor

    out = simulate(create_predictor("constant-velocity"), drive, "syn", drivers=2, require_plan=False)
    assert np.isfinite(out.ego).all() and out.model["name"] == "constant-velocity"


def test_a_straight_recording_without_traffic_runs():
    recording = straight_recording(frames=60, others=0)
    out = simulate(DriftingPlan(), recording, "straight", drivers=2)
    assert np.allclose(out.ego[0, :, :, 1] - out.ego[0, :, :, 0] * np.tan(0.3), 0.0, atol=3.0)
    assert rollout_measures(out, recording)[0].turns == []


# The command


def run(*args: str):
    return CliRunner().invoke(cli, ["simulate", *args], catch_exceptions=False)


def test_cli_saves_rollouts_without_pickle_and_prints_strict_json(recording_file, tmp_path):
    out = tmp_path / "roll.npz"
    result = run(
        "--recording",
        str(recording_file),
        "--predictor",
        "drifting-plan",
        "--drivers",
        "3",
        "--shift-lateral",
        "2",
        "--shift-lateral",
        "-2",
        "--save",
        str(out),
        "--json",
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout, parse_constant=lambda name: pytest.fail(f"non-strict JSON: {name}"))
    assert [c["label"] for c in summary["candidates"]] == ["recorded", "shift_lateral=2", "shift_lateral=-2"]
    # realism (branch realism): only the unedited candidate has it; a recording whose name says no FollowMe condition gets a note
    assert summary["candidates"][0]["realism"]["value"] is None and summary["candidates"][0]["realism"]["note"]
    assert all("realism" not in c for c in summary["candidates"][1:]) and summary["recorded_driver"]["drivers"] == 1
    assert summary["candidates"][0]["overall"]["closest_approach_ft"]["min"] > 0
    with np.load(out, allow_pickle=False) as saved:
        assert set(saved.files) == {"ego", "frames", "lead", "labels"}
        assert saved["ego"].shape == (3, 3, 400, 2) and saved["ego"].dtype == np.float64
        assert saved["lead"].shape == (3, 400, 2) and saved["frames"].tolist() == list(range(400))
        assert saved["labels"].dtype.kind == "U" and saved["labels"].tolist() == ["recorded", "shift_lateral=2", "shift_lateral=-2"]


def test_cli_runs_an_exported_plan_model_and_prints_a_table(recording_file):
    result = run(
        "--recording", str(recording_file), "--model", str(PLAN_MODEL), "--drivers", "2", "--start-frame", "50", "--replan", "0.5s"
    )
    assert result.exit_code == 0, result.output
    assert "recorded driver" in result.stdout and "recorded " in result.stdout


def test_cli_without_a_model_names_the_missing_default(recording_file, tmp_path, monkeypatch):
    missing = tmp_path / "models_onnx" / "simulator.onnx"
    monkeypatch.setattr(rollout, "DEFAULT_SIMULATOR", missing)
    monkeypatch.chdir(tmp_path)  # nor a clone's models_onnx/ in the working directory
    result = run("--recording", str(recording_file))
    assert result.exit_code == 1 and str(missing) in result.output and len(result.output.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("args", "text"),
    [
        (("--predictor", "plan-free-sim"), "reads no lead plan"),
        (("--predictor", "drifting-plan", "--replan", "4s"), "longer than the model's horizon"),
        (("--predictor", "drifting-plan", "--replan", "fast"), "expected seconds"),
        (("--predictor", "drifting-plan", "--speed-scale", "3"), "outside its bounds"),
        (("--predictor", "drifting-plan", "--drivers", "100000000"), "GiB limit"),
        (("--predictor", "drifting-plan", "--start-frame", "380"), "fewer than the model's"),
    ],
)
def test_cli_bad_input_is_one_line(recording_file, args, text):
    result = run("--recording", str(recording_file), *args)
    problems = [line for line in result.output.splitlines() if not line.startswith("followme: ")]  # less the progress line
    assert result.exit_code == 1 and len(problems) == 1 and text in problems[0]


def test_cli_plots_one_panel_per_candidate(recording_file, tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "sim.png"
    result = run(
        "--recording", str(recording_file), "--predictor", "drifting-plan", "--drivers", "2", "--speed-scale", "1.2", "--plot", str(out)
    )
    assert result.exit_code == 0, result.output
    assert out.stat().st_size > 1000


def test_cli_plot_without_matplotlib_is_one_line_before_any_rollout(recording_file, tmp_path, monkeypatch):
    import sys

    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setattr(rollout, "_drive", lambda *a, **k: pytest.fail("simulated before the plot check"))
    result = run("--recording", str(recording_file), "--predictor", "drifting-plan", "--plot", str(tmp_path / "x.png"))
    assert result.exit_code == 1 and "followme-drive[plot]" in result.output and len(result.output.strip().splitlines()) == 1


def test_simulate_runs_without_torch(drive, tmp_path):
    from tests.helpers import assert_runs_without

    path = tmp_path / "drive.npy"
    np.save(path, drive[:120])
    assert_runs_without(
        ("torch", "matplotlib"),
        f"from followme_core import api\nresult = api.simulate({str(path)!r}, {str(PLAN_MODEL)!r}, drivers=2)\nassert result.to_dict()['candidates']",
    )


@pytest.mark.real_data
def test_a_test_recording_drives_with_the_shipped_plan_model(real_data):
    from followme_core import api

    path = sorted((real_data / "processed" / "test").glob("PID08*YES40_RL*"))[0]
    result = api.simulate(path, PLAN_MODEL, drivers=2, start_frame=1500)
    summary = result.to_dict()
    assert summary["frames"]["first"] == 1500 and result.rollouts.ego.shape[:2] == (1, 2)
    real = summary["recorded_driver"]["overall"]
    assert real["closest_approach_ft"]["min"] > 100 and real["collision_lead"]["count"] == 0
    assert np.isfinite(result.rollouts.ego).all()
