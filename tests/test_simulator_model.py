"""simulator: the car-following law on hand-made straight roads, its per-driver styles, its parameter file,
its ONNX graph against the eager law, and its trainer's recipes on synthetic windows."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from followme_core import Batch, CheckpointError, LeadPlan, OptionError, Scene, TrainConfig
from followme_core.testing import check_predictor, following_batch
from followme_plugins.predictors.simulator import PRIOR_STYLE, SimulatorPredictor, style_names

OBS, PRED, FIRST = 10, 60, -120


def straight(ego_speed: float, lead_x: np.ndarray) -> Batch:
    """Ego at x = 0 (last observed frame) driving +x at ``ego_speed`` ft/s; the lead's plan ``lead_x`` at frames FIRST..PRED."""
    ego = np.stack([ego_speed * np.arange(-(OBS - 1), 1) / 10, np.zeros(OBS)], axis=-1)
    plan_xy = np.stack([lead_x, np.zeros_like(lead_x)], axis=-1)
    valid = lead_x >= lead_x[lead_x <= 0].max() if (lead_x <= 0).any() else np.ones(lead_x.size, bool)
    plan = LeadPlan(plan_xy[None], valid[None], FIRST)
    obs = np.stack([ego, plan_xy[-FIRST - OBS + 1 : -FIRST + 1]], axis=1)
    return Batch.from_scenes([Scene(obs, np.array([0, 1]), np.zeros((PRED, 2)), "road", 0, plan, plan.future[0])])


def one_driver(**style: float) -> SimulatorPredictor:
    """A predictor whose every sample is the driver ``style`` (PRIOR_STYLE elsewhere): zero spread."""
    names = style_names()
    mean = [style.get(n, PRIOR_STYLE[n]) for n in names]
    return SimulatorPredictor(style_mean=mean, style_tril=np.zeros((len(names), len(names))).tolist())


FRAMES = np.arange(FIRST, PRED + 1) / 10
# A free-road speed 1 + e^3 = 21 times the lead's: the equilibrium gap is IDM's s0 + v T.
FAR_FREE = {"log_speed_excess": 3.0, "log_headway_s": math.log(2.5), "log_standstill_ft": math.log(100.0)}


def test_at_the_equilibrium_gap_behind_a_steady_lead_it_keeps_its_speed_and_gap():
    speed = 44.0
    gap = 100.0 + speed * 2.5 + 15.0  # s0 + v T, plus a car length centre to centre
    future = one_driver(**FAR_FREE).predict(straight(speed, gap + speed * FRAMES), 1)[0, 0]
    np.testing.assert_allclose(np.diff(future[:, 0]) * 10, speed, atol=0.05)
    np.testing.assert_allclose(future[:, 1], 0.0, atol=1e-6)


def test_a_slower_lead_slows_the_ego_and_a_faster_one_lets_it_speed_up():
    speed, gap = 44.0, 100.0 + 44.0 * 2.5 + 15.0
    driver = one_driver(**FAR_FREE)

    def final_speed(lead_speed: float) -> float:
        lead_x = gap + np.where(FRAMES < 0, speed * FRAMES, lead_speed * FRAMES)
        future = driver.predict(straight(speed, lead_x), 1)[0, 0]
        return float((future[-1, 0] - future[-2, 0]) * 10)

    assert final_speed(30.0) < speed - 5.0 < speed + 1.0 < final_speed(55.0)


def test_it_stops_behind_a_lead_that_stops_and_never_passes_it():
    t = np.clip(FRAMES, 0, None)
    stop = 44.0 / 8.0
    lead_x = 150.0 + 44.0 * np.minimum(FRAMES, 0) + np.where(t < stop, 44.0 * t - 4.0 * t**2, 44.0 * stop - 4.0 * stop**2)
    future = one_driver().predict(straight(44.0, lead_x), 1)[0, 0]
    assert (future[:, 0] < lead_x[-PRED:] - 15.0).all()
    speed = np.diff(future[:, 0]) * 10
    assert (speed >= 0).all() and speed[-1] < 0.3 * 44.0


def test_each_style_draw_is_its_own_driver_and_the_same_draw_the_same_driver():
    predictor = SimulatorPredictor()
    batch = following_batch(3, pred_len=30, first_frame=FIRST)
    rng = np.random.default_rng(0)
    noise = rng.standard_normal((3, 4, len(style_names())))
    samples = predictor.predict_with_noise(batch, noise)
    again = predictor.predict_with_noise(batch, noise)
    np.testing.assert_array_equal(samples, again)
    final = samples[:, :, -1]
    assert (np.linalg.norm(final[:, :, None] - final[:, None], axis=-1) + np.eye(4) > 0.1).all()


