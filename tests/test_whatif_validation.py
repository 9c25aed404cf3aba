"""What the rebuilt whatif validation stands on: effect rank correlations with intervals over scenes, the
no-reaction reference, edits outside the training plans' variation, and the second driver family."""

from __future__ import annotations

import numpy as np
import pytest

from followme_core import LeadPlan, OptionError, ShapeError
from followme_core.api import open_dataset
from followme_core.plan_edits import edit_variants
from followme_core.whatif import (
    Candidate,
    SceneRankCorrelation,
    WhatIfResult,
    bootstrap_scenes,
    following_measures,
    no_reaction_measures,
    outside_variation,
    scene_rank_correlations,
)
from followme_plugins.datasets.simulator.drive import simulate_drive
from followme_plugins.datasets.simulator.gipps_stanley import GippsStanleyDriver
from followme_plugins.datasets.simulator.steering import WHEELBASE_FT, pursue, stanley

from .test_simulator import hand_made_left_turn, retimed, shift_at_the_end
from .test_whatif_cli import FRAME, FakePredictorsPlugin, run


def test_pooled_effects_remove_each_scenes_level_and_within_scene_ranks_do_not_see_it():
    rng = np.random.default_rng(0)
    truths = [rng.normal(size=9) for _ in range(6)]
    # A guess that knows each scene's level but ranks nothing inside a scene: pooled levels would reward it.
    levels = [np.full(9, 10.0 * i) + 1e-3 * rng.normal(size=9) for i in range(6)]
    pooled, within = scene_rank_correlations(levels, truths)
    assert abs(pooled) < 0.3 and abs(within) < 0.5
    perfect = scene_rank_correlations([2 * t + 5 for t in truths], truths)
    assert perfect == pytest.approx((1.0, 1.0))
    # A no-reaction guess is constant: it ranks nothing (NaN), never a high correlation.
    assert all(np.isnan(r) for r in scene_rank_correlations([np.zeros(9)] * 6, truths))
    with pytest.raises(ShapeError, match="one guess and one truth per scene"):
        scene_rank_correlations(levels[:2], truths)


def test_bootstrap_intervals_over_scenes_contain_the_estimate_and_shrink_with_more_scenes():
    rng = np.random.default_rng(1)

    def interval(scenes):
        truths = [rng.normal(size=9) for _ in range(scenes)]
        guesses = [t + rng.normal(size=9) for t in truths]
        statistic = SceneRankCorrelation(guesses, truths)
        value = statistic()
        assert value == pytest.approx(scene_rank_correlations(guesses, truths))
        bounds = bootstrap_scenes(statistic, scenes, 300)
        assert bounds.shape == (2, 2) and (bounds[:, 0] <= np.array(value)).all() and (np.array(value) <= bounds[:, 1]).all()
        return bounds[:, 1] - bounds[:, 0]

    assert (interval(80) < interval(8)).all()
    with pytest.raises(OptionError, match="at least 2 scenes"):
        bootstrap_scenes(lambda rows: [0.0], 1)


def straight_plan(speed_ft_s: float = 40.0, frames: int = 30) -> LeadPlan:
    """A lead driving east along y = 0 at ``speed_ft_s``, 100 ft ahead of an ego at the origin, frames -10..frames."""
    t = np.arange(-10, frames + 1)
    positions = np.stack([100.0 + speed_ft_s * t / 10.0, np.zeros(len(t))], axis=-1)[None]
    return LeadPlan(positions, np.ones((1, len(t)), bool), -10, 10.0)


def test_the_no_reaction_reference_scores_the_unedited_samples_against_each_plan():
    plan = straight_plan()
    steps = np.arange(1, 31)
    samples = np.stack([np.stack([4.0 * steps, np.full(30, offset)], axis=-1) for offset in (-1.0, 1.0)])  # [K=2, T, 2]
    start = np.zeros(2)
    measures = following_measures(samples[None], plan, start[None])
    unedited = WhatIfResult("recorded", {}, samples, {k: float(v[0]) for k, v in measures.items()})
    (shifted,) = edit_variants(plan, "shift_lateral", [3.0])
    reference = no_reaction_measures(unedited, [Candidate("recorded", plan), Candidate("shifted", shifted, {"shift_lateral": 3.0})], start)
    assert reference[0] == pytest.approx(unedited.measures)
    # The path moved 3 ft left of samples that stayed at -1 and +1 ft: 4 and 2 ft from it, 3 on average.
    assert reference[1]["lateral_deviation_ft"] == pytest.approx(3.0, abs=1e-6)
    assert reference[1]["time_gap_s"] == pytest.approx(reference[0]["time_gap_s"], abs=1e-6)


