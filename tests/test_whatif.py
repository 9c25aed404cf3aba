"""``followme_core.whatif``: candidate plans in one batched call, following measures, the grid optimiser, Spearman."""

from __future__ import annotations

import numpy as np
import pytest

from followme_core import Batch, LeadPlan, OptionError, Predictor, Scene, ShapeError
from followme_core.seeding import standard_normal
from followme_core.whatif import (
    Candidate,
    edited_candidates,
    following_measures,
    optimise,
    project_onto_plan,
    spearman,
    whatif,
)

PRED_LEN = 30
FIRST_FRAME = -60
SPEED = 4.4  # ft per frame


class KeepsItsLine(Predictor):
    """Test predictor: the ego drives east at the lead's planned speed along its own observed line
    (y stays), ``lag`` frames behind the lead's plan, with samples spread across; it ignores lateral
    edits of the plan, so the plan whose path runs through the ego's line is the one it follows best."""

    name = "keeps-its-line"
    plan_form = "space-time"

    def __init__(self, lag: int = 20, spread_ft: float = 0.5) -> None:
        self.lag = lag
        self.spread_ft = spread_ft
        self.calls = 0

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        self.calls += 1
        plan = batch.lead_plan
        columns = plan.frame_index(0) + np.arange(1, batch.pred_len + 1) - self.lag
        x = plan.positions[:, columns, 0]  # [B, T]
        y = batch.last_ego_position[:, 1]
        noise = standard_normal(seed, batch, (num_samples,))  # [B, K]
        samples = np.empty((len(batch), num_samples, batch.pred_len, 2))
        samples[..., 0] = x[:, None]
        samples[..., 1] = y[:, None, None] + self.spread_ft * noise[..., None]
        return samples


class PlanFree(Predictor):
    name = "plan-free"

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        return np.zeros((len(batch), num_samples, batch.pred_len, 2))


def east_plan(y: float = 0.0) -> LeadPlan:
    frames = np.arange(FIRST_FRAME, PRED_LEN + 1)
    xy = np.stack([SPEED * frames + 100.0, np.full(len(frames), y)], axis=-1)
    return LeadPlan.from_frames(xy[None], PRED_LEN, FIRST_FRAME)


def ego_scene(y: float = 2.0) -> Scene:
    """Ego observed 10 frames driving east at y (ft), 100 ft (about 23 frames) behind the lead."""
    t = np.arange(-9, 1)
    ego = np.stack([SPEED * t, np.full(10, y)], axis=-1)
    lead = ego + [100.0, -y]
    return Scene(np.stack([ego, lead], axis=1), np.array([0, 1]), source="hand-made", start_frame=500)


def test_whatif_runs_all_candidates_in_one_call_and_plans_change_the_prediction():
    predictor = KeepsItsLine()
    results = whatif(predictor, ego_scene(), [Candidate("centre", east_plan()), Candidate("left 2", east_plan(2.0))], num_samples=8)
    assert predictor.calls == 1
    assert [r.label for r in results] == ["centre", "left 2"]
    assert results[0].samples.shape == (8, PRED_LEN, 2)
    # The ego keeps y = 2 (+- spread): 2 ft left of the centre plan, on the shifted one.
    assert results[0].measures["lateral_offset_ft"] == pytest.approx(2.0, abs=0.5)
    assert results[1].measures["lateral_deviation_ft"] < 0.6 < results[0].measures["lateral_deviation_ft"]
    # 20 frames behind the lead's plan: a 2 s time gap at 10 Hz; closest approach 20 frames x 4.4 ft.
    assert results[0].measures["time_gap_s"] == pytest.approx(2.0, abs=1e-6)
    assert results[1].measures["closest_approach_ft"] == pytest.approx(20 * SPEED, abs=1.0)


def test_measures_on_a_hand_case():
    plan = east_plan()
    samples = np.zeros((1, 4, 3, 2))
    samples[..., 0] = SPEED * np.array([-9.0, -8.0, -7.0]) + 100  # 10 frames behind the lead's plan at each step
    samples[0, :, :, 1] = np.array([1.0, -1.0, 7.0, -3.0])[:, None]
    measures = following_measures(samples, plan, np.array([[0.0, 0.0]]), lane_width_ft=12.0)
    assert measures["lateral_deviation_ft"][0] == pytest.approx(3.0)
    assert measures["lateral_offset_ft"][0] == pytest.approx(1.0)
    assert measures["lateral_spread_ft"][0] == pytest.approx(np.std([1.0, -1.0, 7.0, -3.0]))
    assert measures["time_gap_s"][0] == pytest.approx(1.0)
    assert measures["lane_exit_fraction"][0] == pytest.approx(0.25)  # only y = 7 leaves a 12 ft lane
    assert measures["closest_approach_min_ft"][0] == pytest.approx(np.hypot(10 * SPEED, 1.0))


def test_projection_follows_a_path_that_comes_back_near_itself():
    # Out east along y = 0, a U-turn, back west along y = 20: the ego going east stays on the first leg.
    s = np.arange(FIRST_FRAME, PRED_LEN + 1) * SPEED + 300
    loop = np.where(s[:, None] < 400, np.stack([s, np.zeros_like(s)], -1), np.stack([800 - s, np.full_like(s, 20.0)], -1))
    plan = LeadPlan.from_frames(loop[None], PRED_LEN, FIRST_FRAME)
    points = np.stack([np.linspace(150, 200, 5), np.full(5, 9.0)], -1)[None, None]  # nearer y = 0 by 2 ft
    frame, lateral = project_onto_plan(points, plan, np.array([[140.0, 0.0]]))
    np.testing.assert_allclose(lateral[0, 0], 9.0)
    np.testing.assert_allclose(frame[0, 0], (points[0, 0, :, 0] - 300) / SPEED)


