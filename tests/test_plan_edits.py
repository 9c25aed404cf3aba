"""Plan edits: lateral shift, speed scale and turn-radius scale on hand-made straight roads and turns."""

from __future__ import annotations

import numpy as np
import pytest

from followme_core.errors import OptionError
from followme_core.lead_plan import LeadPlan
from followme_core.plan_edits import apply_edits, find_turns, scale_speed, scale_turn_radius, shift_lateral

PRED_LEN = 80
FIRST_FRAME = -60
FRAMES = PRED_LEN - FIRST_FRAME + 1
SPEED_FT_PER_FRAME = 4.4  # 30 mph at 10 Hz
RADIUS_FT = 80.0


def turn_xy(s: np.ndarray) -> np.ndarray:
    """Positions ``[F, 2]`` (ft) at arc lengths ``s`` of a road east along y = 0 to x = 0, a left turn of
    radius 80 ft about (0, 80), then north along x = 80."""
    arc_length = np.pi / 2 * RADIUS_FT
    angle = np.clip(s, 0, arc_length) / RADIUS_FT
    xy = np.stack([RADIUS_FT * np.sin(angle), RADIUS_FT * (1 - np.cos(angle))], axis=-1)
    before, after = s < 0, s > arc_length
    xy[before] = np.stack([s[before], np.zeros(before.sum())], axis=-1)
    xy[after] = np.stack([np.full(after.sum(), RADIUS_FT), RADIUS_FT + s[after] - arc_length], axis=-1)
    return xy


def plan_of(xy: np.ndarray, padding: int = 0) -> LeadPlan:
    valid = np.ones(len(xy), bool)
    valid[:padding] = False
    return LeadPlan.from_frames(xy[None], PRED_LEN, FIRST_FRAME, valid[None])


@pytest.fixture
def turn_plan() -> LeadPlan:
    return plan_of(turn_xy(-300.0 + SPEED_FT_PER_FRAME * np.arange(FRAMES)))


@pytest.fixture
def straight_plan() -> LeadPlan:
    heading = np.radians(30.0)
    s = SPEED_FT_PER_FRAME * np.arange(FRAMES)
    return plan_of(np.stack([100 + s * np.cos(heading), -50 + s * np.sin(heading)], axis=-1), padding=5)