def test_edits_outside_the_training_plans_variation_are_named():
    followme = open_dataset("synthetic").plan_variation
    assert outside_variation({"shift_lateral": 0.0, "speed_scale": 1.333}, followme) == []
    assert outside_variation({"turn_radius_scale": 1.2, "shift_lateral": 2.0, "speed_scale": 1.5}, followme) == [
        "turn_radius_scale",
        "shift_lateral",
        "speed_scale",
    ]
    varied = open_dataset("synthetic-plans").plan_variation
    assert outside_variation({"shift_lateral": 4.0, "turn_radius_scale": 1.05}, varied) == []
    assert outside_variation({"shift_lateral": 6.0, "turn_radius_scale": 1.3}, varied) == ["turn_radius_scale", "shift_lateral"]
    assert outside_variation({"speed_scale": 1.1}, {}) == ["speed_scale"]


@pytest.fixture(scope="module")
def gipps():
    dataset = open_dataset("synthetic-plans-gipps", num_recordings=(1, 1, 2), duration_s=60.0)
    return dataset, dataset.windows("test", "5s").batch


def test_the_second_family_drives_the_same_scenes_by_another_law():
    idm = simulate_drive((0, 2, 1), 90.0, 40.0, plans="varied")
    second = simulate_drive((0, 2, 1), 90.0, 40.0, plans="varied", family="gipps-stanley")
    assert isinstance(second.driver, GippsStanleyDriver)
    assert np.array_equal(idm.path.xy, second.path.xy) and np.array_equal(idm.lead_s, second.lead_s)
    assert not np.allclose(idm.ego_s, second.ego_s)
    assert (second.lead_s - second.ego_s > 15.0).all() and np.isfinite(second.ego_v).all()
    with pytest.raises(OptionError, match="family"):
        simulate_drive(0, 10.0, family="nope")


