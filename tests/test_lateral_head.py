"""The plan model's lateral head: it moves the line the samples are snapped towards by its offset, draws
none of the network's other weights, is fit on train with everything else frozen, round-trips through
a checkpoint, and is carried into both ONNX graphs."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx", reason="export needs the train extra: pip install -e '.[train]'")

from followme_core import Batch, LeadPlan, OptionError  # noqa: E402
from followme_core.api import open_dataset  # noqa: E402
from followme_core.runtime import OnnxPredictor  # noqa: E402
from followme_plugins.predictors.stgcnn_plan import StgcnnPlanPredictor  # noqa: E402
from followme_plugins.trainers.imle import RECIPES  # noqa: E402
from followme_plugins.trainers.lateral_head import fit_lateral_head  # noqa: E402
from followme_core.whatif import edited_candidates  # noqa: E402
from tests.test_stgcnn_plan import HORIZON, built, windows  # noqa: E402, F401


def with_head(batch: Batch, seed: int = 0, offset_ft: float | None = None) -> StgcnnPlanPredictor:
    """``built``'s network with a lateral head: random weights (seeded), or, with ``offset_ft``, one that
    always answers that offset (its last layer zero but for the bias)."""
    plain = built(batch, seed)
    predictor = StgcnnPlanPredictor()
    predictor.build(replace(plain.settings, lateral_head=True), "plan")
    missing, _ = predictor.network.load_state_dict(plain.network.state_dict(), strict=False)
    assert all(key.startswith("lateral_head.") for key in missing)
    head = predictor.network.lateral_head
    with torch.no_grad():
        if offset_ft is None:
            torch.manual_seed(seed + 1)
            for layer in head.mlp:
                if isinstance(layer, torch.nn.Linear):
                    layer.reset_parameters()
            head.mlp[-1].weight.mul_(20.0)
        else:
            head.mlp[-1].weight.zero_()
            head.mlp[-1].bias.fill_(offset_ft)
    return predictor


def test_a_head_draws_none_of_the_other_weights_nor_from_torchs_generator(windows):  # noqa: F811
    networks, next_draws = [], []
    for head in (False, True):
        torch.manual_seed(5)
        predictor = StgcnnPlanPredictor()
        networks.append(predictor.build(replace(predictor.network_settings("plan", windows), lateral_head=head), "plan"))
        next_draws.append(torch.rand(1).item())
    shared = networks[0].state_dict()
    assert all(torch.equal(v, shared[k]) for k, v in networks[1].state_dict().items() if not k.startswith("lateral_head."))
    assert next_draws[0] == next_draws[1]


def test_the_head_moves_the_line_by_its_offset_and_the_snap_follows_it(windows):  # noqa: F811
    plain = built(windows)
    headed = with_head(windows, offset_ft=2.5)
    samples, line, normal = plain.samples_and_route_lines(windows, 8, seed=1)
    headed_samples, headed_line, headed_normal = headed.samples_and_route_lines(windows, 8, seed=1)
    np.testing.assert_allclose(headed_samples, samples, atol=1e-9)
    np.testing.assert_allclose(headed_normal, normal, atol=1e-9)
    np.testing.assert_allclose(headed_line, line + 2.5 * normal, atol=1e-4)
    # Without a move across the path the head changes nothing; snapped fully, the mean sits on its line.
    np.testing.assert_allclose(headed.predict(windows, 8, seed=1), samples, atol=1e-9)
    headed.route_snap = 1.0
    moved = headed.predict(windows, 8, seed=1)
    offsets = ((moved.mean(1) - line) * normal).sum(-1)
    np.testing.assert_allclose(offsets, 2.5, atol=1e-3)


def test_the_fit_learns_on_train_keeps_its_best_val_epoch_and_repeats_exactly():
    data = open_dataset("synthetic-plans", num_recordings=(3, 1, 1), duration_s=40.0)
    train, val = data.windows("train", HORIZON).batch, data.windows("val", HORIZON).batch
    fits, heads = [], []
    for _ in range(2):
        predictor = with_head(train)
        fits.append(fit_lateral_head(predictor.network, train, val, num_samples=6, seed=3))
        heads.append({k: v.clone() for k, v in predictor.network.lateral_head.state_dict().items()})
    fit = fits[0]
    assert fit.best_epoch % 5 == 0 and 0 < fit.best_epoch <= fit.epochs == 100
    assert (fit.train_windows, fit.val_windows) == (len(train), len(val))
    assert fit.val_error_ft < fit.val_error_samples_mean_ft, "an untrained network's mean is far off; the head must do better"
    assert json.loads(json.dumps(fit.to_json()))["best_epoch"] == fit.best_epoch
    assert all(torch.equal(heads[0][k], heads[1][k]) for k in heads[0]) and fits[1].val_error_ft == fit.val_error_ft
    # Only the head moved: the rest of the network is as built.
    rest = with_head(train).network.state_dict()
    assert all(torch.equal(v, rest[k]) for k, v in predictor.network.state_dict().items() if not k.startswith("lateral_head."))


def test_a_network_without_a_head_or_windows_without_a_future_are_refused(windows):  # noqa: F811
    with pytest.raises(OptionError, match="lateral head: this network has none"):
        fit_lateral_head(built(windows).network, windows, windows)
    with pytest.raises(OptionError, match="need the ego's future"):
        fit_lateral_head(with_head(windows).network, replace(windows, future=None), windows)


def test_the_head_round_trips_through_a_checkpoint_and_a_bad_flag_is_refused(windows, tmp_path):  # noqa: F811
    predictor = with_head(windows)
    predictor.route_snap, predictor.lateral_scale = 0.9, 0.5
    predictor.save(tmp_path)
    loaded = StgcnnPlanPredictor.load(tmp_path)
    assert loaded.settings.lateral_head is True
    np.testing.assert_array_equal(loaded.predict(windows, 6, seed=2), predictor.predict(windows, 6, seed=2))
    assert json.loads((tmp_path / "stgcnn-plan.json").read_text())["network"]["lateral_head"] is True
    with pytest.raises(OptionError, match="lateral_head: must be true or false, got 'yes'"):
        replace(loaded.settings, lateral_head="yes")


def test_both_onnx_graphs_carry_the_head(windows, tmp_path):  # noqa: F811
    from followme_core.api import whatif
    from followme_core.runtime.export import export_onnx

    predictor = with_head(windows[:4])
    predictor.sample_spread, predictor.route_snap, predictor.lateral_scale = 1.3, 0.9, 0.6
    model = tmp_path / "stgcnn-plan-3s.onnx"
    export_onnx(predictor, model, HORIZON, windows.obs_len, windows.pred_len, 10.0)
    expected = predictor.predict(windows, 20, seed=2)
    assert np.abs(expected - with_head(windows[:4], offset_ft=0.0).predict(windows, 20, seed=2)).max() > 1e-2
    np.testing.assert_allclose(OnnxPredictor(model).predict(windows, 20, seed=2), expected, atol=1e-4)
    scene = replace(windows.scene(2), future=None, lead_future=None)
    candidates = edited_candidates(scene.lead_plan, {"shift_lateral": [-3.0, 3.0], "speed_scale": [0.8, 1.25]})
    batched = whatif(OnnxPredictor(model), scene, candidates, num_samples=20)
    eager = predictor.predict_plans(scene, LeadPlan.concatenate([c.plan for c in candidates]), num_samples=20)
    for result, samples in zip(batched, eager):
        np.testing.assert_allclose(result.samples, samples, atol=1e-4)


def test_the_lateral_recipes_are_their_plan_recipes_with_the_head():
    for name, base in [("plan-finetune-lateral", "plan-finetune"), ("plan-finetune-hi-lr-lateral", "plan-finetune-hi-lr")]:
        assert RECIPES[name] == replace(RECIPES[base], lateral_head=True)


def test_a_lateral_recipe_trains_then_fits_the_head_then_calibrates_and_saves_it(tmp_path):
    from followme_core import TrainConfig
    from followme_plugins.trainers.imle import ImleTrainer

    data = open_dataset("synthetic-plans", num_recordings=(2, 1, 1), duration_s=40.0)
    train, val = data.windows("train", HORIZON).batch, data.windows("val", HORIZON).batch
    predictor = StgcnnPlanPredictor()
    config = TrainConfig(out_dir=tmp_path, horizon=HORIZON, epochs=1, recipe="plan-finetune-lateral")
    summary = ImleTrainer(config).fit(predictor, train, val).summary
    assert predictor.settings.lateral_head and summary["lateral_head"]["train_windows"] == len(train)
    assert summary["sample_spread"]["across_path"]["route_snap"] == predictor.route_snap
    predictor.save(tmp_path)
    loaded = StgcnnPlanPredictor.load(tmp_path)
    np.testing.assert_array_equal(loaded.predict(val, 6, seed=1), predictor.predict(val, 6, seed=1))
