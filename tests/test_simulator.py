"""The synthetic simulator: varied lead plans, an ego that reacts, and re-simulation under an edited plan."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from followme_core import LeadPlan, OptionError
from followme_core.api import open_dataset
from followme_core.plan_edits import find_turns, scale_turn_radius
from followme_core.whatif import following_measures
from followme_plugins.datasets.simulator.drive import project_to_lane, simulate_drive
from followme_plugins.datasets.simulator.roads import Path2D
from followme_plugins.datasets.simulator.steering import pursue


@pytest.fixture(scope="module")
def varied():
    dataset = open_dataset("synthetic-plans", num_recordings=(1, 1, 2), duration_s=60.0)
    return dataset, dataset.windows("test", "5s").batch


def speeds(xy: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(xy, axis=0), axis=-1) * 10


def test_varied_plans_change_speed_stop_and_leave_the_lane_centre():
    steady = simulate_drive((0, 2, 1), 90.0, 40.0, plans="steady")
    drive = simulate_drive((0, 2, 1), 90.0, 40.0, plans="varied")
    assert steady.driver == drive.driver and np.array_equal(steady.path.xy, drive.path.xy)
    lead = drive.lead_xy()
    assert (speeds(lead) < 0.01).sum() >= 10  # it stands still somewhere
    assert np.percentile(speeds(lead), 90) - np.percentile(speeds(lead)[speeds(lead) > 1], 10) > 15.0
    assert np.abs(drive.program.offset).max() > 1.5
    # The ego reacts: it stops behind the lead, and drives where the lead drove (its offset follows).
    ego = drive.recording()[:, 0, :2]
    assert speeds(ego).min() < 0.3 * np.median(speeds(ego)) and np.linalg.norm(lead - ego, axis=1).min() > 20.0
    _, ego_offset = project_to_lane(drive.path, ego[::10])
    lead_offset_there = drive.program.offset_at(drive.path, drive.ego_s[::10])
    assert np.corrcoef(ego_offset, lead_offset_there)[0, 1] > 0.8


@pytest.mark.parametrize("name", ["synthetic", "synthetic-plans"])
def test_the_recorded_plan_reproduces_the_window_exactly(name):
    dataset = open_dataset(name, num_recordings=(1, 1, 2), duration_s=60.0)
    batch = dataset.windows("test", "5s").batch
    for i in range(0, len(batch), max(len(batch) // 6, 1)):
        source, start = batch.sources[i], int(batch.start_frames[i])
        assert np.array_equal(dataset.simulate_window(source, start, 50), batch.future[i])
        assert np.array_equal(dataset.simulate_window(source, start, 50, batch.lead_plan.select(np.array([i]))), batch.future[i])


def retimed(plan: LeadPlan, start: np.ndarray, factor: float, shift_left_ft: float = 0.0) -> LeadPlan:
    """``plan`` with the lead driving ``factor`` times as far from frame 0 on, and ``shift_left_ft`` feet to its left."""
    arc = plan.along(start)[0]
    xy = plan.positions[0]
    now = plan.frame_index(0)
    target = arc.copy()
    target[now:] = arc[now] + factor * (arc[now:] - arc[now])
    order = np.flatnonzero(np.diff(arc, prepend=-np.inf) > 1e-9)
    new = np.stack([np.interp(target, arc[order], xy[order, k]) for k in range(2)], axis=-1)
    heading = np.gradient(new, axis=0)
    norm = np.linalg.norm(heading, axis=-1, keepdims=True)
    left = np.stack([-heading[:, 1], heading[:, 0]], axis=-1) / np.where(norm > 1e-9, norm, 1.0)
    new = np.where(plan.valid[0][:, None], new + shift_left_ft * left, new)
    return LeadPlan(new[None], plan.valid, plan.first_frame, plan.frame_rate)


def shift_at_the_end(drive, batch, i: int, shift_left_ft: float) -> float | None:
    """How far left (ft) the re-simulated ego of window ``i`` ends when its lead's plan is shifted ``shift_left_ft``
    left; None where the ego barely moves (no direction to measure across)."""
    plan = batch.lead_plan.select(np.array([i]))
    last_frame = int(batch.start_frames[i]) + batch.obs.shape[1] - 1
    original = drive.resimulate(last_frame, plan)
    shifted = drive.resimulate(last_frame, retimed(plan, batch.last_ego_position[i : i + 1], 1.0, shift_left_ft))
    direction = original[-1] - original[-5]
    if np.linalg.norm(direction) < 1.0:
        return None
    left = np.array([-direction[1], direction[0]]) / np.linalg.norm(direction)
    return float((shifted[-1] - original[-1]) @ left)


def test_a_slower_lead_slows_the_ego_and_a_shifted_path_moves_it_partly(varied):
    dataset, batch = varied
    along_change, lateral_change, followed = [], [], []
    for i in range(0, len(batch), max(len(batch) // 8, 1)):
        source, start = batch.sources[i], int(batch.start_frames[i])
        plan = batch.lead_plan.select(np.array([i]))
        original = dataset.simulate_window(source, start, 50, plan)
        slower = dataset.simulate_window(source, start, 50, retimed(plan, batch.last_ego_position[i : i + 1], 0.5))
        travelled = np.linalg.norm(original[-1] - batch.last_ego_position[i])
        along_change.append(np.linalg.norm(slower[-1] - batch.last_ego_position[i]) - travelled)
        drive = dataset.drives("test")[source]
        change = shift_at_the_end(drive, batch, i, 3.0)
        if change is not None:
            lateral_change.append(change)
            followed.append(3.0 * (1.0 - drive.driver.lane_keeping))
    assert max(along_change) <= 1e-6 and np.mean(along_change) < -5.0
    # A lane-keeping driver follows the lead's shift only partly: towards it, by less than all of it.
    assert 0.3 < np.median(lateral_change) < 2.7 and max(lateral_change) < 3.0
    assert np.median(np.abs(np.array(lateral_change) - followed)) < 0.3


def test_a_driver_who_keeps_no_lane_of_its_own_follows_the_whole_shift(varied):
    dataset, batch = varied
    changes = []
    for i in range(0, len(batch), max(len(batch) // 8, 1)):
        drive = dataset.drives("test")[batch.sources[i]]
        change = shift_at_the_end(replace(drive, driver=replace(drive.driver, lane_keeping=0.0)), batch, i, 3.0)
        if change is not None:
            changes.append(change)
    assert len(changes) >= 4 and np.median(changes) == pytest.approx(3.0, abs=0.3)


def test_a_turn_edited_where_the_lead_has_already_driven_it_changes_the_re_simulated_ego():
    # The plan starts where the lead passed the ego, so a turn can lie wholly in its frames before 0: the ego has it ahead.
    dataset = open_dataset("synthetic-plans", num_recordings=(1, 1, 1))
    batch = dataset.windows("test", "8s").batch
    frames = np.arange(batch.lead_plan.first_frame, batch.pred_len + 1)
    for i in range(len(batch)):
        plan = batch.lead_plan.select(np.array([i]))
        if not find_turns(plan.positions[0, plan.valid[0]]):
            continue
        tighter = scale_turn_radius(plan, 0.7)
        moved = np.linalg.norm(tighter.positions[0] - plan.positions[0], axis=-1)
        if moved[frames >= 0].max() < 1e-6 and moved.max() > 3.0:
            break
    else:
        pytest.fail("no window whose lead completed a turn before frame 0")
    source, start, last = batch.sources[i], int(batch.start_frames[i]), batch.last_ego_position[i : i + 1]
    original = dataset.simulate_window(source, start, batch.pred_len, plan)
    edited = dataset.simulate_window(source, start, batch.pred_len, tighter)
    assert np.linalg.norm(edited - original, axis=-1).max() > 2.0
    # It steers towards the tighter line: nearer the edited plan's path than the original ego.
    deviation = [following_measures(ego[None, None], tighter, last)["lateral_deviation_ft"][0] for ego in (original, edited)]
    assert deviation[1] < deviation[0] - 0.5, deviation


def hand_made_left_turn(radius_ft: float, straight_ft: float = 600.0) -> Path2D:
    """A lane path sampled every foot: ``straight_ft`` east, a quarter circle of ``radius_ft`` to the left, then north."""
    turn_ft = radius_ft * np.pi / 2
    s = np.arange(0.0, 2 * straight_ft + turn_ft, 1.0)
    heading = np.clip((s - straight_ft) / radius_ft, 0.0, np.pi / 2)
    middle = (heading[1:] + heading[:-1]) / 2
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(np.stack([np.cos(middle), np.sin(middle)], axis=-1), axis=0)])
    radius = np.where((s > straight_ft) & (s < straight_ft + turn_ft), radius_ft, np.inf)
    node = np.array([[straight_ft, radius_ft]])
    return Path2D(s, xy, heading, radius, np.array([straight_ft + turn_ft / 2]), node, np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]]))


def inward_cut_ft(radius_ft: float, lookahead_ft: float) -> float:
    """How far (ft) pure pursuit of the lane centre with ``lookahead_ft`` cuts inside the hand-made left turn."""
    path = hand_made_left_turn(radius_ft)
    track = pursue(path, np.zeros(len(path.s)), np.full(len(path.s), lookahead_ft), 0.0, path.s[-1] - 100.0)
    assert abs(track.offset[-1]) < 0.05  # back on its line after the turn
    return float(-track.offset.min())  # inside a left turn is left of the lane: a negative offset


def test_pure_pursuit_cuts_a_turn_more_with_a_longer_look_ahead_and_a_tighter_turn():
    cuts = [inward_cut_ft(80.0, lookahead) for lookahead in (10.0, 25.0, 50.0)]
    assert 0.0 < cuts[0] < cuts[1] < cuts[2], cuts
    assert inward_cut_ft(60.0, 25.0) > cuts[1] > inward_cut_ft(160.0, 25.0) > 0.0


def test_the_same_seed_gives_the_same_steering_and_re_simulation(varied):
    _, batch = varied
    first, again = (simulate_drive((0, 2, 1), 40.0, 30.0, plans="varied") for _ in range(2))
    assert first.driver == again.driver and np.array_equal(first.steering.offset, again.steering.offset)
    assert np.array_equal(first.recording(), again.recording())
    assert simulate_drive((0, 2, 2), 40.0, 30.0, plans="varied").driver.preview_s != first.driver.preview_s
    plan = retimed(batch.lead_plan.select(np.array([0])), batch.last_ego_position[:1], 1.0, 2.0)
    assert np.array_equal(first.resimulate(200, plan), again.resimulate(200, plan))


def test_simulate_window_refuses_an_unknown_window_or_a_plan_of_another_horizon(varied):
    dataset, batch = varied
    with pytest.raises(OptionError, match="not a recording"):
        dataset.simulate_window("nope.npy", 0, 50)
    with pytest.raises(OptionError, match="horizon is 30"):
        dataset.simulate_window(batch.sources[0], int(batch.start_frames[0]), 30, batch.lead_plan.select(np.array([0])))


def test_a_drive_whose_lead_starts_faster_than_the_driver_likes_still_simulates():
    """Varied plans can start the lead above the ego's desired speed, where IDM has no steady gap: the ego
    then starts at START_SPEED_RATIO of its desired speed, behind the steady gap at that speed."""
    from followme_plugins.datasets.simulator.driving import START_SPEED_RATIO

    drive = simulate_drive((0, 2, 9), 90.0, 40.0, plans="varied")  # test recording 9 of synthetic-plans: its lead starts at 1.04 x
    assert drive.lead_v[0] > drive.driver.desired_speed
    assert drive.ego_v[0] == pytest.approx(START_SPEED_RATIO * drive.driver.desired_speed)
    assert np.isfinite(drive.ego_s).all() and (drive.lead_s - drive.ego_s > 0).all()
