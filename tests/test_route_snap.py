"""The plan model's route snap: the route-follow line on a hand-made straight road and a turn, pulling
samples across towards it (and nothing along it), storing it with the model, choosing it on
validation, and carrying it into ONNX."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx", reason="export needs the train extra: pip install -e '.[train]'")

from followme_core import OptionError  # noqa: E402
from followme_core.runtime import OnnxPredictor  # noqa: E402
from followme_core.sample_spread import calibrate, check_route_snap  # noqa: E402
from followme_plugins.predictors.stgcnn_plan import StgcnnPlanPredictor  # noqa: E402
from followme_plugins.predictors.stgcnn_variants.plan import RouteAnchor, along_path  # noqa: E402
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


def test_along_path_interpolates_and_goes_on_straight_past_both_ends():
    path = straight(0.0)[0]
    points, direction = along_path(path, torch.tensor([[-5.0, 0.0, 6.0, 236.0, 250.0]], dtype=torch.float64))
    np.testing.assert_allclose(points[0].numpy(), [[-15.0, 0.0], [-10.0, 0.0], [-4.0, 0.0], [226.0, 0.0], [240.0, 0.0]], atol=1e-9)
    np.testing.assert_allclose(direction.numpy(), [[1.0, 0.0]])


def test_a_path_that_does_not_move_points_along_the_ego_heading():
    path = torch.zeros((1, 5, 2), dtype=torch.float64)
    points, direction = along_path(path, torch.tensor([[0.0, 3.0]], dtype=torch.float64))
    np.testing.assert_allclose(direction.numpy(), [[1.0, 0.0]])
    np.testing.assert_allclose(points[0].numpy(), [[0.0, 0.0], [3.0, 0.0]])


def test_on_a_straight_road_the_line_keeps_the_egos_offset_at_its_speed():
    anchor = RouteAnchor.of(straight(2.0), torch.tensor([3.0], dtype=torch.float64), 5)
    np.testing.assert_allclose(anchor.offset.numpy(), [[2.0]])
    np.testing.assert_allclose(anchor.centre[0, 0].numpy(), [[3.0 * t, -2.0] for t in range(1, 6)], atol=1e-9)
    np.testing.assert_allclose(anchor.normal[0, 0].numpy(), [[0.0, 1.0]] * 5, atol=1e-12)


def test_on_a_turn_the_line_follows_the_arc_at_the_egos_speed():
    speed = 5.0
    anchor = RouteAnchor.of(quarter_turn(), torch.tensor([speed], dtype=torch.float64), 10)
    centre = anchor.centre[0, 0].numpy()
    # On the circle (the polyline's chords cut it by under 0.01 ft), having travelled about speed x t along it.
    np.testing.assert_allclose(np.linalg.norm(centre - [0.0, RADIUS], axis=-1), RADIUS, atol=0.01)
    travelled = RADIUS * np.arctan2(centre[:, 0], RADIUS - centre[:, 1])
    np.testing.assert_allclose(travelled, speed * np.arange(1, 11), atol=0.01)
    # The left normal points at the turn's centre, at the midpoint of each step.
    inward = ([0.0, RADIUS] - centre) / RADIUS
    assert (anchor.normal[0, 0].numpy() * inward).sum(-1).min() > 0.99


def test_the_snap_moves_samples_across_the_path_only():
    anchor = RouteAnchor.of(straight(2.0), torch.tensor([3.0], dtype=torch.float64), 5)
    steps = torch.randn((1, 1, 4, 5, 2), dtype=torch.float64, generator=torch.Generator().manual_seed(0)) + torch.tensor([3.0, 0.0])
    positions = torch.cumsum(steps, 3)
    for snap in (0.0, 0.4, 1.0):
        snapped = torch.cumsum(anchor.snapped_steps(steps, snap), 3)
        np.testing.assert_allclose(snapped[..., 0].numpy(), positions[..., 0].numpy(), atol=1e-12)
        # Its offset from the line (y = 0: the path at y = -2 plus the ego's 2 ft) shrinks by 1 - snap.
        np.testing.assert_allclose(snapped[..., 1].numpy(), (1 - snap) * positions[..., 1].numpy(), atol=1e-12)


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan")])
def test_a_snap_outside_0_to_1_is_refused_in_one_line(bad):
    with pytest.raises(OptionError, match="route snap: must be a number from 0 to 1"):
        check_route_snap(bad)


def test_the_snap_is_stored_with_the_model_and_pulls_its_samples_in(windows, tmp_path):  # noqa: F811
    predictor = built(windows)
    plain = predictor.predict(windows, 8, seed=1)
    predictor.route_snap = 1.0
    on_line = predictor.predict(windows, 8, seed=1)
    assert np.abs(on_line - plain).max() > 1e-3
    # Every sample on the line: they differ only along the path now, so far less across it than before.
    spread_before = np.linalg.norm(plain - plain.mean(axis=1, keepdims=True), axis=-1).mean()
    spread_after = np.linalg.norm(on_line - on_line.mean(axis=1, keepdims=True), axis=-1).mean()
    assert spread_after < spread_before
    predictor.route_snap = 0.7
    predictor.save(tmp_path)
    assert json.loads((tmp_path / "stgcnn-plan.json").read_text())["route_snap"] == 0.7
    loaded = StgcnnPlanPredictor.load(tmp_path)
    assert loaded.route_snap == 0.7 and loaded.describe()["route_snap"] == 0.7
    np.testing.assert_array_equal(loaded.predict(windows, 8, seed=1), predictor.predict(windows, 8, seed=1))
    with pytest.raises(OptionError, match="route snap"):
        predictor.route_snap = 2.0


def test_calibrate_chooses_the_snap_after_the_spread_on_the_given_windows(windows):  # noqa: F811
    predictor = built(windows)
    choice = calibrate(predictor, windows, num_samples=6, grid=[1.0, 1.5], route_snap_grid=[0.0, 0.5, 1.0])
    record = choice.to_json()
    assert [row["snap"] for row in record["route_snap"]["tried"]] == [0.0, 0.5, 1.0]
    assert record["route_snap"]["snap"] == min(record["route_snap"]["tried"], key=lambda row: row["ade"])["snap"]
    assert predictor.route_snap == record["route_snap"]["snap"] and predictor.sample_spread == record["spread"]
    with pytest.raises(OptionError, match="grid of snaps to try is empty"):
        calibrate(predictor, windows, num_samples=6, grid=[1.0], route_snap_grid=[])


def test_onnx_export_carries_the_snap(windows, tmp_path):  # noqa: F811
    from followme_core.runtime.export import export_onnx

    predictor = built(windows)
    predictor.route_snap = 0.8
    predictor.sample_spread = 1.3
    export_onnx(predictor, tmp_path / "m.onnx", HORIZON, windows.obs_len, windows.pred_len, 10.0)
    np.testing.assert_allclose(
        OnnxPredictor(tmp_path / "m.onnx").predict(windows, 20, seed=2), predictor.predict(windows, 20, seed=2), atol=1e-4
    )
