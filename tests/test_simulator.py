"""The synthetic simulator: varied lead plans, an ego that reacts, and re-simulation under an edited plan."""

from __future__ import annotations

import numpy as np
import pytest

from followme_core import LeadPlan, OptionError
from followme_core.api import open_dataset
from followme_plugins.datasets.simulator.drive import project_to_lane, simulate_drive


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


def test_a_slower_lead_slows_the_ego_and_a_shifted_path_moves_it(varied):
    dataset, batch = varied
    along_change, lateral_change = [], []
    for i in range(0, len(batch), max(len(batch) // 8, 1)):
        source, start = batch.sources[i], int(batch.start_frames[i])
        plan = batch.lead_plan.select(np.array([i]))
        original = dataset.simulate_window(source, start, 50, plan)
        slower = dataset.simulate_window(source, start, 50, retimed(plan, batch.last_ego_position[i : i + 1], 0.5))
        shifted = dataset.simulate_window(source, start, 50, retimed(plan, batch.last_ego_position[i : i + 1], 1.0, 3.0))
        travelled = np.linalg.norm(original[-1] - batch.last_ego_position[i])
        along_change.append(np.linalg.norm(slower[-1] - batch.last_ego_position[i]) - travelled)
        direction = original[-1] - original[-5]
        left = np.array([-direction[1], direction[0]]) / max(np.linalg.norm(direction), 1e-9)
        lateral_change.append(float((shifted[-1] - original[-1]) @ left) if np.linalg.norm(direction) > 1.0 else 3.0)
    assert max(along_change) <= 1e-6 and np.mean(along_change) < -5.0
    assert np.median(lateral_change) == pytest.approx(3.0, abs=1.0)


def test_simulate_window_refuses_an_unknown_window_or_a_plan_of_another_horizon(varied):
    dataset, batch = varied
    with pytest.raises(OptionError, match="not a recording"):
        dataset.simulate_window("nope.npy", 0, 50)
    with pytest.raises(OptionError, match="horizon is 30"):
        dataset.simulate_window(batch.sources[0], int(batch.start_frames[0]), 30, batch.lead_plan.select(np.array([0])))
