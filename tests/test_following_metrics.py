"""The metrics of following, each on a hand-computed case, and how metrics get (or are refused) the batch context."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core import Batch, LeadPlan, MetricContext, OptionError, ShapeError, VehicleClass
from followme_core.geometry import project_onto_path
from followme_core.scoring.evaluation import evaluate
from followme_core.testing import following_batch
from followme_plugins.metrics.along_track import AlongTrackError, along_track_error
from followme_plugins.metrics.cross_track import CrossTrackError, cross_track_error
from followme_plugins.metrics.lateral_deviation import LateralDeviation, crps, lateral_deviation, lateral_offsets
from followme_plugins.metrics.miss_rate import MissRate, miss_rate
from followme_plugins.metrics.time_gap import TimeGapError, time_gap, time_gap_error
from followme_plugins.metrics.within_car_length import WithinCarLength, within_car_length
from tests.test_hooks import Count


def ego_observed_at(*last_positions):
    """A context whose windows' ego was last observed at ``last_positions`` (feet)."""
    obs = np.zeros((len(last_positions), 3, 2, 2))
    obs[:, -1, 0] = last_positions
    return MetricContext(obs=obs, classes=np.array([[VehicleClass.EGO, VehicleClass.LEAD]] * len(last_positions)))


def lead_plan_along_x(xs, first_frame, valid=None):
    """One window's plan: the lead on the x axis at ``xs`` (feet), one per frame from ``first_frame``, 10 Hz."""
    positions = np.stack([np.asarray(xs, float), np.zeros(len(xs))], axis=-1)[None]
    return LeadPlan(positions, np.ones((1, len(xs)), bool) if valid is None else np.asarray(valid)[None], first_frame, 10.0)


def test_along_and_cross_track_errors_of_the_best_sample_on_a_straight_and_a_turn():
    truth = np.array([[[10.0, 0.0], [20.0, 0.0]], [[10.0, 0.0], [10.0, 10.0]]])  # straight; then a left turn at (10, 0)
    best = np.array([[[12.0, 1.0], [19.0, -3.0]], [[10.0, 0.0], [12.0, 10.0]]])
    samples = np.stack([best, best + 100.0], axis=1)  # the second sample is far: the best is the first
    last = np.zeros((2, 2))
    # Straight: errors (2, 1) and (-1, -3) along x. Turn: step 1 heads +y, its error (2, 0) is all across (to the right).
    np.testing.assert_allclose(along_track_error(samples, truth, last), [[2.0, 1.0], [0.0, 0.0]])
    np.testing.assert_allclose(cross_track_error(samples, truth, last), [[1.0, 3.0], [0.0, 2.0]])
    for metric, expected in ((AlongTrackError(), 0.75), (CrossTrackError(), 1.5)):
        metric(samples, truth, ego_observed_at((0.0, 0.0), (0.0, 0.0)))
        assert metric.compute() == pytest.approx(expected)


def test_crps_of_an_ensemble_by_hand():
    # Samples 1 and 5 against 2: E|X - y| = (1 + 3) / 2 = 2, E|X - X'| = (0 + 4 + 4 + 0) / 4 = 2: CRPS 2 - 1 = 1.
    assert crps(np.array([[[1.0], [5.0]]]), np.array([[2.0]]))[0, 0] == pytest.approx(1.0)
    assert crps(np.array([[[3.0]]]), np.array([[2.0]]))[0, 0] == pytest.approx(1.0)  # one sample: the absolute error


def test_lateral_deviation_from_the_lead_path():
    plan = lead_plan_along_x(np.arange(-5, 4) * 10.0 + 50.0, first_frame=-5)  # the lead drives +x along y = 0
    truth = np.array([[[10.0, 2.0], [20.0, 2.0], [30.0, 2.0]]])  # 2 ft left of the lead's path
    samples = np.stack([truth + [0.0, -1.0], truth + [0.0, 3.0]], axis=1)  # 1 ft and 5 ft left
    predicted, true = lateral_offsets(samples, truth, plan)
    np.testing.assert_allclose(predicted, [[[1.0] * 3, [5.0] * 3]])
    np.testing.assert_allclose(true, [[2.0] * 3])
    right = lateral_offsets(truth[:, None] - [0.0, 5.0], truth, plan)[0]
    np.testing.assert_allclose(right, -3.0)  # 3 ft right of the path is negative
    np.testing.assert_allclose(lateral_deviation(samples, truth, plan)["crps"], 1.0)
    metric = LateralDeviation()
    metric(samples, truth, MetricContext(lead_plan=plan))
    assert metric.compute() == pytest.approx({"value": 1.0, "predicted_mean_abs": 3.0, "true_mean_abs": 2.0, "no_lead_path": 0.0})


