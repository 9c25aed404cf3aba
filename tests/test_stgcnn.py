"""FollowMe-STGCNN and its IMLE trainer: shapes, masking, order-invariance, the loss, training, checkpoints."""

from __future__ import annotations

import io
import os
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from followme_core import Batch, CheckpointError, OptionError, Scene, TrainConfig  # noqa: E402
from followme_core.train import loop as training  # noqa: E402
from followme_core.api import open_dataset  # noqa: E402
from followme_core.errors import OutputError  # noqa: E402
from followme_plugins.predictors.stgcnn import NetworkSettings, StgcnnPredictor  # noqa: E402
from followme_plugins.trainers.imle import ImleTrainer, across_true_path, imle_loss  # noqa: E402

from .helpers import straight_recording  # noqa: E402

PRED_LEN = 6
VARIANTS = list(StgcnnPredictor.variants)


def built(variant: str, pred_len: int = PRED_LEN, seed: int = 0) -> StgcnnPredictor:
    torch.manual_seed(seed)
    predictor = StgcnnPredictor()
    predictor.build(NetworkSettings(variant, pred_len=pred_len), "test")
    return predictor


def scene(others: int, seed: int = 0) -> Scene:
    rng = np.random.default_rng(seed)
    recording = straight_recording(frames=10, others=others)
    recording[:, :, :2] += rng.normal(0, 0.5, recording[:, :, :2].shape)
    recording[:, 2:, :2] += rng.normal(0, 40, (1, others, 2))
    return Scene.from_array(recording, future=np.zeros((PRED_LEN, 2)), source=f"s{seed}", start_frame=seed)


def tiny_synthetic():
    return open_dataset("synthetic", num_recordings=(2, 1, 1), duration_s=40.0)


@pytest.mark.parametrize("variant", VARIANTS)
def test_shapes_and_fusion_weights(variant):
    predictor = built(variant)
    batch = Batch.from_scenes([scene(3), scene(1, seed=1)])
    samples = predictor.predict(batch, num_samples=5, seed=0)
    assert samples.shape == (2, 5, PRED_LEN, 2) and samples.dtype == np.float64
    weights = predictor.fusion_weights(batch, num_samples=5)
    assert weights.shape == (2, 5, 5, PRED_LEN, predictor.network.hidden)
    assert ((weights >= 0) & (weights <= 1)).all()
    assert (weights[:, :, 0] == 0).all() and (weights[1, :, 3:] == 0).all()
    assert not np.allclose(samples[:, 0], samples[:, 1]), "the noise must make samples differ"


@pytest.mark.parametrize("variant", VARIANTS)
def test_a_padded_vehicle_changes_nothing(variant):
    predictor = built(variant)
    alone = Batch.from_scenes([scene(1, seed=1)])
    padded = Batch.from_scenes([scene(1, seed=1), scene(4)])  # window 0 padded from 3 to 6 vehicles
    assert padded.obs.shape[2] == 6
    np.testing.assert_allclose(predictor.predict(padded, 4, seed=3)[0], predictor.predict(alone, 4, seed=3)[0], atol=1e-5)


def test_ours_ignores_the_order_of_the_other_vehicles():
    predictor = built("ours")
    original = scene(4)
    order = [0, 1, 5, 3, 2, 4]
    permuted = Scene(original.obs[:, order], original.classes[order], original.future, original.source, original.start_frame)
    a = predictor.predict(Batch.from_scenes([original]), 6, seed=1)
    b = predictor.predict(Batch.from_scenes([permuted]), 6, seed=1)
    np.testing.assert_allclose(a, b, atol=1e-4)


def test_noise_is_an_explicit_input_of_a_deterministic_forward():
    network = built("ours").network
    batch = Batch.from_scenes([scene(2)])
    inputs = (
        torch.from_numpy(batch.obs.astype(np.float32)),
        torch.from_numpy(batch.classes.astype(np.int64)),
        torch.from_numpy(batch.mask.astype(np.float32)),
    )
    noise = torch.randn(1, 3, network.input_channels)
    with torch.no_grad():
        assert torch.equal(network(*inputs, noise), network(*inputs, noise))
        assert network(*inputs, noise).shape == (1, 3, PRED_LEN, 2)


