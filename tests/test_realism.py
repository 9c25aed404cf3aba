"""Realism against real drivers (followme_core.simulation.realism, placement): the frozen definition,
the ceiling and floor on one footing, validation that can fail, placement, subsets, intervals, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from followme_core.errors import DataError, OptionError
from followme_core.simulation import realism as R
from followme_core.simulation.placement import frame_shift, place_route, timing_spread

FRAME_RATE = 10.0


# --- a synthetic route: straight, a left turn, straight; drivers follow the lead's path with their own time gap


def route_lead(frames: int = 900, stand: int = 20) -> np.ndarray:
    """``[frames, 2]`` the lead: stands ``stand`` frames, drives 44 ft/s east, slows to 25 ft/s through a
    left turn of radius 80 ft around 1600 ft, then 44 ft/s north."""
    speed = np.where((np.arange(frames) > 330) & (np.arange(frames) < 420), 25.0, 44.0)
    speed[:stand] = 0.0
    s = np.concatenate([[0.0], np.cumsum(speed[1:] / FRAME_RATE)])
    return _along(s)


def _along(s: np.ndarray) -> np.ndarray:
    """Points at arc length ``s`` on the route: east to x = 1400, a quarter circle (r = 80) left, then north."""
    straight, radius = 1400.0, 80.0
    quarter = radius * np.pi / 2
    out = np.empty((len(s), 2))
    first = s <= straight
    out[first] = np.stack([s[first], np.zeros(first.sum())], -1)
    turn = (s > straight) & (s <= straight + quarter)
    angle = (s[turn] - straight) / radius
    out[turn] = np.stack([straight + radius * np.sin(angle), radius * (1 - np.cos(angle))], -1)
    last = s > straight + quarter
    out[last] = np.stack([np.full(last.sum(), straight + radius), radius + s[last] - straight - quarter], -1)
    return out


def follower(lead: np.ndarray, delay_frames: int, lateral_ft: float = 0.0) -> np.ndarray:
    """A driver on the lead's path ``delay_frames`` behind it (standing at the lead's first place before),
    ``lateral_ft`` to the left of it on the straights (a constant offset in the map's y on the first one)."""
    index = np.clip(np.arange(len(lead)) - delay_frames, 0, None)
    ego = lead[index].copy() - np.array([[40.0, 0.0]]) * (np.arange(len(lead)) < delay_frames)[:, None]
    ego[:, 1] += lateral_ft
    return ego


def recording(ego: np.ndarray, lead: np.ndarray) -> np.ndarray:
    out = np.zeros((len(ego), 2, 5))
    out[:, 0, :2], out[:, 1, :2] = ego, lead
    out[:, 0, 2] = out[:, 1, 3] = 1.0
    return out


def real_group(delays: tuple[int, ...] = (28, 32, 36, 40, 44), lateral: tuple[float, ...] = (0.0, 0.5, -0.5, 1.0, -1.0)) -> R.RealDrivers:
    lead = route_lead()
    recordings = {f"driver{i}": recording(follower(lead, d, x), lead) for i, (d, x) in enumerate(zip(delays, lateral))}
    return R.real_drivers(recordings, {name: "synthetic" for name in recordings}, FRAME_RATE)


def placed(name: str, ego: np.ndarray, real: R.RealDrivers, first: int) -> R.PlacedTraces:
    """Simulated traces ``ego [D, T, 2]`` over the whole recording ``name``, scored from ``first`` on."""
    rec = real.recordings[name]
    progress = real.placements[real.conditions[name]].lead_progress_ft[name]
    return R.place_traces(name, ego, rec[:, 1, :2], None, progress, np.arange(len(rec)) >= first, FRAME_RATE)


FIRST = 10 + R.settle_frames(FRAME_RATE)


# --- the frozen definition


def test_the_definition_is_frozen():
    """Changing a bin, the stretch, the settling, the pseudocount, an event or a weight must fail here."""
    assert (R.STRETCH_FT, R.SETTLE_S, R.PSEUDOCOUNT) == (250.0, 10.0, 0.1)
    assert {k: (b.low, b.high, b.count) for k, b in R.FRAME_FEATURES.items()} == {
        "speed_ft_s": (0.0, 90.0, 30),
        "accel_ft_s2": (-15.0, 15.0, 30),
        "jerk_ft_s3": (-30.0, 30.0, 30),
        "yaw_rate_rad_s": (-0.6, 0.6, 24),
        "time_gap_s": (0.0, 15.0, 30),
        "gap_along_path_ft": (0.0, 600.0, 30),
        "lateral_offset_ft": (-12.0, 12.0, 24),
        "nearest_other_ft": (0.0, 300.0, 30),
    }
    assert R.EVENTS == {"collision": "trace", "lane_exit": "stretch"}
    assert R.WEIGHTS == {
        "speed_ft_s": 0.10,
        "accel_ft_s2": 0.10,
        "jerk_ft_s3": 0.05,
        "yaw_rate_rad_s": 0.05,
        "time_gap_s": 0.15,
        "gap_along_path_ft": 0.10,
        "lateral_offset_ft": 0.10,
        "nearest_other_ft": 0.05,
        "collision": 0.15,
        "lane_exit": 0.15,
    }
    assert math.isclose(sum(R.WEIGHTS.values()), 1.0)


def _hand_made(bin_of_frames: list[list[int]], collision: list[list[bool]], out_of_lane: list[list[bool]]) -> R.PlacedTraces:
    """D traces over 4 frames, the lead at 0, 100, 300 and 400 ft (stretches 0, 0, 1, 1); every feature's
    value at the middle of bin ``bin_of_frames[d][t]``."""
    bins = np.array(bin_of_frames)
    features = {name: b.low + (bins + 0.5) * (b.high - b.low) / b.count for name, b in R.FRAME_FEATURES.items()}
    events = {"collision": np.array(collision), "lane_exit": np.array(out_of_lane)}
    return R.PlacedTraces("hand", np.array([0.0, 100.0, 300.0, 400.0]), features, events, np.ones(bins.shape, bool))


def test_hand_made_traces_have_their_exact_scores():
    target = _hand_made([[2, 2, 2, 2]], [[False] * 4], [[False, False, True, False]])
    references = _hand_made(
        [[2, 2, 2, 2], [2, 2, 5, 5]],
        [[False, True, False, False], [False] * 4],
        [[False, False, False, True], [False] * 4],
    )
    scores = R.score(target, [(references, 1)], np.ones(4, bool))
    # Stretch 0: 4 counts in the target's bin; stretch 1: 2 of 4; each bin + 0.1; two target frames in each.
    expected = {name: math.sqrt(4.1 * 2.1) / (4 + 0.1 * b.count) for name, b in R.FRAME_FEATURES.items()}
    expected["collision"] = 1 - 1.1 / 2.2  # one of two reference traces collides; the target does not
    expected["lane_exit"] = math.sqrt((1 - 0.1 / 2.2) * (1.1 / 2.2))  # stretch 0: none of 2 leave; stretch 1: 1 of 2, the target too
    expected["meta"] = sum(R.WEIGHTS[k] * expected[k] for k in R.WEIGHTS)
    assert scores.keys() == expected.keys()
    for name, value in expected.items():
        assert scores[name] == pytest.approx(value, rel=1e-12), name
    assert scores["speed_ft_s"] == pytest.approx(0.41918287, abs=1e-8)
    assert scores["meta"] == pytest.approx(0.47795017, abs=1e-8)  # 0.55 x 0.41918 + 0.15 x 0.45848 + 0.15 x 0.5 + 0.15 x 0.69085
    # Two copies of the references: the counts double, the pseudocount does not.
    doubled = R.score(target, [(references, 2)], np.ones(4, bool))
    assert doubled["speed_ft_s"] == pytest.approx(math.sqrt(8.1 * 4.1) / (8 + 3.0), rel=1e-12)


def test_values_out_of_range_fall_in_the_end_bins_and_nan_or_inf_in_none():
    bins = R.Bins(0.0, 10.0, 5)
    assert bins.index(np.array([-3.0, 0.0, 9.99, 10.0, 50.0, np.inf, np.nan])).tolist() == [0, 0, 4, 4, 4, -1, -1]


def test_a_feature_without_values_is_left_out_of_the_meta_score():
    """No other vehicle (no traffic): nearest_other_ft is inf everywhere, unscored, and the meta score the
    weighted mean of the others."""
    target = _hand_made([[2, 2, 2, 2]], [[False] * 4], [[False] * 4])
    references = _hand_made([[2, 2, 2, 2], [2, 2, 5, 5]], [[False] * 4] * 2, [[False] * 4] * 2)
    for traces in (target, references):
        traces.features["nearest_other_ft"][:] = np.inf
    scores = R.score(target, [(references, 1)], np.ones(4, bool))
    assert math.isnan(scores["nearest_other_ft"])
    kept = {k: w for k, w in R.WEIGHTS.items() if k != "nearest_other_ft"}
    assert scores["meta"] == pytest.approx(sum(w * scores[k] for k, w in kept.items()) / sum(kept.values()), rel=1e-12)


# --- references on one footing; validation that can fail


def test_identical_drivers_reach_a_ceiling_near_one():
    """Below 1 only by each driver's own variation within a stretch of route (its speed and gap change there)."""
    real = real_group(delays=(30,) * 5, lateral=(0.0,) * 5)
    result = R.score_recording(real.traces["driver0"], [real.traces[f"driver{i}"] for i in range(1, 5)], None, "synthetic", FIRST)
    assert result.references == 4
    assert result.ceiling["meta"] > 0.85
    assert result.floor["meta"] == pytest.approx(result.ceiling["meta"], abs=1e-3)  # no spread to miss
    spread = real_group()
    others = [spread.traces[f"driver{i}"] for i in range(1, 5)]
    assert R.score_recording(spread.traces["driver0"], others, None, "synthetic", FIRST).ceiling["meta"] < result.ceiling["meta"] - 0.05


def test_the_simulator_equal_to_the_other_drivers_scores_the_ceiling():
    real = real_group()
    others = [real.traces[f"driver{i}"] for i in range(1, 5)]
    ego = np.stack([real.recordings[f"driver{i}"][:, 0, :2] for i in range(1, 5)])
    result = R.score_recording(real.traces["driver0"], others, placed("driver0", ego, real, FIRST), "synthetic", FIRST)
    assert math.isnan(result.ceiling["nearest_other_ft"])  # no traffic: not scored
    for name in R.SCORE_NAMES:
        assert result.simulator[name] == pytest.approx(result.ceiling[name], rel=1e-9, nan_ok=True), name
    assert result.ceiling["meta"] > result.floor["meta"]
    assert R.normalised(result.simulator["meta"], result.ceiling["meta"], result.floor["meta"]) == pytest.approx(1.0)


def test_a_simulator_that_ignores_the_lead_scores_below_one_that_follows():
    real = real_group()
    lead = real.recordings["driver0"][:, 1, :2]
    rng = np.random.default_rng(0)
    follows = np.stack([follower(lead, int(d), x) for d, x in zip(rng.integers(28, 45, 8), rng.normal(0, 0.7, 8))])
    start = real.recordings["driver0"][:, 0, :2]
    velocity = start[FIRST] - start[FIRST - 1]
    straight_on = start[None].repeat(8, 0)  # constant velocity from the warm start: it never slows or turns
    straight_on[:, 10:] = start[9] + np.arange(1, len(start) - 9)[:, None] * np.where(np.linalg.norm(velocity) > 0, velocity, [4.4, 0.0])
    others = [real.traces[f"driver{i}"] for i in range(1, 5)]
    good = R.score_recording(real.traces["driver0"], others, placed("driver0", follows, real, FIRST), "synthetic", FIRST)
    bad = R.score_recording(real.traces["driver0"], others, placed("driver0", straight_on, real, FIRST), "synthetic", FIRST)
    assert good.simulator["meta"] > bad.simulator["meta"] + 0.1
    assert bad.simulator["meta"] < good.floor["meta"]
    for name in ("time_gap_s", "lateral_offset_ft", "speed_ft_s"):
        assert good.simulator[name] > bad.simulator[name], name


def test_replay_re_places_the_other_drivers_on_this_lead():
    lead = route_lead()
    # The same drivers, recorded from a lead 30 frames later into its standing start: placement shifts them back.
    late = np.concatenate([lead[:1].repeat(30, 0), lead])[: len(lead)]
    recordings = {
        "a": recording(follower(lead, 30), lead),
        "b": recording(follower(late, 30), late),
        "c": recording(follower(lead, 36), lead),
    }
    real = R.real_drivers(recordings, dict.fromkeys(recordings, "synthetic"), FRAME_RATE)
    assert (
        frame_shift(real.placements["synthetic"].lead_progress_ft["b"], real.placements["synthetic"].lead_progress_ft["a"], FRAME_RATE)
        == 30
    )
    traces, first = R.replay_rollouts("a", real)
    assert first == FIRST and traces.drivers == 2
    np.testing.assert_allclose(traces.features["speed_ft_s"][0, 60:-60], real.traces["a"].features["speed_ft_s"][0, 60:-60], atol=1e-9)


# --- placement


def test_placement_recovers_each_recordings_offset_on_a_shifted_route():
    s = np.concatenate([[0.0], np.cumsum(np.full(899, 4.4))])
    offsets = {"early": 0.0, "mid": 120.0, "late": 370.0}
    leads = {name: _along(s + offset) for name, offset in offsets.items()}
    placement = place_route(leads, FRAME_RATE)
    assert placement.reference == "early"
    for name, offset in offsets.items():
        assert placement.offsets_ft[name] == pytest.approx(offset, abs=0.5)
        np.testing.assert_allclose(placement.lead_progress_ft[name], s + offset, atol=0.5)
    assert placement.timing_spread_s < 0.05


def test_placement_refuses_leads_whose_timing_disagrees():
    s = np.concatenate([[0.0], np.cumsum(np.full(899, 4.4))])
    slow = np.concatenate([[0.0], np.cumsum(np.full(899, 4.0))])
    leads = {"a": _along(s), "b": _along(slow)}
    assert timing_spread({"a": s, "b": slow}, FRAME_RATE) > 5
    with pytest.raises(DataError, match="timing along the route differs by") as caught:
        place_route(leads, FRAME_RATE)
    assert "\n" not in str(caught.value)


# --- subsets, intervals


def test_rollout_subsets_have_the_ceilings_size():
    every = R.rollout_subsets(5, 3, 100, seed=0)
    assert len(every) == math.comb(5, 3) and len({tuple(s) for s in every}) == 10
    drawn = R.rollout_subsets(16, 5, 8, seed=3)
    assert len(drawn) == 8 and all(len(set(s)) == 5 and s.max() < 16 for s in drawn)
    assert [s.tolist() for s in drawn] == [s.tolist() for s in R.rollout_subsets(16, 5, 8, seed=3)]
    with pytest.raises(OptionError, match="fewer than the R = 6 real drivers"):
        R.rollout_subsets(4, 6, 8, seed=0)


def test_the_simulator_is_scored_with_r_rollouts_averaged_over_subsets():
    real = real_group()
    lead = real.recordings["driver0"][:, 1, :2]
    ego = np.stack([follower(lead, d) for d in (26, 30, 34, 38, 42, 46)])
    sim = placed("driver0", ego, real, FIRST)
    others = [real.traces[f"driver{i}"] for i in range(1, 4)]  # R = 3
    result = R.score_recording(real.traces["driver0"], others, sim, "synthetic", FIRST, subsets=100)
    target = real.traces["driver0"].scored_from(FIRST)
    frames = R.scored_frames(target, others)
    by_hand = np.mean([R.score(target, [(sim.rows(s), 1)], frames)["meta"] for s in R.rollout_subsets(6, 3, 100, 0)])
    assert result.references == 3 and result.simulator["meta"] == pytest.approx(by_hand, rel=1e-12)


def test_bootstrap_intervals_repeat_per_seed():
    rng = np.random.default_rng(0)

    def fake(i: int) -> R.RecordingRealism:
        values = lambda base: {name: base + rng.uniform(0, 0.1) for name in R.SCORE_NAMES}  # noqa: E731
        return R.RecordingRealism(f"r{i}", "c", 4, 100, values(0.5), values(0.7), values(0.3))

    recordings = [fake(i) for i in range(12)]
    one, again, other = (R.summarise(recordings, 500, seed) for seed in (1, 1, 2))
    assert one.normalised["meta"] == again.normalised["meta"]
    assert one.normalised["meta"].value == other.normalised["meta"].value
    assert (one.normalised["meta"].low, one.normalised["meta"].high) != (other.normalised["meta"].low, other.normalised["meta"].high)
    assert one.ceiling["meta"].low < one.ceiling["meta"].value < one.ceiling["meta"].high


# --- one-line errors


def test_no_other_driver_of_the_condition_is_one_line():
    real = real_group()
    with pytest.raises(DataError, match="no other real driver of its route and condition") as caught:
        R.score_recording(real.traces["driver0"], [], None, "synthetic", FIRST)
    assert "\n" not in str(caught.value)
    alone = R.real_drivers({"solo": real.recordings["driver0"]}, {"solo": "synthetic"}, FRAME_RATE)
    with pytest.raises(DataError, match="no other real driver"):
        R.replay_rollouts("solo", alone)


def test_traces_too_short_are_one_line():
    real = real_group()
    others = [real.traces["driver1"]]
    with pytest.raises(DataError, match="no frame left to score") as caught:
        R.score_recording(real.traces["driver0"], others, None, "synthetic", len(real.recordings["driver0"]) + 5)
    assert "\n" not in str(caught.value)
    with pytest.raises(DataError, match="too short for central differences"):
        R.place_traces("x", np.zeros((1, 2, 2)), np.zeros((2, 2)), None, np.zeros(2), True, FRAME_RATE)


# --- the real drivers


@pytest.mark.real_data
@pytest.mark.slow
def test_real_drivers_placement_and_paired_speed_effect(real_data):
    from followme_core import api

    facts = api.real_driver_facts(real_data)
    for condition in facts["placement"].values():
        assert 0 <= min(condition["offsets_ft"].values()) and max(condition["offsets_ft"].values()) < 400
        assert condition["timing_spread_s"] < 2.5
    effect = facts["speed_effect"]
    assert len(effect["participants"]) == 12
    time_gap, distance = effect["measures"]["time_gap_s"], effect["measures"]["distance_gap_ft"]
    assert time_gap["high"] < 0 and time_gap["negative"] == 12  # shorter at 40 mph for every participant
    assert distance["low"] > 0
    assert all(0.3 < c["sd"] < 2.0 for c in facts["time_gap_spread"].values())


@pytest.mark.real_data
@pytest.mark.slow
def test_real_recordings_replay_reaches_the_ceiling_and_ignoring_the_lead_does_not(real_data):
    from followme_core import api

    name = "PID15_NSF_CPS_NO30_LR_20210520102144"
    replay = api.realism(baseline="replay", split="test", data_dir=real_data, recordings=[name], resamples=50)
    row = replay["recordings"][0]
    assert row["references"] == 7 and row["simulator"]["meta"] == pytest.approx(row["ceiling"]["meta"], abs=0.02)
    ignores = api.realism(baseline="constant-velocity", split="test", data_dir=real_data, recordings=[name], drivers=7, resamples=50)
    assert ignores["recordings"][0]["simulator"]["meta"] < row["floor"]["meta"] < row["ceiling"]["meta"]
    assert ignores["summary"]["meta"]["ceiling"] == replay["summary"]["meta"]["ceiling"]  # the same real drivers, whatever simulates


def test_the_command_wants_exactly_one_simulator_in_one_line():
    from click.testing import CliRunner

    from followme_cli.main import cli

    for arguments in ([], ["--baseline", "idm", "--model", "x.onnx"], ["--facts", "--baseline", "idm"]):
        result = CliRunner().invoke(cli, ["realism", *arguments])
        assert result.exit_code == 2, result.output
        assert len(result.output.strip().splitlines()[-1]) > 0 and "Traceback" not in result.output
    assert "not one of" in CliRunner().invoke(cli, ["realism", "--baseline", "nope"]).output


def test_realism_is_torch_free():
    from tests.helpers import assert_runs_without

    assert_runs_without(("torch", "matplotlib", "onnx"), "import followme_core.simulation.realism, followme_cli.realism")