def test_time_gap_behind_the_lead_by_hand():
    plan = lead_plan_along_x(np.arange(-5, 4) * 10.0 + 50.0, first_frame=-5)  # x = 50 + 10 f: at x the lead was at frame (x - 50) / 10
    truth = np.array([[[10.0, 0.0], [20.0, 0.0], [30.0, 0.0]]])  # frames 1..3, where the lead was at frames -4, -3, -2
    np.testing.assert_allclose(time_gap(truth, plan), 0.5)  # 0.1 s - (-0.4 s), ...
    samples = (truth - [10.0, 0.0])[:, None]  # 10 ft further behind: the lead passed there 0.1 s earlier
    np.testing.assert_allclose(time_gap_error(samples, truth, plan), 0.1)
    metric = TimeGapError()
    metric(samples, truth, MetricContext(lead_plan=plan))
    assert metric.compute() == pytest.approx({"value": 0.1, "no_lead_path": 0.0})


def test_time_gap_counts_the_first_arrival_of_a_stopped_lead_and_extrapolates_behind_the_path_start():
    # Frames -5..3; the lead waits at x = 40 during frames -1..1; frames -5 and -4 are padding (copies of x = 20).
    plan = lead_plan_along_x([20, 20, 20, 30, 40, 40, 40, 50, 60], first_frame=-5, valid=[False, False] + [True] * 7)
    at = np.array([[[40.0, 0.0], [45.0, 0.0], [10.0, 3.0]]])  # frames 1, 2, 3
    # x = 40 first reached at frame -1; x = 45 half-way from frame 1 to 2; x = 10 is 10 ft behind the path's
    # start (frame -3), which the plan's mean speed (40 ft in 0.6 s) covers in 0.15 s.
    np.testing.assert_allclose(time_gap(at, plan), [[0.1 + 0.1, 0.2 - 0.15, 0.3 + 0.3 + 0.15]])
    # Behind the start, the offset is measured from the path's first segment extended: 3 ft left.
    np.testing.assert_allclose(project_onto_path(at, plan.positions)[1], [[0.0, 0.0, 3.0]])


def test_windows_whose_lead_never_moves_are_left_out_and_counted():
    moving = lead_plan_along_x(np.arange(-5, 4) * 10.0 + 50.0, first_frame=-5)
    still = lead_plan_along_x(np.full(9, 50.0), first_frame=-5)
    plan = LeadPlan.concatenate([moving, still])
    truth = np.array([[[10.0, 0.0], [20.0, 0.0], [30.0, 0.0]]] * 2)
    samples = (truth - [10.0, 0.0])[:, None]
    assert np.isnan(time_gap_error(samples, truth, plan)[1]).all()
    for metric, value in ((TimeGapError(), 0.1), (LateralDeviation(), 0.0)):
        metric(samples, truth, MetricContext(lead_plan=plan))
        result = metric.compute()
        assert result["value"] == pytest.approx(value) and result["no_lead_path"] == 0.5, metric.name


def test_within_a_car_length_of_the_lead():
    lead = np.full((1, 3, 2), [100.0, 0.0])
    truth = np.array([[[70.0, 0.0], [75.0, 0.0], [80.0, 0.0]]])  # 20 ft behind at its closest
    samples = np.array([[[[80.0, 0.0], [90.0, 0.0], [95.0, 0.0]], [[0.0, 0.0]] * 3]])  # 5 ft; 100 ft
    assert within_car_length(samples, lead).tolist() == [[True, False]]
    metric = WithinCarLength()
    metric(samples, truth, MetricContext(lead_future=lead))
    assert metric.compute() == {"value": 0.5, "truth": 0.0}
    metres = WithinCarLength()
    metres(samples, truth, MetricContext(lead_future=lead, length_unit="m"))  # 5 m is more than 15 ft = 4.57 m
    assert metres.compute()["value"] == 0.0