def test_paper_network_follows_the_papers_noise_kernel_and_first_frame():
    """The paper's 3x3 noise kernel is the 1x3 map with the paper's initial scale; its first frame has no classes."""
    paper, ours = built("paper").network, built("ours").network
    assert paper.noise_cnn.weight.shape[2:] == (3, 3)
    assert float(paper.noise_cnn.weight.detach().abs().max()) <= (20 * 9) ** -0.5  # PyTorch's default bound, fan-in 180
    middle_row = torch.nn.Conv2d(20, 10, (1, 3), padding=(0, 1))
    with torch.no_grad():
        middle_row.weight.copy_(paper.noise_cnn.weight[:, :, 1:2])
        middle_row.bias.copy_(paper.noise_cnn.bias)
        condition = torch.randn(4, 20, 1, 2)
        assert torch.allclose(paper.noise_cnn(condition), middle_row(condition))

    batch = Batch.from_scenes([scene(2)])
    classes, mask = torch.from_numpy(batch.classes.astype(np.int64)), torch.from_numpy(batch.mask.astype(np.float32))
    feats = torch.zeros(1, 10, 4, 2)  # both with the paper's two input channels
    paper_in, ours_in = paper.class_inputs(feats, classes, mask), ours.class_inputs(feats, classes, mask)  # [1, 5, T_obs, N]
    assert float(paper_in[0, 2:, 0].abs().sum()) == 0
    assert torch.equal(paper_in[:, :, 1:], ours_in[:, :, 1:])
    assert torch.equal(ours_in[0, 2:, 0].sum(0), torch.ones(4))


def test_imle_loss_on_a_hand_made_case():
    truth = torch.zeros(1, 1, 2)
    samples = torch.tensor([[[[2.0, 0.0]], [[1.0, 0.0]], [[4.0, 0.0]]]])  # [B=1, K=3, T=1, 2]
    loss, parts = imle_loss(samples, truth, triplet_weight=1e-4)
    # closest (1, 0): MSE 0.5; triplet MSE(closest, second (2, 0)) - MSE(closest, furthest (4, 0)) = 0.5 - 4.5
    assert parts == pytest.approx({"fit": 0.5, "triplet": -4.0})
    assert float(loss) == pytest.approx(0.5 - 4e-4)
    # The default recipe's all-samples term: the mean MSE over the three samples, (2 + 0.5 + 8) / 3.
    loss, parts = imle_loss(samples, truth, triplet_weight=0.0, all_samples_weight=0.1)
    assert parts["all_samples"] == pytest.approx(3.5)
    assert float(loss) == pytest.approx(0.5 + 0.35)


def test_across_weight_counts_the_error_beside_the_true_path_more():
    # The ego drives along +x, then stands still: across is +y, then no direction.
    truth = torch.tensor([[[5.0, 0.0], [5.0, 0.0]]])
    assert across_true_path(truth).tolist() == [[[0.0, 1.0], [0.0, 0.0]]]
    beside = torch.tensor([[[[5.0, 2.0], [5.0, 0.0]]]])  # 2 ft beside the path at the first step
    ahead = torch.tensor([[[[7.0, 0.0], [5.0, 0.0]]]])  # 2 ft ahead of it
    across = across_true_path(truth)
    for samples in (beside, ahead):
        assert imle_loss(samples, truth, 0.0, across=across, across_weight=1.0)[1]["fit"] == pytest.approx(1.0)  # 4 / (T x 2)
    assert imle_loss(beside, truth, 0.0, across=across, across_weight=3.0)[1]["fit"] == pytest.approx(3.0)
    assert imle_loss(ahead, truth, 0.0, across=across, across_weight=3.0)[1]["fit"] == pytest.approx(1.0)
    # Where the ego stands still the loss stays plain MSE, whatever the weight.
    still = torch.tensor([[[[5.0, 0.0], [5.0, 2.0]]]])
    assert imle_loss(still, truth, 0.0, across=across, across_weight=3.0)[1]["fit"] == pytest.approx(1.0)
    # The closest sample is chosen by the weighted error: 1.5 ft beside loses to 2 ft ahead.
    both = torch.cat([torch.tensor([[[[5.0, 1.5], [5.0, 0.0]]]]), ahead], 1)
    assert imle_loss(both, truth, 0.0, across=across, across_weight=3.0)[1]["fit"] == pytest.approx(1.0)