def test_samples_are_drivable_no_reversals_smooth_speed():
    predictor = SimulatorPredictor()
    batch = following_batch(6, pred_len=30, first_frame=FIRST, seed=3)
    samples = predictor.predict(batch, 20, seed=1)
    full = np.concatenate([np.broadcast_to(batch.last_ego_position[:, None, None], (6, 20, 1, 2)), samples], axis=2)
    steps = np.diff(full, axis=2)
    assert ((steps[..., 1:, :] * steps[..., :-1, :]).sum(-1) >= 0).all()
    speed = np.linalg.norm(steps, axis=-1) * 10
    assert np.abs(np.diff(speed, axis=-1) * 10).max() < 35.0  # the law brakes at most 1 g (32 ft/s^2), plus the path's geometry


def test_conforms_and_its_parameter_file_round_trips_without_pickle(tmp_path):
    predictor = SimulatorPredictor(style_mean=[0.9, 4.5, 1.0, 1.6, -1.0, 0.5, 0.7])
    check_predictor(predictor, following_batch(first_frame=FIRST))
    predictor.save(tmp_path)
    json.loads((tmp_path / "simulator.json").read_text())  # plain JSON: nothing to unpickle
    loaded = SimulatorPredictor.load(tmp_path)
    assert loaded.describe() == predictor.describe()
    batch = following_batch(first_frame=FIRST)
    np.testing.assert_array_equal(loaded.predict(batch, 3, 2), predictor.predict(batch, 3, 2))
    with pytest.raises(CheckpointError, match="no simulator parameters"):
        SimulatorPredictor.load(tmp_path / "absent")


def test_bad_styles_are_refused():
    with pytest.raises(OptionError, match="style_mean"):
        SimulatorPredictor(style_mean=[0.0, 1.0])
    with pytest.raises(OptionError, match="lower triangular"):
        SimulatorPredictor(style_tril=np.ones((7, 7)).tolist())


@pytest.mark.slow  # tracing the unrolled law to ONNX twice (model and candidates graph) takes seconds
def test_onnx_graph_equals_the_eager_law_and_its_card_holds_the_style_per_driver(tmp_path):
    pytest.importorskip("onnxruntime")
    from followme_core.runtime import OnnxPredictor
    from followme_core.runtime.export import export_onnx
    from followme_core.whatif import edited_candidates

    predictor = SimulatorPredictor(style_mean=[0.9, 4.5, 1.0, 1.6, -1.0, 0.5, 0.7])
    out = tmp_path / "simulator.onnx"
    card = export_onnx(predictor, out, "1s", OBS, 10, 10.0, dtype="float64")
    assert card["noise"]["held"] == "per_driver" and card["plan"]["first_frame"] == FIRST
    batch = following_batch(5, pred_len=10, first_frame=FIRST, seed=4)
    exported = OnnxPredictor(out)
    np.testing.assert_allclose(exported.predict(batch, 6, seed=3), predictor.predict(batch, 6, seed=3), atol=1e-6)
    scene = batch.scene(2)
    plans = LeadPlan.concatenate([c.plan for c in edited_candidates(scene.lead_plan, {"speed_scale": [0.8, 1.2]})])
    assert exported.use_candidates_graph
    together = exported.predict_plans(scene, plans, 4, seed=1)
    one_by_one = OnnxPredictor(out, candidates=False)
    for i in range(len(plans)):
        np.testing.assert_allclose(together[i], one_by_one.predict_plans(scene, plans.select(np.array([i])), 4, seed=1)[0], atol=1e-6)


def test_the_recipe_fits_per_recording_styles_on_synthetic_windows_in_seconds(tmp_path):
    predictor = SimulatorPredictor()
    train = following_batch(12, pred_len=30, first_frame=FIRST, seed=1)
    train = replace(train, sources=tuple(f"rec{i % 3}" for i in range(12)))
    val = following_batch(4, pred_len=30, first_frame=FIRST, seed=2)
    report = predictor.fit(train, val, config=TrainConfig(tmp_path, "3s", epochs=3))
    assert report.trainer == "simulator-fit" and report.summary["train_recordings"] == 3
    assert set(predictor.fit_record["recordings"]) == {"rec0", "rec1", "rec2"}
    assert np.isfinite(report.summary["val_ade_mean_driver"]) and report.summary["val_reversals_share"] == 0.0
    assert not np.allclose(predictor.style_mean, [PRIOR_STYLE[n] for n in style_names()])