def test_miss_rate_at_6_ft_at_the_last_step():
    truth = np.zeros((2, 3, 2))
    samples = np.zeros((2, 2, 3, 2))
    samples[0, :, -1] = [[5.0, 0.0], [9.0, 0.0]]  # best ends 5 ft off: a hit
    samples[1, :, -1] = [[0.0, 7.0], [0.0, -8.0]]  # best ends 7 ft off: a miss
    samples[1, :, 0] = 0.0
    assert miss_rate(samples, truth).tolist() == [0.0, 1.0]
    metric = MissRate()
    metric(samples, truth, MetricContext())
    assert metric.compute() == 0.5
    metres = MissRate()  # 6 ft = 1.83 m: both windows miss when the unit is metres
    metres(samples, truth, MetricContext(length_unit="m"))
    assert metres.compute() == 1.0


def test_a_context_metric_without_the_context_it_needs_is_one_line():
    samples, truth = np.zeros((1, 2, 3, 2)), np.zeros((1, 3, 2))
    with pytest.raises(OptionError, match="needs the batch context"):
        WithinCarLength()(samples, truth)
    with pytest.raises(
        OptionError, match=r"metric 'within-car-length' needs the lead's true future \(lead_future\), which file x.npz does not provide"
    ):
        WithinCarLength()(samples, truth, MetricContext(source="file x.npz"))
    with pytest.raises(ShapeError, match="context: describes 2 windows"):
        AlongTrackError()(samples, truth, ego_observed_at((0, 0), (0, 0)))


def test_a_plain_metric_keeps_its_two_argument_update():
    metric = Count()  # update(samples, truth): called without the context, given or not
    metric(np.zeros((2, 1, 3, 2)), np.zeros((2, 3, 2)), MetricContext())
    metric(np.zeros((1, 1, 3, 2)), np.zeros((1, 3, 2)))
    assert metric.compute() == 3.0


def test_evaluate_refuses_a_metric_whose_context_the_windows_lack_before_predicting():
    batch = following_batch()
    without_lead = Batch(batch.obs, batch.classes, batch.mask, batch.pred_len, batch.future)

    class Unused:
        name = "never-called"

        def predict(self, *args, **kwargs):
            raise AssertionError("predicted although a metric cannot score")

    Unused.plan_form = None
    with pytest.raises(OptionError, match="needs the lead's plan"):
        evaluate(Unused(), without_lead, {"time-gap-error": TimeGapError()}, source="data set 'eth_ucy'")


def test_the_following_metrics_are_near_zero_for_the_truth_itself():
    batch = following_batch()
    samples = np.repeat(batch.future[:, None], 3, axis=1)
    context = MetricContext.from_batch(batch, 10.0)
    for metric in (AlongTrackError(), CrossTrackError(), MissRate()):
        metric(samples, batch.future, context)
        assert metric.compute() == pytest.approx(0.0, abs=1e-9), metric.name
    time_gap_metric = TimeGapError()
    time_gap_metric(samples, batch.future, context)
    assert time_gap_metric.compute()["value"] == pytest.approx(0.0, abs=1e-9)
    lateral = LateralDeviation()
    lateral(samples, batch.future, context)
    result = lateral.compute()
    assert result["value"] == pytest.approx(0.0, abs=1e-9) and result["predicted_mean_abs"] == pytest.approx(result["true_mean_abs"])
    assert 0 < result["true_mean_abs"] < 3.5  # following_batch keeps the ego 0-3 ft off the lead's path (its chords cut a little)


