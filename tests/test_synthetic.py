"""The synthetic data set: well-formed, deterministic, a plausible lead-following scene, fast."""

from __future__ import annotations

import time

import numpy as np
import pytest

from followme_core.api import open_dataset
from followme_core.errors import OptionError
from followme_core.data.recordings import check_recording
from followme_plugins.datasets.simulator.drive import simulate_drive
from followme_plugins.datasets.simulator.roads import BLOCK_FT, LANE_FT, near_intersection
from followme_plugins.datasets.synthetic import SyntheticDataset

SEEDS = range(8)


@pytest.fixture(scope="module")
def recordings() -> list[np.ndarray]:
    return [simulate_drive(seed, 90.0, (30, 40)[seed % 2], traffic=seed % 3 != 0).recording() for seed in SEEDS]


def heading_change_deg(xy: np.ndarray) -> np.ndarray:
    """Per-frame change of the direction of travel, in degrees."""
    step = np.diff(xy, axis=0)
    return np.degrees(np.diff(np.unwrap(np.arctan2(step[:, 1], step[:, 0]))))


def test_recordings_have_the_real_layout(recordings):
    for seed, recording in zip(SEEDS, recordings):
        check_recording(recording, f"seed {seed}")
        assert recording.dtype == np.float64 and recording.shape[0] == 900
        assert (recording.shape[1] == 2) == (seed % 3 == 0)
        assert (recording[:, 2:, 4] == 1).all()


def test_others_are_sorted_by_distance_to_the_ego(recordings):
    recording = recordings[1]
    distance = np.linalg.norm(recording[:, 2:, :2] - recording[:, :1, :2], axis=-1)
    assert (np.diff(distance, axis=1) >= 0).all()


def test_same_seed_same_recording_other_seed_differs():
    assert np.array_equal(simulate_drive(5, 20.0).recording(), simulate_drive(5, 20.0).recording())
    assert not np.array_equal(simulate_drive(5, 20.0).recording(), simulate_drive(6, 20.0).recording())


def test_lead_cruises_at_its_speed_and_slows_for_turns(recordings):
    for seed, recording in zip(SEEDS, recordings):
        speed = np.linalg.norm(np.diff(recording[:, 1, :2], axis=0), axis=1) * 10
        cruise = (44.0, 58.67)[seed % 2]
        assert np.median(speed) == pytest.approx(cruise, abs=0.1)
        assert 15.0 < speed.min() < 0.8 * cruise


def test_routes_turn_both_ways_and_cross_straight(recordings):
    turns = {"left": 0, "right": 0}
    for recording in recordings:
        change = heading_change_deg(recording[:, 1, :2])
        turns["left"] += int((change > 0.5).any())
        turns["right"] += int((change < -0.5).any())
        # Off intersections the lead keeps to the right lane of a grid road.
        lead = recording[:, 1, :2]
        off_road_centre = np.abs(lead - BLOCK_FT * np.round(lead / BLOCK_FT)).min(axis=1)
        away = ~near_intersection(lead, radius_ft=150.0)
        assert np.allclose(off_road_centre[away], LANE_FT, atol=0.01)
    assert turns["left"] > 0 and turns["right"] > 0


def test_ego_follows_the_lead_along_its_path_without_colliding(recordings):
    for recording in recordings:
        ego, lead = recording[:, 0, :2], recording[:, 1, :2]
        gap = np.linalg.norm(lead - ego, axis=1)
        assert gap.min() > 50.0 and 120.0 < np.median(gap) < 500.0
        # Each ego position lies on the lead's earlier path: it drives behind, in the lead's lane.
        distance = np.linalg.norm(ego[:, None] - lead[None], axis=-1)
        distance[np.triu_indices(len(ego), 1)] = np.inf
        nearest = distance.argmin(axis=1)
        assert distance.min(axis=1)[100:].max() < 6.0
        time_behind = (np.arange(len(ego)) - nearest)[100:] / 10
        assert 2.0 < np.median(time_behind) < 12.0


def test_ego_speed_is_smooth_and_plausible(recordings):
    speed = np.linalg.norm(np.diff(recordings[0][:, 0, :2], axis=0), axis=1) * 10
    assert 10.0 < speed.min() and speed.max() < 80.0
    assert np.percentile(np.abs(np.diff(speed)) * 10, 99) < 10.0


def test_windows_build_with_the_protocol_and_report_the_filter():
    dataset = SyntheticDataset(num_recordings=(2, 1, 1), duration_s=60.0)
    windows = dataset.windows("test", "5s")
    report = windows.report
    assert report.candidates == len(range(0, 600 - 50 - 10, 10))
    assert 0 < report.removed["intersections"] < report.candidates
    assert len(windows.batch) == report.kept
    assert windows.protocol["pred_len"] == 50 and windows.protocol["filter"] == "intersections"
    assert windows.batch.future.shape == (report.kept, 50, 2)
    every = SyntheticDataset(windows="all", num_recordings=(2, 1, 1), duration_s=60.0).windows("test", "5s")
    assert len(every.batch) == report.candidates and every.report.removed == {}


def test_splits_are_disjoint_and_info_counts_windows():
    dataset = SyntheticDataset()
    first = {split: dataset.recordings(split)[0][1] for split in dataset.splits}
    assert not np.array_equal(first["train"], first["val"]) and not np.array_equal(first["val"], first["test"])
    info = dataset.info()
    assert [info["splits"][s]["files"] for s in dataset.splits] == [6, 2, 3]
    for split in dataset.splits:
        for horizon, report in info["splits"][split]["windows"].items():
            assert report["kept"] == len(dataset.windows(split, horizon).batch) > 0


def test_created_through_the_registry_with_the_cli_options():
    dataset = open_dataset("synthetic", data_dir=None, cache_dir=None, windows="all", skip_bad_files=False)
    assert isinstance(dataset, SyntheticDataset) and dataset.window_mode == "all"
    with pytest.raises(OptionError, match="windows"):
        SyntheticDataset(windows="some")
    with pytest.raises(OptionError, match="split"):
        dataset.recordings("dev")


def test_a_default_data_set_is_fast():
    started = time.perf_counter()
    SyntheticDataset().info()
    assert time.perf_counter() - started < 2.0