def test_wrong_horizon_and_untrained_model_are_clear_errors():
    batch = Batch.from_scenes([scene(1)])
    with pytest.raises(CheckpointError, match="untrained"):
        StgcnnPredictor().predict(batch)
    with pytest.raises(OptionError, match="predict 9 frames, asked 10 and 6"):
        built("ours", pred_len=9).predict(batch)


def train(tmp_path, recipe="default", epochs=2, resume=False, seed=0):
    dataset = tiny_synthetic()
    predictor = StgcnnPredictor()
    config = TrainConfig(out_dir=tmp_path, horizon="3s", seed=seed, epochs=epochs, resume=resume, recipe=recipe)
    report = ImleTrainer(config).fit(predictor, dataset.windows("train", "3s").batch, dataset.windows("val", "3s").batch)
    return predictor, report


def state_of(predictor):
    return {k: v.clone() for k, v in predictor.network.state_dict().items()}


def test_short_training_lowers_the_loss(tmp_path):
    _, report = train(tmp_path, epochs=3)
    losses = [json_line["loss"] for json_line in read_log(tmp_path)]
    assert len(losses) == 3 and losses[-1] < losses[0]
    assert report.summary["epochs"] == 3 and (tmp_path / training.CONFIG_FILE).exists()


def read_log(run_dir):
    import json

    return [json.loads(line) for line in (run_dir / training.LOG_FILE).read_text().splitlines()]


def test_resume_after_a_kill_gives_the_uninterrupted_model(tmp_path, monkeypatch):
    straight, _ = train(tmp_path / "straight", epochs=3)

    calls = []

    def killed_after_first_epoch(self, record, best_epoch):
        calls.append(record["epoch"])
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(training._Progress, "epoch", killed_after_first_epoch)
        with pytest.raises(KeyboardInterrupt):
            train(tmp_path / "resumed", epochs=3)
    assert calls == [0] and len(read_log(tmp_path / "resumed")) == 1
    resumed, report = train(tmp_path / "resumed", epochs=3, resume=True)
    assert report.summary["resumed_from_epoch"] == 1
    for name, value in state_of(straight).items():
        assert torch.equal(value, state_of(resumed)[name]), name
    without_timing = [
        [{k: v for k, v in r.items() if k != "train_seconds"} for r in read_log(tmp_path / run)] for run in ("straight", "resumed")
    ]
    assert without_timing[0] == without_timing[1]


def test_resume_with_other_settings_or_nothing_to_resume_fails(tmp_path):
    with pytest.raises(CheckpointError, match="nothing to resume"):
        train(tmp_path, epochs=1, resume=True)
    train(tmp_path, epochs=1)
    with pytest.raises(CheckpointError, match="other settings"):
        train(tmp_path, epochs=2, resume=True)
    with pytest.raises(OptionError, match="already holds a training run"):
        train(tmp_path, epochs=1)


def test_a_crash_while_writing_a_checkpoint_leaves_the_previous_one(tmp_path, monkeypatch):
    written = []
    real_fsync = os.fsync

    def fsync_then_crash_on_second_checkpoint(fd):
        real_fsync(fd)
        written.append(fd)
        if len(written) == 3:  # checkpoint, log, then the second checkpoint
            raise OSError("disk gone")

    with monkeypatch.context() as patch:
        patch.setattr(os, "fsync", fsync_then_crash_on_second_checkpoint)
        with pytest.raises(OutputError, match="disk gone"):
            train(tmp_path, epochs=2)
    state = training.read_torch_file(tmp_path / training.STATE_FILE)
    assert len(__import__("json").loads(state["history"])) == 1
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    _, report = train(tmp_path, epochs=2, resume=True)
    assert report.summary["epochs"] == 2