def test_recipes_train_on_one_condition_only():
    from followme_plugins.trainers.simulator_fit import RECIPES, matching_windows

    names = ("PID01_NSF_CPS_NO30_LR_1.daq.csv.npy", "PID01_NSF_CPS_YES40_RL_1.daq.csv.npy")
    batch = following_batch(4, pred_len=30, first_frame=FIRST)
    batch = replace(batch, sources=names * 2)
    assert set(matching_windows(batch, RECIPES["30mph"].conditions).sources) == {names[0]}
    assert set(matching_windows(batch, RECIPES["40mph"].conditions).sources) == {names[1]}
    assert set(matching_windows(batch, RECIPES["lr"].conditions).sources) == {names[0]}
    assert set(matching_windows(batch, RECIPES["no-traffic"].conditions).sources) == {names[0]}
    assert len(matching_windows(batch, RECIPES["default"].conditions)) == 4
    with pytest.raises(OptionError, match="no recording"):
        matching_windows(batch[[0]], {"speed_mph": 40})


def test_the_drift_moves_a_driver_about_the_law_smoothly_from_its_observed_acceleration():
    """With a drift, a draw of its dimension speeds the driver up or eases it off about the law, starting from the
    ego's observed acceleration (here 0: constant speed), so the speed stays continuous; without, the law is unchanged."""
    speed = 44.0
    batch = straight(speed, 100.0 + speed * 2.5 + 15.0 + speed * FRAMES)
    names = style_names()
    mean = [FAR_FREE.get(n, PRIOR_STYLE[n]) for n in names]
    zeros = np.zeros((len(names), len(names))).tolist()
    plain = SimulatorPredictor(style_mean=mean, style_tril=zeros)
    drifting = SimulatorPredictor(style_mean=mean, style_tril=zeros, drift_ft_s2=3.0, drift_s=1.5)
    assert plain.noise_dims(PRED) == (len(names),) and drifting.noise_dims(PRED) == (len(names) + 1,)
    noise = np.zeros((1, 3, len(names) + 1))
    noise[0, :, -1] = [0.0, 1.0, -1.0]
    futures = drifting.predict_with_noise(batch, noise)[0]  # [3, T, 2]
    np.testing.assert_allclose(futures[0], plain.predict_with_noise(batch, noise[..., :-1])[0, 0], atol=1e-9)
    speeds = np.diff(np.concatenate([np.zeros((3, 1)), futures[..., 0]], axis=1), axis=1) * 10  # ft/s, from x = 0
    assert speeds[1, -1] > speed + 3.0 and speeds[2, -1] < speed - 3.0  # faster and slower than the law
    assert np.abs(speeds[:, 0] - speed).max() < 0.5  # the first step carries the observed speed on
    assert np.abs(np.diff(speeds, axis=1)).max() < 0.5  # no jump in speed: at most 5 ft/s^2 at 10 Hz
    assert drifting.noise_held_dims == len(names)
    record = drifting.describe()
    assert SimulatorPredictor.from_parameters(record).drift_ft_s2 == 3.0
    del record["drift_ft_s2"], record["drift_s"]  # a parameter file from before the drift
    assert SimulatorPredictor.from_parameters(record).drift_ft_s2 == 0.0
    with pytest.raises(OptionError, match="drift_ft_s2 must be >= 0"):
        SimulatorPredictor(drift_ft_s2=-1.0)


def test_the_lateral_drift_moves_the_line_a_driver_relaxes_towards():
    speed = 44.0
    batch = straight(speed, 100.0 + speed * 2.5 + 15.0 + speed * FRAMES)
    names = style_names()
    mean = [FAR_FREE.get(n, PRIOR_STYLE[n]) for n in names]
    zeros = np.zeros((len(names), len(names))).tolist()
    wandering = SimulatorPredictor(style_mean=mean, style_tril=zeros, drift_ft_s2=3.0, drift_s=1.5, lateral_drift_ft=2.0)
    assert wandering.noise_dims(PRED) == (len(names) + 2,)
    noise = np.zeros((1, 2, len(names) + 2))
    noise[0, 1, -1] = 1.0  # the lateral drift's draw: one standard deviation to the left
    futures = wandering.predict_with_noise(batch, noise)[0]
    assert abs(futures[0, -1, 1]) < 1e-6 < futures[1, -1, 1] <= 2.0 + 1e-9  # towards 2 ft left, never past it
    np.testing.assert_allclose(futures[0, :, 0], futures[1, :, 0], atol=1e-6)  # along the path, the same driver
    assert SimulatorPredictor.from_parameters(wandering.describe()).lateral_drift_ft == 2.0