def distance_to_segments(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    a, d = polyline[:-1], np.diff(polyline, axis=0)
    t = np.clip(((points[:, None] - a) * d).sum(-1) / (d**2).sum(-1), 0, 1)
    return np.linalg.norm(a + t[..., None] * d - points[:, None], axis=-1).min(axis=1)


@pytest.mark.parametrize("ft", [3.5, -7.0])
def test_lateral_shift_moves_a_straight_route_by_exactly_that_distance(straight_plan, ft):
    shifted = shift_lateral(straight_plan, ft)
    valid = straight_plan.valid[0]
    moved = shifted.positions[0, valid] - straight_plan.positions[0, valid]
    np.testing.assert_allclose(np.linalg.norm(moved, axis=1), abs(ft), atol=1e-9)
    heading = np.array([np.cos(np.radians(30.0)), np.sin(np.radians(30.0))])
    np.testing.assert_allclose(moved @ heading, 0.0, atol=1e-9)  # normal to the path
    left = np.array([-heading[1], heading[0]])
    assert np.sign(moved @ left).tolist() == [np.sign(ft)] * valid.sum()
    # Padding stays a copy of the first valid position; the frames and mask are kept.
    assert (shifted.positions[0, ~valid] == shifted.positions[0, valid][0]).all()
    assert (shifted.valid == straight_plan.valid).all() and shifted.first_frame == straight_plan.first_frame


def test_lateral_shift_on_a_turn_is_a_concentric_arc(turn_plan):
    shifted = shift_lateral(turn_plan, -4.0)  # to the right of a left turn: outside, radius 84 ft
    xy = shifted.positions[0]
    on_arc = (xy[:, 0] > 1) & (xy[:, 1] < 79)
    assert on_arc.sum() > 10
    np.testing.assert_allclose(np.linalg.norm(xy[on_arc] - [0.0, RADIUS_FT], axis=1), RADIUS_FT + 4.0, atol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(xy - turn_plan.positions[0], axis=1), 4.0, atol=1e-9)


@pytest.mark.parametrize("x", [0.75, 1.0, 1.6])
def test_speed_scale_keeps_the_path_and_retimes_the_future(turn_plan, x):
    scaled = scale_speed(turn_plan, x)
    now = turn_plan.frame_index(0)
    original = turn_plan.positions[0]
    np.testing.assert_array_equal(scaled.positions[0, : now + 1], original[: now + 1])
    # Every retimed position lies on the original path (continued straight north past its end).
    extended = np.concatenate([original, [original[-1] + [0.0, 1000.0]]])
    assert distance_to_segments(scaled.positions[0], extended).max() < 1e-9
    step = np.linalg.norm(np.diff(scaled.positions[0, now:], axis=0), axis=1)
    assert np.median(step) == pytest.approx(x * SPEED_FT_PER_FRAME, rel=1e-3)


def test_speed_scale_keeps_a_stop_where_it_is():
    s = np.concatenate([SPEED_FT_PER_FRAME * np.arange(90), np.full(FRAMES - 90, SPEED_FT_PER_FRAME * 89)])
    plan = plan_of(np.stack([s, np.zeros_like(s)], axis=-1))
    faster = scale_speed(plan, 1.5)
    assert faster.positions[0, -1, 0] == pytest.approx(SPEED_FT_PER_FRAME * 89)
    assert faster.positions[0, -1, 1] == 0.0


@pytest.mark.parametrize("x", [0.6, 1.5])
def test_turn_radius_scale_scales_the_arc_about_its_corner(turn_plan, x):
    (turn,) = find_turns(turn_plan.positions[0])
    np.testing.assert_allclose(turn.corner, [RADIUS_FT, 0.0], atol=0.5)
    assert turn.heading_change_degrees == pytest.approx(90.0, abs=1.0)
    scaled = scale_turn_radius(turn_plan, x).positions[0]
    corner = np.array([RADIUS_FT, 0.0])
    centre = corner + x * (np.array([0.0, RADIUS_FT]) - corner)
    on_approach = np.abs(scaled[:, 1]) < 1e-6
    on_exit = np.abs(scaled[:, 0] - RADIUS_FT) < 1e-6
    on_arc = ~on_approach & ~on_exit
    assert on_arc.sum() > 5 and on_approach.sum() > 5 and on_exit.sum() > 5
    np.testing.assert_allclose(np.linalg.norm(scaled[on_arc] - centre, axis=1), x * RADIUS_FT, atol=0.05)
    # The new turn starts and ends x times as far from the corner.
    assert scaled[on_approach, 0].max() <= RADIUS_FT - x * RADIUS_FT + 1e-6
    assert scaled[on_exit, 1].min() >= x * RADIUS_FT - 1e-6
    # Outside the edited stretch the lead keeps its positions and timing.
    far = np.abs(turn_plan.positions[0, :, 0] + 300) < 50
    np.testing.assert_allclose(scaled[far], turn_plan.positions[0, far], atol=1e-9)


def test_turn_radius_scale_without_a_turn_is_the_identity(straight_plan):
    assert find_turns(straight_plan.positions[0, straight_plan.valid[0]]) == []
    np.testing.assert_allclose(scale_turn_radius(straight_plan, 1.5).positions, straight_plan.positions)


def test_edits_combine_and_repeat(turn_plan):
    twice = shift_lateral(shift_lateral(turn_plan, 2.0), -2.0)
    np.testing.assert_allclose(twice.positions, turn_plan.positions, atol=1e-3)  # tangents differ where straight meets arc
    combined = apply_edits(turn_plan, {"shift_lateral": 2.0, "speed_scale": 1.2, "turn_radius_scale": 1.3})
    by_hand = scale_speed(shift_lateral(scale_turn_radius(turn_plan, 1.3), 2.0), 1.2)
    np.testing.assert_allclose(combined.positions, by_hand.positions)
    assert apply_edits(turn_plan, {}) is turn_plan


@pytest.mark.parametrize(
    ("edit", "value", "message"),
    [
        (shift_lateral, 20.0, "shift_lateral: 20.0 ft is outside its bounds [-12, 12] ft"),
        (scale_speed, 0.1, "speed_scale: 0.1 is outside its bounds [0.5, 2]"),
        (scale_turn_radius, float("nan"), "turn_radius_scale: nan is outside its bounds [0.5, 2]"),
    ],
)
def test_edits_out_of_bounds_are_one_line_errors(turn_plan, edit, value, message):
    with pytest.raises(OptionError) as error:
        edit(turn_plan, value)
    assert str(error.value) == message


def road_xy(pieces: list[tuple[float, float]], s: np.ndarray) -> np.ndarray:
    """Positions ``[F, 2]`` at arc lengths ``s`` along pieces of (length ft, curvature 1/ft), from (0, 0) heading east."""
    step = 0.05
    curvature = np.concatenate([np.full(int(round(length / step)), kappa) for length, kappa in pieces])
    heading = np.concatenate([[0.0], np.cumsum(curvature * step)])[:-1] + curvature * step / 2
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(step * np.stack([np.cos(heading), np.sin(heading)], axis=-1), axis=0)])
    arc = step * np.arange(len(xy))
    return np.stack([np.interp(s, arc, xy[:, 0]), np.interp(s, arc, xy[:, 1])], axis=-1)


def test_a_widened_turn_that_reaches_the_next_turn_is_refused():
    # A left turn, 40 ft of straight, a right turn: widening either by 2 needs 80 ft of straight.
    quarter = np.pi / 2 * RADIUS_FT
    pieces = [(200.0, 0.0), (quarter, 1 / RADIUS_FT), (40.0, 0.0), (quarter, -1 / RADIUS_FT), (300.0, 0.0)]
    plan = plan_of(road_xy(pieces, 20.0 + SPEED_FT_PER_FRAME * np.arange(FRAMES)))
    assert len(find_turns(plan.positions[0])) == 2
    scale_turn_radius(plan, 1.1)  # 8 ft of straight each way: fits
    with pytest.raises(OptionError, match=r"^turn_radius_scale: 2 (widens the turn|makes the turns)"):
        scale_turn_radius(plan, 2.0)


def test_an_unknown_edit_is_named():
    with pytest.raises(OptionError, match="plan edit 'bogus' is not one of shift_lateral, speed_scale, turn_radius_scale"):
        apply_edits(plan_of(turn_xy(SPEED_FT_PER_FRAME * np.arange(FRAMES))), {"bogus": 1.0})