def test_save_load_round_trip_and_weights_only_loading(tmp_path):
    predictor = built("paper")
    predictor.save(tmp_path)
    batch = Batch.from_scenes([scene(2), scene(1, seed=2)])
    np.testing.assert_array_equal(StgcnnPredictor.load(tmp_path).predict(batch, 4), predictor.predict(batch, 4))

    weights = tmp_path / "stgcnn.pt"
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="truncated or foreign PyTorch file"):
        StgcnnPredictor.load(tmp_path)
    buffer = io.BytesIO()
    torch.save({"record": replace}, buffer)  # a function: only a full unpickler would rebuild it
    weights.write_bytes(buffer.getvalue())
    with pytest.raises(CheckpointError, match="truncated or foreign PyTorch file"):
        StgcnnPredictor.load(tmp_path)
    with pytest.raises(CheckpointError, match="missing"):
        StgcnnPredictor.load(tmp_path / "nowhere")


def test_cli_trains_and_evaluates_stgcnn(tmp_path):
    from click.testing import CliRunner

    from followme_cli.main import cli

    run = tmp_path / "run"
    data = ["--dataset", "synthetic"]
    result = CliRunner().invoke(
        cli, ["train", "--predictor", "followme-stgcnn", "--horizon", "3s", "--epochs", "1", "--out", str(run), *data]
    )
    assert result.exit_code == 0, result.output
    result = CliRunner().invoke(cli, ["eval", "--predictor", "stgcnn", "--checkpoint", str(run), "--metrics", "ade,fde", "--json", *data])
    assert result.exit_code == 0, result.output
    assert '"ade"' in result.output


def test_each_variant_is_a_module_with_its_network():
    import importlib

    from followme_plugins.predictors.stgcnn_network import StgcnnNetwork

    for variant, module in StgcnnPredictor.variants.items():
        network = importlib.import_module(module).Network
        assert issubclass(network, StgcnnNetwork) and built(variant).network.__class__ is network
    with pytest.raises(OptionError, match="variant: 'wide' is not one of paper, ours"):
        built("wide")


def test_checkpoints_from_before_named_variants_load_as_their_variant():
    import json

    from followme_plugins.predictors.stgcnn import settings_from_flags

    root = __import__("pathlib").Path(__file__).resolve().parents[1] / "models_onnx" / "checkpoints"
    network = json.loads((root / "stgcnn-paper-3s" / "stgcnn.json").read_text())["network"]
    assert "variant" not in network and settings_from_flags(network).variant == "paper"
    # The record stgcnn-default-5s shipped with before its sample spread was stored (commit 0a6134d).
    ours = {
        "cv_residual": True,
        "displacement_scale_ft": 5.0,
        "ego_frame": True,
        "head_hidden": 32,
        "hidden": 16,
        "noise_on_all_vehicles": False,
        "obs_len": 10,
        "position_scale_ft": 100.0,
        "pred_len": 50,
        "relative_positions": True,
        "vehicle_kernel": 1,
    }
    assert settings_from_flags(ours).variant == "ours"
    with pytest.raises(OptionError, match="none of the variants"):
        settings_from_flags({"pred_len": 30, "hidden": 3})


def test_paper_recipe_takes_the_published_per_horizon_triplet_weight(tmp_path):
    """The published runs' args.pkl: w_trip 1e-4 at 3 s and 8 s, 1e-5 at 5 s."""
    weights = {h: ImleTrainer(TrainConfig(out_dir=tmp_path, horizon=h, recipe="paper")).recipe.triplet_weight for h in ("3s", "5s", "8s")}
    assert weights == {"3s": 1e-4, "5s": 1e-5, "8s": 1e-4}
