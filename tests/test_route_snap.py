"""The plan model's route snap: the route-follow line on a hand-made straight road and a turn, pulling
samples across towards it (and nothing along it), storing it with the model, choosing it on
validation, and carrying it into ONNX."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

torch = pytest.importorskip("torch")
pytest.importorskip("onnx", reason="export needs the train extra: pip install -e '.[train]'")

from followme_cli.main import cli  # noqa: E402
from followme_core import OptionError  # noqa: E402
from followme_core.runtime import OnnxPredictor  # noqa: E402
from followme_core.sample_spread import across_correction, calibrate, check_lateral_scale, check_route_snap, choose_across  # noqa: E402
from followme_plugins.predictors.stgcnn_plan import StgcnnPlanPredictor  # noqa: E402
from followme_plugins.predictors.stgcnn_variants.plan import Polyline, RouteLine  # noqa: E402
from tests.test_stgcnn_plan import HORIZON, built, windows  # noqa: E402, F401

RADIUS = 50.0


def straight(offset_ft: float, padding: int = 3) -> torch.Tensor:
    """A plan along +x, ``offset_ft`` feet to the ego's right (the ego at the origin is that far left of it),
    from 10 ft behind the ego, 4 ft per frame, its first point repeated ``padding`` times."""
    x = torch.cat([torch.full((padding,), -10.0), -10.0 + 4.0 * torch.arange(60, dtype=torch.float32)])
    return torch.stack([x, torch.full_like(x, -offset_ft)], -1)[None, None].double()


def quarter_turn() -> torch.Tensor:
    """A left turn of radius ``RADIUS`` about (0, RADIUS), starting at the ego (the origin) heading +x, then straight on +y."""
    angle = torch.linspace(0.0, np.pi / 2, 80, dtype=torch.float64)
    arc = torch.stack([RADIUS * torch.sin(angle), RADIUS - RADIUS * torch.cos(angle)], -1)
    exit_line = torch.stack([torch.full((20,), RADIUS), RADIUS + 5.0 * torch.arange(1, 21, dtype=torch.float64)], -1)
    return torch.cat([arc, exit_line])[None, None]


def test_polyline_interpolates_and_goes_on_straight_past_both_ends():
    path = straight(0.0)[0]
    points, direction = Polyline(path).at(torch.tensor([[-5.0, 0.0, 6.0, 236.0, 250.0]], dtype=torch.float64))
    np.testing.assert_allclose(points[0].numpy(), [[-15.0, 0.0], [-10.0, 0.0], [-4.0, 0.0], [226.0, 0.0], [240.0, 0.0]], atol=1e-9)
    np.testing.assert_allclose(direction.numpy(), [[[1.0, 0.0]] * 5])


def test_polyline_takes_the_direction_before_a_stop_and_stays_at_it():
    path = torch.tensor([[[0.0, 0.0], [0.0, 4.0], [0.0, 4.0], [0.0, 4.0], [3.0, 4.0]]], dtype=torch.float64)
    points, direction = Polyline(path).at(torch.tensor([[2.0, 3.9, 5.5]], dtype=torch.float64))
    np.testing.assert_allclose(points[0].numpy(), [[0.0, 2.0], [0.0, 3.9], [1.5, 4.0]])
    np.testing.assert_allclose(direction[0].numpy(), [[0.0, 1.0], [0.0, 1.0], [1.0, 0.0]])


def test_a_lead_that_does_not_move_gives_no_line_to_move_the_samples_to():
    path = torch.full((1, 1, 5, 2), 7.0, dtype=torch.float64)
    points, direction = Polyline(path[0]).at(torch.tensor([[0.0, 3.0]], dtype=torch.float64))
    np.testing.assert_allclose(direction.numpy(), 0.0)
    np.testing.assert_allclose(points[0].numpy(), [[7.0, 7.0], [7.0, 7.0]])
    samples = torch.randn((1, 1, 4, 3, 2), dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    route = RouteLine.of(path, samples.mean(2))
    for part in across_correction(samples, route.line[:, :, None], route.normal[:, :, None], 0.8, 0.5, axis=2):
        np.testing.assert_array_equal(part.numpy(), 0.0)


def test_on_a_straight_road_the_line_keeps_the_egos_offset_beside_the_samples_mean():
    mean = torch.tensor([[[[3.0 * t, 1.0 + 0.1 * t] for t in range(1, 6)]]], dtype=torch.float64)
    route = RouteLine.of(straight(2.0), mean)
    # The path runs 2 ft right of the ego; the line keeps that offset (the ego's own line, y = 0), found
    # level with the samples' mean, which also drifts left.
    np.testing.assert_allclose(route.line[0, 0].numpy(), [[3.0 * t, 0.0] for t in range(1, 6)], atol=1e-9)
    np.testing.assert_allclose(route.normal[0, 0].numpy(), [[0.0, 1.0]] * 5, atol=1e-12)


def test_on_a_turn_the_line_point_is_the_arcs_point_nearest_the_mean():
    angle = np.radians([10.0, 20.0, 30.0, 40.0])
    # Means 3 ft outside the arc, 8.7 ft further along it each frame: their own travel (6% longer
    # than the arc's, outside it) starts the search past them.
    mean = np.stack([(RADIUS + 3.0) * np.sin(angle), RADIUS - (RADIUS + 3.0) * np.cos(angle)], -1)
    route = RouteLine.of(quarter_turn(), torch.from_numpy(mean)[None, None])
    line = route.line[0, 0].numpy()
    np.testing.assert_allclose(np.linalg.norm(line - [0.0, RADIUS], axis=-1), RADIUS, atol=0.02)
    # One step along the tangent lands within 0.01 rad (0.5 ft along the arc) of the nearest point.
    np.testing.assert_allclose(np.arctan2(line[:, 0], RADIUS - line[:, 1]), angle, atol=0.01)
    # The left normal points at the turn's centre.
    inward = ([0.0, RADIUS] - line) / RADIUS
    assert (route.normal[0, 0].numpy() * inward).sum(-1).min() > 0.99


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_the_correction_moves_the_mean_onto_the_line_and_scales_the_spread_across_it_only(backend):
    rng = np.random.default_rng(0)
    samples = rng.normal(size=(2, 6, 4, 2)) + [0.0, 1.5]
    line = np.zeros((2, 1, 4, 2))  # the x axis
    normal = np.broadcast_to([0.0, 1.0], line.shape).copy()
    arrays = (samples, line, normal) if backend == "numpy" else tuple(torch.from_numpy(a) for a in (samples, line, normal))
    for snap, scale in ((0.0, 1.0), (0.4, 1.0), (1.0, 0.5), (0.5, 1.6)):
        moved = samples + np.concatenate([np.asarray(part) for part in across_correction(*arrays, snap, scale)], axis=-1)
        np.testing.assert_allclose(moved[..., 0], samples[..., 0], atol=1e-12)
        mean = samples[..., 1].mean(axis=1, keepdims=True)
        np.testing.assert_allclose(moved[..., 1], (1 - snap) * mean + scale * (samples[..., 1] - mean), atol=1e-12)


def across_case():
    """Samples spread along and across a line (the x axis) whose mean sits 1 ft off it; the truth on it."""
    rng = np.random.default_rng(1)
    samples = rng.normal(size=(40, 8, 3, 2)) * [2.0, 0.5] + [0.0, 1.0]
    truth = np.zeros((40, 3, 2))
    line = np.zeros((40, 1, 3, 2))
    return samples, truth, line, np.broadcast_to([0.0, 1.0], line.shape).copy()


def test_choose_across_takes_the_lowest_ade_pair_that_keeps_the_likelihood():
    samples, truth, line, normal = across_case()
    choice = choose_across(samples, truth, line, normal, snaps=[0.0, 0.5, 1.0], scales=[0.5, 1.0, 1.5])
    assert len(choice.tried) == 9 and choice.route_snap == 1.0  # the mean onto the truth's line
    checked = [row for row in choice.tried if "kde_nll" in row]
    chosen = next(row for row in checked if (row["route_snap"], row["lateral_scale"]) == (choice.route_snap, choice.lateral_scale))
    assert chosen["kde_nll"] <= choice.baseline_kde_nll
    assert all(row["ade"] >= chosen["ade"] or row["kde_nll"] > choice.baseline_kde_nll for row in checked)


def test_choose_across_passes_over_pairs_that_make_the_samples_less_likely():
    samples, truth, line, normal = across_case()

    def narrow_is_unlikely(candidate, _truth):  # a likelihood that punishes any tightening across the line
        return -float(candidate[..., 1].std(axis=1).mean())

    choice = choose_across(samples, truth, line, normal, snaps=[0.0, 1.0], scales=[0.5, 1.0], likelihood=narrow_is_unlikely)
    assert (choice.route_snap, choice.lateral_scale) == (1.0, 1.0)
    best_ade = min(choice.tried, key=lambda row: row["ade"])
    assert (best_ade["route_snap"], best_ade["lateral_scale"]) == (1.0, 0.5) and best_ade["kde_nll"] > choice.baseline_kde_nll


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan")])
def test_a_snap_outside_0_to_1_or_a_scale_not_above_0_is_refused_in_one_line(bad):
    with pytest.raises(OptionError, match="route snap: must be a number from 0 to 1"):
        check_route_snap(bad)
    with pytest.raises(OptionError, match="lateral scale: must be a finite number above 0"):
        check_lateral_scale(bad - 1.6)


def test_the_pair_is_stored_with_the_model_and_matches_the_correction(windows, tmp_path):  # noqa: F811
    predictor = built(windows)
    plain, line, normal = predictor.samples_and_route_lines(windows, 8, seed=1)
    np.testing.assert_allclose(plain, predictor.predict(windows, 8, seed=1), atol=1e-9)
    predictor.route_snap, predictor.lateral_scale = 0.7, 1.4
    moved = predictor.predict(windows, 8, seed=1)
    assert np.abs(moved - plain).max() > 1e-3
    expected = plain + np.concatenate(across_correction(plain, line[:, None], normal[:, None], 0.7, 1.4), axis=-1)
    np.testing.assert_allclose(moved, expected, atol=1e-3)
    predictor.save(tmp_path)
    record = json.loads((tmp_path / "stgcnn-plan.json").read_text())
    assert (record["route_snap"], record["lateral_scale"]) == (0.7, 1.4)
    loaded = StgcnnPlanPredictor.load(tmp_path)
    assert (loaded.route_snap, loaded.lateral_scale) == (0.7, 1.4) and loaded.describe()["lateral_scale"] == 1.4
    np.testing.assert_array_equal(loaded.predict(windows, 8, seed=1), moved)
    with pytest.raises(OptionError, match="route snap"):
        predictor.route_snap = 2.0


def test_calibrate_chooses_the_pair_after_the_spread_on_the_given_windows(windows):  # noqa: F811
    predictor = built(windows)
    record = calibrate(
        predictor, windows, num_samples=6, grid=[1.0, 1.5], route_snap_grid=[0.0, 1.0], lateral_scale_grid=[0.5, 1.0]
    ).to_json()
    across = record["across_path"]
    assert len(across["tried"]) == 4 and predictor.sample_spread == record["spread"]
    assert (predictor.route_snap, predictor.lateral_scale) == (across["route_snap"], across["lateral_scale"])
    chosen = next(r for r in across["tried"] if (r["route_snap"], r["lateral_scale"]) == (across["route_snap"], across["lateral_scale"]))
    assert chosen["kde_nll"] <= across["kde_nll_with_neither"]
    with pytest.raises(OptionError, match="grid of pairs to try is empty"):
        calibrate(predictor, windows, num_samples=6, grid=[1.0], route_snap_grid=[])


def test_onnx_export_carries_the_pair(windows, tmp_path):  # noqa: F811
    from followme_core.runtime.export import export_onnx

    predictor = built(windows)
    predictor.route_snap, predictor.lateral_scale, predictor.sample_spread = 0.8, 1.5, 1.3
    export_onnx(predictor, tmp_path / "m.onnx", HORIZON, windows.obs_len, windows.pred_len, 10.0)
    np.testing.assert_allclose(
        OnnxPredictor(tmp_path / "m.onnx").predict(windows, 20, seed=2), predictor.predict(windows, 20, seed=2), atol=1e-4
    )


@pytest.fixture(scope="module")
def saved_plan_run(windows, tmp_path_factory):  # noqa: F811
    out = tmp_path_factory.mktemp("plan-run")
    built(windows).save(out)
    return out


def test_calibrate_command_prints_the_pair_and_its_checks(saved_plan_run):
    base = ["calibrate", "--predictor", "stgcnn-plan", "--checkpoint", str(saved_plan_run), "--dataset", "synthetic", "--horizon", HORIZON]
    result = CliRunner().invoke(cli, [*base, "--grid", "1", "--snap-grid", "0,1", "--lateral-scale-grid", "0.5,1", "--dry-run"])
    assert result.exit_code == 0, result.output
    assert "across the lead's path (4 pairs" in result.stdout and "route snap: " in result.stdout and "not stored" in result.stdout
    as_json = CliRunner().invoke(cli, [*base, "--grid", "1", "--snap-grid", "0,1", "--lateral-scale-grid", "1", "--dry-run", "--json"])
    assert json.loads(as_json.stdout)["across_path"]["kde_nll_with_neither"] > 0


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--snap-grid", "0,2"], "route snap: must be a number from 0 to 1"),
        (["--lateral-scale-grid", "0"], "lateral scale: must be a finite number"),
    ],
)
def test_calibrate_command_refuses_bad_pair_grids_before_predicting(saved_plan_run, extra, message):
    result = CliRunner().invoke(
        cli, ["calibrate", "--predictor", "stgcnn-plan", "--checkpoint", str(saved_plan_run), "--dataset", "synthetic", *extra]
    )
    assert result.exit_code != 0 and message in result.output