def test_optimiser_finds_the_known_best_shift():
    predictor = KeepsItsLine()
    result = optimise(
        predictor,
        ego_scene(y=2.0),
        east_plan(),
        {"shift_lateral": [-4.0, -2.0, 0.0, 2.0, 4.0], "speed_scale": [0.9, 1.0]},
        objective="lateral-deviation",
        num_samples=16,
    )
    assert predictor.calls == 1
    assert result.best.edits == {"shift_lateral": 2.0, "speed_scale": 0.9}  # ties (speed) go to the first in grid order
    assert result.improvement == pytest.approx(2.0 - 0.4, abs=0.2)  # to |spread noise|, 0.8 x 0.5 ft
    assert len(result.results) == 10 and len(result.feasible) == 10
    # A time-gap floor that no candidate meets leaves none.
    assert optimise(predictor, ego_scene(), east_plan(), {"shift_lateral": [0.0, 2.0]}, min_time_gap_s=5.0).best is None


def test_edited_candidates_start_with_the_recorded_plan():
    candidates = edited_candidates(east_plan(), {"shift_lateral": [1.0, -1.0]})
    assert [c.label for c in candidates] == ["recorded", "shift_lateral=1", "shift_lateral=-1"]
    np.testing.assert_allclose(candidates[1].plan.positions[0, :, 1], 1.0)


def test_whatif_refuses_bad_input_in_one_line():
    with pytest.raises(OptionError, match="predictor 'plan-free' takes no lead plan"):
        whatif(PlanFree(), ego_scene(), [east_plan()])
    short = LeadPlan.from_frames(east_plan().positions[:, :-5], PRED_LEN - 5, FIRST_FRAME)
    scene = Scene(ego_scene().obs, ego_scene().classes, future=np.zeros((PRED_LEN, 2)))
    with pytest.raises(ShapeError, match="^plan 'plan 1': reaches frame 25; the scene's future has 30 frames$"):
        whatif(KeepsItsLine(), scene, [east_plan(), short])
    with pytest.raises(OptionError, match="not a space-time LeadPlan"):
        whatif(KeepsItsLine(), ego_scene(), [east_plan().route()])
    with pytest.raises(OptionError, match="objective 'fast' is not one of"):
        optimise(KeepsItsLine(), ego_scene(), east_plan(), {"shift_lateral": [0.0]}, objective="fast")


def test_spearman():
    assert spearman(np.array([1.0, 2.0, 3.0, 4.0]), np.array([10.0, 20.0, 30.0, 100.0])) == pytest.approx(1.0)
    assert spearman(np.array([1.0, 2.0, 3.0]), np.array([3.0, 2.0, 1.0])) == pytest.approx(-1.0)
    # Ties take their average rank: ranks (0.5, 0.5, 2) against (0, 1, 2).
    assert spearman(np.array([1.0, 1.0, 2.0]), np.array([1.0, 2.0, 3.0])) == pytest.approx(np.sqrt(3) / 2)
    assert np.isnan(spearman(np.ones(3), np.arange(3.0)))


def test_measures_agree_with_the_following_metrics_projection():
    """whatif's tracked projection gives the built-in following metrics' offsets and time gaps (whole-path search)."""
    from followme_core.testing import following_batch
    from followme_plugins.metrics.lateral_deviation import lateral_offsets
    from followme_plugins.metrics.time_gap import time_gap

    batch = following_batch(num_windows=6, pred_len=30)
    samples = batch.future[:, None] + np.random.default_rng(0).normal(0.0, 1.0, (len(batch), 5, batch.pred_len, 2))
    frame, lateral = project_onto_plan(samples, batch.lead_plan, batch.last_ego_position)
    expected, _ = lateral_offsets(samples, batch.future, batch.lead_plan)
    np.testing.assert_allclose(lateral, expected, atol=1e-3)
    gap = (np.arange(1, batch.pred_len + 1) - frame[:, 0]) / batch.lead_plan.frame_rate
    np.testing.assert_allclose(gap, time_gap(samples[:, 0], batch.lead_plan), atol=1e-3)


def test_expected_speed_is_distance_travelled_over_time():
    plan = east_plan()
    start = np.array([[0.0, 0.0]])
    steps = np.arange(1, PRED_LEN + 1)
    samples = np.zeros((1, 2, PRED_LEN, 2))
    samples[0, 0, :, 0] = 4.0 * steps  # 40 ft/s at 10 Hz
    samples[0, 1, :, 0] = 5.0 * steps  # 50 ft/s
    assert following_measures(samples, plan, start)["speed_ft_s"][0] == pytest.approx(45.0)


def test_measures_of_many_windows_at_once_equal_those_of_each_alone(monkeypatch):
    """The measures work a few windows at a time: a chunk boundary changes nothing, lane or no lane."""
    import followme_core.whatif as whatif_module
    from followme_core.testing import following_batch

    batch = following_batch(num_windows=7, pred_len=30)
    samples = batch.future[:, None] + np.random.default_rng(1).normal(0.0, 2.0, (len(batch), 6, batch.pred_len, 2))
    start = batch.last_ego_position
    laned = batch.lead_plan.with_positions(batch.lead_plan.positions + [0.0, 1.5])  # the recorded path becomes the lane
    monkeypatch.setattr(whatif_module, "_POINTS_PER_CHUNK", 3 * 6 * 30)  # three windows a chunk: chunks of 3, 3 and 1
    for plan in (batch.lead_plan, laned):
        together = following_measures(samples, plan, start)
        for i in range(len(batch)):
            alone = following_measures(samples[i : i + 1], plan.select(np.array([i])), start[i : i + 1])
            for name in together:
                assert together[name][i] == pytest.approx(alone[name][0], abs=1e-9), name