def test_the_recorded_plan_reproduces_a_second_family_window_exactly(gipps):
    dataset, batch = gipps
    for i in range(0, len(batch), max(len(batch) // 5, 1)):
        plan = batch.lead_plan.select(np.array([i]))
        assert np.array_equal(dataset.simulate_window(batch.sources[i], int(batch.start_frames[i]), 50, plan), batch.future[i])


def test_a_second_family_driver_slows_for_a_slower_lead_and_copies_part_of_its_shift(gipps):
    dataset, batch = gipps
    slower, moved, copied = [], [], []
    for i in range(0, len(batch), max(len(batch) // 8, 1)):
        plan = batch.lead_plan.select(np.array([i]))
        original = dataset.simulate_window(batch.sources[i], int(batch.start_frames[i]), 50, plan)
        slow = dataset.simulate_window(
            batch.sources[i], int(batch.start_frames[i]), 50, retimed(plan, batch.last_ego_position[i : i + 1], 0.5)
        )
        start = batch.last_ego_position[i]
        slower.append(np.linalg.norm(slow[-1] - start) - np.linalg.norm(original[-1] - start))
        drive = dataset.drives("test")[batch.sources[i]]
        change = shift_at_the_end(drive, batch, i, 3.0)
        if change is not None:
            moved.append(change)
            copied.append(3.0 * drive.driver.copy_fraction)
    assert max(slower) <= 1e-6 and np.mean(slower) < -5.0
    assert 0.3 < np.median(moved) < 3.0 and np.median(np.abs(np.array(moved) - copied)) < 0.5


def test_stanley_swings_wide_in_a_turn_where_pure_pursuit_cuts_it():
    path = hand_made_left_turn(80.0)
    line = np.zeros(len(path.s))
    tracked = stanley(path, line, np.full(len(path.s), 40.0), 1.0, 0.0, path.s[-1] - 100.0)
    pursued = pursue(path, line, np.full(len(path.s), 40.0), 0.0, path.s[-1] - 100.0)
    # No look-ahead and no curvature feed-forward: on the arc it needs a cross-track error whose term steers the
    # arc's wheel angle, atan(gain e / v) = atan(wheelbase / radius), outside the turn (right of a left turn).
    expected = 40.0 * WHEELBASE_FT / 80.0
    assert tracked.offset.max() == pytest.approx(expected, rel=0.1) and abs(tracked.offset[-1]) < 0.05
    assert pursued.offset.min() < -0.5
    # A 3 ft step of its line: it closes it, over about speed / gain feet.
    step = np.where(path.s > 200.0, 3.0, 0.0)
    moved = stanley(path, step, np.full(len(path.s), 40.0), 1.0, 0.0, 500.0)
    assert moved.offset_at(np.array([195.0]))[0] == pytest.approx(0.0, abs=1e-6)
    assert moved.offset_at(np.array([480.0]))[0] == pytest.approx(3.0, abs=0.3)


def test_the_training_plan_variation_comes_from_the_card_else_the_named_data_set(tmp_path):
    from followme_core.api import training_plan_variation

    (tmp_path / "run.json").write_text('{"dataset": "synthetic-plans"}')
    found = training_plan_variation(run_dir=tmp_path)
    assert found["ranges"]["shift_lateral"] == [-5.0, 5.0] and "synthetic-plans" in found["source"]
    (tmp_path / "run.json").write_text('{"dataset": "synthetic", "plan_variation": {"shift_lateral": [-1, 2]}}')
    assert training_plan_variation(run_dir=tmp_path) == {"ranges": {"shift_lateral": [-1, 2]}, "source": f"run {tmp_path}"}
    (tmp_path / "run.json").write_text('{"dataset": "eth_ucy"}')
    assert training_plan_variation(run_dir=tmp_path) is None
    assert training_plan_variation() is None


@pytest.fixture
def recording(tmp_path, builtin_plugins_only):
    builtin_plugins_only.register(FakePredictorsPlugin(), "whatif-validation-test")
    path = tmp_path / "SYN_test00_NO30.npy"
    np.save(path, simulate_drive(3, duration_s=60.0, lead_speed_mph=30.0, traffic=False).recording())
    return path


def test_whatif_json_gives_each_candidate_its_no_reaction_reference(recording):
    import json

    result = run(
        "--predictor", "lagged-plan", "--recording", str(recording), "--frame", str(FRAME), "--horizon", "3s",
        "--shift-lateral", "0", "--shift-lateral", "3", "--samples", "4", "--json",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["no_reaction_from"] == "recorded" and report["training_plan_variation"] is None
    recorded, unshifted, shifted = report["candidates"]
    assert recorded["no_reaction"] == pytest.approx(recorded["measures"]) and recorded["outside_training"] is None
    assert unshifted["no_reaction"] == pytest.approx(recorded["measures"])
    # The lagged-plan predictor moves with the plan, the no-reaction reference does not: about 2-3 ft more deviation.
    assert shifted["no_reaction"]["lateral_deviation_ft"] > recorded["measures"]["lateral_deviation_ft"] + 1.5
    assert shifted["measures"]["lateral_deviation_ft"] == pytest.approx(recorded["measures"]["lateral_deviation_ft"], abs=0.5)


def test_optimise_json_gives_each_searched_candidate_its_no_reaction_reference(recording):
    import json

    result = run(
        "--predictor", "lagged-plan", "--recording", str(recording), "--frame", str(FRAME), "--horizon", "3s",
        "--optimise", "--grid", "shift-lateral=-2:2:3", "--samples", "4", "--json",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    left, unshifted, right = report["candidates"]
    assert report["no_reaction_from"] == "recorded" and unshifted["no_reaction"] == pytest.approx(report["recorded"]["measures"])
    assert left["no_reaction"]["lateral_deviation_ft"] > unshifted["no_reaction"]["lateral_deviation_ft"] + 1.0
    assert right["outside_training"] is None
