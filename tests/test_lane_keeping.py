"""The lane a lead plan is laid in (``LeadPlan.lane``) and the drivers that keep to it in part (``lane_keeping``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from followme_core import Batch, LeadPlan, LeadRoute, OptionError, Scene, ShapeError, ValueCheckError
from followme_core.api import open_dataset
from followme_core.lead_plan import plan_from_dict, plan_to_dict
from followme_core.plan_edits import apply_edits
from followme_plugins.predictors.idm import IDMParameters, IDMPredictor
from followme_plugins.predictors.route_follow import RouteFollowPredictor
from followme_plugins.predictors.route_geometry import lane_offsets
from followme_plugins.trainers.idm_fit import IDMFitTrainer

OBS, PRED, FIRST = 10, 30, -80
SHIFT_FT = 4.0


def lead_y(x: np.ndarray) -> np.ndarray:
    """The lead's planned line on a straight lane along +x (y = 0): SHIFT_FT feet left from x = 50 on, ramped in from x = 20."""
    return SHIFT_FT * np.clip((x - 20.0) / 30.0, 0.0, 1.0)


def straight_window(with_lane: bool = True) -> Batch:
    """The ego at the origin driving +x at 30 ft/s in the lane's centre; the lead 150 ft ahead at 40 ft/s,
    on the line ``lead_y``; its plan names the straight lane (y = 0) under it."""
    t = np.arange(FIRST, PRED + 1) / 10
    lead_x = 150.0 + 40.0 * t
    positions = np.stack([lead_x, lead_y(lead_x)], axis=-1)[None]
    lane = np.stack([lead_x, np.zeros_like(lead_x)], axis=-1)[None] if with_lane else None
    plan = LeadPlan(positions, (lead_x >= 0.0)[None], FIRST, 10.0, lane)
    ego = np.stack([30.0 * np.arange(-(OBS - 1), 1) / 10, np.zeros(OBS)], axis=-1)
    obs = np.stack([ego, positions[0, -FIRST - OBS + 1 : -FIRST + 1]], axis=1)
    return Batch.from_scenes([Scene(obs, np.array([0, 1]), np.zeros((PRED, 2)), "road", 0, plan, plan.future[0])])


def idm(lane_keeping: float) -> IDMPredictor:
    return IDMPredictor(speed_spread=0.0, accel_std=0.0, lateral_std=0.0, lane_keeping=lane_keeping)


@pytest.mark.parametrize("lane_keeping", [0.0, 0.5, 1.0])
def test_a_driver_follows_the_lead_off_its_lane_centre_by_one_less_its_lane_keeping(lane_keeping):
    batch = straight_window()
    for predictor in (RouteFollowPredictor(speed_spread=0.0, lateral_spread_ft=0.0, lane_keeping=lane_keeping), idm(lane_keeping)):
        future = predictor.predict(batch, 2)[0]
        past_ramp = future[..., 0] > 55.0
        assert past_ramp.sum() > 5
        np.testing.assert_allclose(future[past_ramp][:, 1], (1 - lane_keeping) * SHIFT_FT, atol=1e-6)


def test_without_a_lane_every_driver_follows_the_lead_s_line():
    future = RouteFollowPredictor(speed_spread=0.0, lateral_spread_ft=0.0, lane_keeping=1.0).predict(straight_window(False), 1)[0, 0]
    np.testing.assert_allclose(future[future[:, 0] > 55.0][:, 1], SHIFT_FT, atol=1e-6)


def test_lane_keeping_is_refused_outside_0_to_1():
    with pytest.raises(OptionError, match="lane_keeping"):
        RouteFollowPredictor(lane_keeping=1.5)
    with pytest.raises(OptionError, match="lane_keeping"):
        IDMParameters(lane_keeping=-0.1)


def test_lane_offsets_on_a_turn_taken_tighter_are_the_difference_of_radii():
    """A left turn of the lane at radius 100 ft, the route laid 3 ft inside it (radius 97): 3 ft left throughout."""
    points, spacing = 60, 5.0

    def circle(radius: float) -> np.ndarray:
        angle = spacing * np.arange(points) / radius
        return np.stack([radius * np.sin(angle), 100.0 - radius * np.cos(angle)], axis=-1)[None]

    lane = LeadRoute(circle(100.0), np.ones((1, points)), np.ones((1, points), bool), spacing)
    route = LeadRoute(circle(97.0), np.ones((1, points)), np.ones((1, points), bool), spacing)
    offsets = lane_offsets(route, lane)[0]
    inside = spacing * np.arange(points) / 97.0 < spacing * (points - 1) / 100.0  # route points the lane reaches
    # Chords of 5 ft at radius 100 lie 0.03 ft inside the circle.
    np.testing.assert_allclose(offsets[inside], 3.0, atol=0.05)