def test_eval_saves_the_context_and_score_reads_it_back(tmp_path):
    saved = tmp_path / "cv.npz"
    metrics = "ade,time-gap-error,within-car-length,lateral-deviation"
    result = CliRunner().invoke(
        cli,
        [
            "eval",
            "--predictor",
            "constant-velocity",
            "--dataset",
            "synthetic",
            "--metrics",
            metrics,
            "--json",
            "--save-samples",
            str(saved),
        ],
    )
    assert result.exit_code == 0, result.output
    evaluated = json.loads(result.stdout)
    assert evaluated["units"]["time-gap-error"] == "s" and evaluated["units"]["lateral-deviation"] == "ft"
    scored = CliRunner().invoke(cli, ["score", str(saved), "--metrics", metrics, "--json"])
    assert scored.exit_code == 0, scored.output
    again = json.loads(scored.stdout)["metrics"]
    for name, value in evaluated["metrics"].items():
        assert again[name] == (pytest.approx(value) if not isinstance(value, dict) else {k: pytest.approx(v) for k, v in value.items()}), (
            name
        )


def test_score_refuses_a_context_metric_on_a_file_without_its_context_and_skips_it_by_default(tmp_path):
    path = tmp_path / "bare.npz"
    np.savez(path, gt=np.zeros((2, 3, 2)), samples=np.zeros((2, 4, 3, 2)))
    named = CliRunner().invoke(cli, ["score", str(path), "--metrics", "time-gap-error"])
    assert named.exit_code == 1
    assert (
        named.stderr.strip().splitlines()[-1]
        == f"Error: metric 'time-gap-error' needs the lead's plan (lead_plan), which file {path} does not provide"
    )
    default = CliRunner().invoke(cli, ["score", str(path), "--json"])
    assert default.exit_code == 0, default.output
    assert "time-gap-error" not in json.loads(default.stdout)["metrics"] and "skipped: metric 'time-gap-error'" in default.stderr


def test_path_projection_matches_a_search_over_every_segment():
    rng = np.random.default_rng(3)
    angle = np.linspace(0, np.pi / 2, 30)  # a left turn of radius 80 ft, then a straight; the lead stops for 5 frames
    turn = np.stack([80 * np.sin(angle), 80 * (1 - np.cos(angle))], axis=-1)
    straight = turn[-1] + np.stack([np.zeros(20), 6.0 * np.arange(1, 21)], axis=-1)
    path = np.concatenate([np.repeat(turn[:1], 4, 0), turn, np.repeat(turn[-1:], 5, 0), straight])[None]  # padding first, like a plan
    points = path[:, rng.integers(0, path.shape[1], 200)] + rng.uniform(-30, 30, (1, 200, 2))
    arc, offset = project_onto_path(points, path)

    start, step = path[0, :-1], np.diff(path[0], axis=0)
    length = np.linalg.norm(step, axis=-1)
    moving = length > 0
    start, step, length = start[moving], step[moving], length[moving]
    before = np.concatenate([[0.0], np.cumsum(length)[:-1]])
    rel = points[0, :, None] - start  # [M, S, 2]
    # The first and last segments extend beyond the path's ends.
    lower, upper = np.where(np.arange(len(step)) == 0, -np.inf, 0.0), np.where(np.arange(len(step)) == len(step) - 1, np.inf, 1.0)
    along = np.clip((rel * step).sum(-1) / length**2, lower, upper)
    gap = rel - along[..., None] * step
    best = (gap**2).sum(-1).argmin(1)
    rows = np.arange(len(best))
    np.testing.assert_allclose(arc[0], before[best] + along[rows, best] * length[best], atol=1e-9)
    np.testing.assert_allclose(np.abs(offset[0]), np.linalg.norm(gap[rows, best], axis=-1), atol=1e-9)


def test_a_saved_context_keeps_the_plans_lane(tmp_path):
    from followme_core.scoring.reports import load_context

    plan = following_batch().lead_plan
    laned = plan.with_positions(plan.positions + [0.0, 2.0])  # the route 2 ft left of its lane
    for lead_plan, lane in ((laned, plan.positions), (plan, None)):
        path = tmp_path / "context.npz"
        np.savez(path, **MetricContext(lead_plan=lead_plan).to_arrays())
        loaded = load_context(path, None).lead_plan
        np.testing.assert_array_equal(loaded.positions, lead_plan.positions)
        assert (loaded.lane is None) if lane is None else np.array_equal(loaded.lane, lane)
