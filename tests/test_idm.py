"""idm: car-following along the lead's route, on hand-made straight roads; its trainer and checkpoint."""

from __future__ import annotations

import numpy as np
import pytest

from followme_core import Batch, CheckpointError, LeadPlan, Scene, TrainConfig
from followme_core.testing import check_predictor, following_batch
from followme_plugins.predictors.idm import IDMPredictor

OBS, PRED, FIRST = 10, 80, -100


def straight(ego_speed: float, lead_x: np.ndarray) -> Batch:
    """Ego at x = 0 (last observed frame) driving +x at ``ego_speed`` ft/s; the lead's plan ``lead_x`` at frames FIRST..PRED."""
    ego = np.stack([ego_speed * np.arange(-(OBS - 1), 1) / 10, np.zeros(OBS)], axis=-1)
    plan_xy = np.stack([lead_x, np.zeros_like(lead_x)], axis=-1)
    valid = lead_x >= lead_x[lead_x <= 0].max() if (lead_x <= 0).any() else np.ones(lead_x.size, bool)
    plan = LeadPlan(plan_xy[None], valid[None], FIRST)
    obs = np.stack([ego, plan_xy[-FIRST - OBS + 1 : -FIRST + 1]], axis=1)
    return Batch.from_scenes([Scene(obs, np.array([0, 1]), np.zeros((PRED, 2)), "road", 0, plan, plan.future[0])])


def nominal(batch: Batch, **law: float) -> np.ndarray:
    return IDMPredictor(speed_spread=0.0, accel_std=0.0, lateral_std=0.0, **law).predict(batch, 1)[0, 0]


FRAMES = np.arange(FIRST, PRED + 1) / 10


def test_at_the_equilibrium_gap_behind_a_steady_lead_it_keeps_its_speed():
    speed, law = 44.0, {"headway_s": 3.0, "min_gap_ft": 20.0, "desired_ratio": 1.5}
    ratio = 1 / 1.5
    gap = (20.0 + speed * 3.0) / np.sqrt(1 - ratio**4) + 15.0
    future = nominal(straight(speed, gap + speed * FRAMES), **law)
    np.testing.assert_allclose(np.diff(future[:, 0]) * 10, speed, atol=0.05)
    np.testing.assert_allclose(future[:, 1], 0.0, atol=1e-9)


def test_a_close_lead_makes_it_slow_and_a_far_one_speed_up():
    speed = 44.0
    law = {"desired_ratio": 1.3, "accel": 3.0}
    close = nominal(straight(speed, 60.0 + speed * FRAMES), **law)
    far = nominal(straight(speed, 900.0 + speed * FRAMES), **law)
    assert close[-1, 0] < speed * PRED / 10 - 20.0 < speed * PRED / 10 + 20.0 < far[-1, 0]


def test_it_stops_behind_a_lead_that_stops_and_never_passes_it():
    # The lead, 150 ft ahead at 44 ft/s, brakes at 8 ft/s^2 from frame 0 and stands from 5.5 s;
    # the ego slows to a crawl behind it.
    t = np.clip(FRAMES, 0, None)
    stop = 44.0 / 8.0
    lead_x = 150.0 + 44.0 * np.minimum(FRAMES, 0) + np.where(t < stop, 44.0 * t - 4.0 * t**2, 44.0 * stop - 4.0 * stop**2)
    future = nominal(straight(44.0, lead_x))
    assert (future[:, 0] < lead_x[-PRED:] - 15.0).all()
    speed = np.diff(future[:, 0]) * 10
    assert (speed >= 0).all() and speed[-1] < 0.3 * 44.0 and (np.diff(speed[-20:]) < 0).all()


def test_conforms_and_saves_its_parameters(tmp_path):
    predictor = IDMPredictor(headway_s=2.5)
    check_predictor(predictor, following_batch())
    predictor.save(tmp_path)
    assert IDMPredictor.load(tmp_path).describe() == predictor.describe()
    with pytest.raises(CheckpointError, match="no IDM parameters"):
        IDMPredictor.load(tmp_path / "absent")


def test_trainer_fits_the_law_on_train_and_reports_it(tmp_path):
    predictor = IDMPredictor()
    report = predictor.fit(following_batch(12, seed=1), following_batch(4, seed=2), config=TrainConfig(tmp_path, "1s"))
    assert report.trainer == "idm-fit"
    assert predictor.parameters.headway_s == report.summary["headway_s"] and np.isfinite(report.summary["val_nominal_ade"])