def test_plans_keep_their_lane_through_selection_batching_files_and_edits():
    plan = straight_window().lead_plan
    np.testing.assert_array_equal(plan.select(np.array([0])).lane, plan.lane)
    without = straight_window(False).lead_plan
    both = LeadPlan.concatenate([plan, without])
    np.testing.assert_array_equal(both.lane[1], without.positions[0])  # a plan without a lane drives its centre
    assert LeadPlan.concatenate([without, without]).lane is None
    np.testing.assert_allclose(plan_from_dict(plan_to_dict(plan)).lane, plan.lane)
    # An edit moves the route, not the road: the lane stays; a plan without one keeps its old path as its lane.
    shifted = apply_edits(plan, {"shift_lateral": 2.0})
    np.testing.assert_array_equal(shifted.lane, plan.lane)
    shifted = apply_edits(without, {"shift_lateral": 2.0})
    np.testing.assert_array_equal(shifted.lane, without.positions)
    assert not np.allclose(shifted.positions, without.positions)


def test_a_bad_lane_is_refused_in_one_line():
    plan = straight_window().lead_plan
    with pytest.raises(ShapeError, match="lead_plan.lane"):
        LeadPlan(plan.positions, plan.valid, FIRST, 10.0, plan.lane[:, :5])
    lane = plan.lane.copy()
    lane[0, -1, 0] = np.nan
    with pytest.raises(ValueCheckError, match="lead_plan.lane"):
        LeadPlan(plan.positions, plan.valid, FIRST, 10.0, lane)
    content = plan_to_dict(plan)
    content["lane"] = content["lane"][:-1]
    with pytest.raises(ShapeError, match="lane"):
        plan_from_dict(content)


def test_synthetic_windows_carry_the_lane_their_lead_drives_in():
    steady = open_dataset("synthetic", num_recordings=(1, 1, 1), duration_s=40.0).windows("test", "3s").batch.lead_plan
    np.testing.assert_allclose(steady.lane, steady.positions, atol=1e-9)  # FollowMe's steady lead keeps its lane's centre
    varied = open_dataset("synthetic-plans", num_recordings=(1, 1, 1), duration_s=40.0).windows("test", "3s").batch.lead_plan
    apart = np.linalg.norm(varied.positions - varied.lane, axis=-1)[varied.valid]
    assert apart.max() <= 5.0 + 1e-6 and apart.max() > 1.0  # MAX_OFFSET_FT: the varied lead leaves its lane's centre


def test_idm_fit_finds_how_far_the_synthetic_drivers_keep_their_lane():
    """The simulator's drivers keep 0.2-0.8 of their lane (0.5 on average); the fit, on train, lands inside."""
    dataset = open_dataset("synthetic-plans", num_recordings=(2, 1, 1))
    train, val = dataset.windows("train", "5s").batch, dataset.windows("val", "5s").batch
    predictor = IDMPredictor()
    trainer = IDMFitTrainer(law_grid={"headway_s": (3.0,), "accel": (2.0,), "desired_ratio": (1.25,)}, noise_grid={"lateral_std": (1.0,)})
    report = trainer.fit(predictor, train, val)
    assert report.summary["lane_keeping_fit"] is True
    assert 0.2 <= predictor.parameters.lane_keeping <= 0.8
    # Plans that name no lane (FollowMe's) say nothing about it: lane_keeping keeps its value.
    laneless = replace(train, lead_plan=replace(train.lead_plan, lane=None))
    plain = IDMPredictor()
    report = trainer.fit(plain, laneless, val)
    assert report.summary["lane_keeping_fit"] is False and plain.parameters.lane_keeping == 0.0


def test_an_idm_parameter_file_from_before_lane_keeping_still_loads():
    described = IDMPredictor().describe()
    del described["lane_keeping"]
    assert IDMPredictor.from_parameters(described).parameters.lane_keeping == 0.0


def test_lane_exits_are_counted_from_the_lane_not_from_a_route_moved_within_it():
    from followme_core.whatif import following_measures

    batch = straight_window()
    x = 3.0 * np.arange(1, PRED + 1)
    samples = np.stack([x, lead_y(x) + 3.0], axis=-1)[None, None]  # 3 ft left of the lead's line: 7 ft from the lane's centre
    on_lane = following_measures(samples, batch.lead_plan, batch.last_ego_position)
    assert on_lane["lane_exit_fraction"][0] == 1.0 and on_lane["lateral_deviation_ft"][0] < 3.0 + 1e-9
    laneless = following_measures(samples, straight_window(False).lead_plan, batch.last_ego_position)
    assert laneless["lane_exit_fraction"][0] == 0.0
