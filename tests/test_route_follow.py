"""route-follow on hand-made roads: a straight one and a 90-degree turn."""

from __future__ import annotations

import numpy as np
import pytest

from followme_core import Batch, LeadPlan, OptionError, Scene
from followme_core.testing import check_predictor, following_batch
from followme_plugins.predictors.route_follow import RouteFollowPredictor

OBS, PRED, FIRST = 10, 30, -80
RADIUS = 100.0


def road(s: np.ndarray) -> np.ndarray:
    """``[..., 2]`` feet: +x up to x = 0, then a left quarter turn of RADIUS about (0, RADIUS), then +y."""
    arc = RADIUS * np.pi / 2
    angle = np.clip(s, 0, arc) / RADIUS
    on_turn = np.stack([RADIUS * np.sin(angle), RADIUS - RADIUS * np.cos(angle)], axis=-1)
    before = np.stack([s, np.zeros_like(s)], axis=-1)
    after = np.stack([np.full_like(s, RADIUS), RADIUS + s - arc], axis=-1)
    return np.where((s < 0)[..., None], before, np.where((s > arc)[..., None], after, on_turn))


def window(ego_s0: float, ego_speed: float, lead_ahead_s: float = 5.0, lead_speed: float = 40.0, offset: float = 0.0) -> Batch:
    """Ego at arc ``ego_s0`` (its last observed frame) driving ``ego_speed`` ft/s, ``offset`` ft left; lead ``lead_ahead_s`` seconds ahead."""
    frames = np.arange(-(OBS - 1), 1) / 10
    ego = road(ego_s0 + ego_speed * frames)
    heading = np.gradient(ego, axis=0)
    normal = np.stack([-heading[:, 1], heading[:, 0]], axis=-1) / np.linalg.norm(heading, axis=-1, keepdims=True)
    ego = ego + offset * normal
    plan_frames = np.arange(FIRST, PRED + 1) / 10
    lead_s = ego_s0 + lead_speed * (lead_ahead_s + plan_frames)
    plan = LeadPlan(road(lead_s)[None], (lead_s >= ego_s0)[None], FIRST)
    obs = np.stack([ego, road(lead_s[-FIRST - OBS + 1 : -FIRST + 1])], axis=1)
    return Batch.from_scenes([Scene(obs, np.array([0, 1]), np.zeros((PRED, 2)), "road", 0, plan, plan.future[0])])


def nominal(batch: Batch) -> np.ndarray:
    return RouteFollowPredictor(speed_spread=0.0, lateral_spread_ft=0.0).predict(batch, 1)[0, 0]


def test_straight_road_keeps_speed_and_offset():
    batch = window(ego_s0=-900.0, ego_speed=30.0, offset=2.0)
    future = nominal(batch)
    expected = np.stack([-900.0 + 3.0 * np.arange(1, PRED + 1), np.full(PRED, 2.0)], axis=-1)
    np.testing.assert_allclose(future, expected, atol=1e-6)


def test_turn_follows_the_lead_arc_at_the_ego_speed():
    # At 70 ft/s the ego reaches the turn after 0.6 s, leaves it 2.2 s later and drives on +y.
    batch = window(ego_s0=-40.0, ego_speed=70.0)
    future = nominal(batch)
    arc_s = -40.0 + 7.0 * np.arange(1, PRED + 1)
    on_turn = (arc_s > 0) & (arc_s < RADIUS * np.pi / 2)
    distance_to_centre = np.linalg.norm(future[on_turn] - [0.0, RADIUS], axis=-1)
    np.testing.assert_allclose(distance_to_centre, RADIUS, atol=0.05)  # on the arc, not cutting it
    np.testing.assert_allclose(future, road(arc_s), atol=0.05)
    # It turned 90 degrees: the last steps go +y.
    np.testing.assert_allclose(np.diff(future[-3:], axis=0), [[0.0, 7.0]] * 2, atol=0.05)


def test_samples_spread_in_speed_and_lateral_offset():
    batch = window(ego_s0=-900.0, ego_speed=30.0)
    samples = RouteFollowPredictor(speed_spread=0.1, lateral_spread_ft=1.0).predict(batch, 200, seed=3)[0]
    along, across = samples[:, -1, 0] + 900.0, samples[:, -1, 1]
    assert np.std(np.log(along / 90.0)) == pytest.approx(0.1, rel=0.15)
    assert np.std(across) == pytest.approx(1.0, rel=0.15)


def test_ego_behind_the_routes_start_drives_up_to_it():
    # The lead never drove where the ego is (a recording's start): the route is extended back.
    batch = window(ego_s0=-900.0, ego_speed=30.0)
    plan = batch.lead_plan
    cut = LeadPlan(plan.positions, np.arange(plan.positions.shape[1])[None] >= -FIRST - 20, FIRST)
    batch = Batch(batch.obs, batch.classes, batch.mask, PRED, batch.future, lead_plan=cut, lead_future=batch.lead_future)
    np.testing.assert_allclose(nominal(batch)[0], [-897.0, 0.0], atol=1e-6)


def test_conforms_and_refuses_windows_without_a_plan():
    check_predictor(RouteFollowPredictor(), following_batch())
    batch = window(-900.0, 30.0)
    with pytest.raises(OptionError, match="needs the lead's plan"):
        RouteFollowPredictor().predict(Batch(batch.obs, batch.classes, batch.mask, PRED), 2)
