"""Social-STGCNN: graph kernel, NLL, sampler, training, the ETH/UCY data set and its protocol counts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from followme_core import Batch, CheckpointError, OptionError
from followme_core.interfaces import TrainConfig
from tests.helpers import SHARED_DATA, assert_runs_without
from followme_core.testing import check_predictor, check_sampler, example_batch
from followme_plugins.datasets.eth_ucy import SCENES, EthUcyDataset, read_tracks, scene_windows
from followme_plugins.datasets.synthetic import SyntheticDataset
from followme_plugins.predictors.social_stgcnn import SocialStgcnnPredictor, SocialStgcnnSettings, network_inputs
from followme_plugins.samplers.bivariate_gaussian import BivariateGaussianForecast, BivariateGaussianSampler
from followme_plugins.trainers.nll import AgentFutures, NllTrainer

torch = pytest.importorskip("torch")
from followme_plugins.predictors.social_stgcnn_network import MAX_STEP_NLL, adjacency, bivariate_nll, window_nll  # noqa: E402

ETH_UCY = SHARED_DATA / "eth_ucy"
#: PROTOCOL.md's test windows and pedestrian-windows.
PROTOCOL_COUNTS = {"eth": (70, 181), "hotel": (301, 1053), "univ": (947, 24334), "zara1": (602, 2253), "zara2": (921, 5833)}


def _graph() -> tuple[torch.Tensor, torch.Tensor]:
    """One step, agents 0..2 real and 3 padding: v0 = v2 (coincident), |v1 - v0| = |v1 - v2| = 5."""
    velocity = torch.tensor([[[[0.0, 0.0], [3.0, 4.0], [0.0, 0.0], [0.0, 0.0]]]], dtype=torch.float64)
    return velocity, torch.tensor([[1.0, 1.0, 1.0, 0.0]], dtype=torch.float64)


def test_adjacency_laplacian_is_networkx_normalized_laplacian_of_kernel_plus_self_loops():
    # W = [[1, .2, 0], [.2, 1, .2], [0, .2, 1]]: coincident vectors get 0, degrees 1.2, 1.4, 1.2.
    off = -0.2 / math.sqrt(1.2 * 1.4)
    expected = np.array([[0.2 / 1.2, off, 0, 0], [off, 0.4 / 1.4, off, 0], [0, off, 0.2 / 1.2, 0], [0, 0, 0, 0]])
    graph = adjacency(*_graph(), "laplacian")[0, 0].numpy()
    np.testing.assert_allclose(graph, expected, atol=1e-12)


def test_adjacency_symmetric_is_the_papers_formula():
    off = 0.2 / math.sqrt(1.2 * 1.4)
    expected = np.array([[1 / 1.2, off, 0, 0], [off, 1 / 1.4, off, 0], [0, off, 1 / 1.2, 0], [0, 0, 0, 0]])
    np.testing.assert_allclose(adjacency(*_graph(), "symmetric")[0, 0].numpy(), expected, atol=1e-12)


def test_adjacency_first_step_has_no_edges():
    # Every first displacement is 0: all vectors coincide, so only self-loops remain, and the Laplacian is 0.
    velocity = torch.zeros(1, 1, 3, 2)
    assert torch.equal(adjacency(velocity, torch.ones(1, 3), "laplacian"), torch.zeros(1, 1, 3, 3))
    assert torch.equal(adjacency(velocity, torch.ones(1, 3), "symmetric"), torch.eye(3)[None, None])


def test_bivariate_nll_matches_the_closed_form():
    mean, std, corr = torch.tensor([1.0, 2.0]), torch.tensor([2.0, 0.5]), torch.tensor(0.5)
    target = torch.tensor([2.0, 1.0])
    cov = np.array([[4.0, 0.5], [0.5, 0.25]])
    error = np.array([1.0, -1.0])
    expected = 0.5 * error @ np.linalg.inv(cov) @ error + 0.5 * np.log(np.linalg.det(cov)) + np.log(2 * np.pi)
    assert float(bivariate_nll(target, mean, std, corr)) == pytest.approx(expected, rel=1e-6)
    assert float(bivariate_nll(mean, mean, torch.ones(2), torch.tensor(0.0))) == pytest.approx(math.log(2 * math.pi))
    assert float(bivariate_nll(mean + 1e4, mean, torch.ones(2), torch.tensor(0.0))) == pytest.approx(MAX_STEP_NLL)


def test_window_nll_weights_windows_equally_and_ignores_unknown_agents_even_when_extreme():
    target = torch.zeros(2, 1, 3, 2)
    mean = torch.zeros(2, 1, 3, 2)
    mean[0, 0, 1] = torch.tensor([3.0, 4.0])  # window 0, agent 1: NLL log(2 pi) + 12.5
    std = torch.ones(2, 1, 3, 2)
    std[:, :, 2] = float("inf")  # unknown agents with an overflowed std must not matter
    std.requires_grad_()
    corr = torch.zeros(2, 1, 3)
    known = torch.tensor([[True, True, False], [True, False, False]])
    loss = window_nll(target, mean, std, corr, known)
    base = math.log(2 * math.pi)
    assert loss.item() == pytest.approx(((base + base + 12.5) / 2 + base) / 2)
    loss.backward()
    assert torch.isfinite(std.grad).all() and (std.grad[:, :, 2] == 0).all()


def _one_window_batch(pred_len: int = 4) -> Batch:
    return Batch(np.zeros((1, 3, 1, 2)), np.zeros((1, 1), np.int8), np.ones((1, 1), bool), pred_len, np.zeros((1, pred_len, 2)), ("w",))


def test_bivariate_gaussian_sampler_moments():
    batch = _one_window_batch()
    mean = np.array([[[1.0, -2.0], [0.5, 0.5], [0.0, 1.0], [2.0, 0.0]]])
    std = np.array([[[0.5, 2.0], [1.0, 1.0], [0.1, 0.3], [1.5, 0.5]]])
    corr = np.array([[0.8, -0.5, 0.0, 0.3]])
    forecast = BivariateGaussianForecast(np.array([[10.0, 20.0]]), mean, std, corr)
    samples = BivariateGaussianSampler().sample(forecast, batch, 40000, seed=1)  # [1, K, T, 2]
    steps = np.diff(np.concatenate([np.broadcast_to([[[[10.0, 20.0]]]], (1, 40000, 1, 2)), samples], axis=2), axis=2)[0]
    np.testing.assert_allclose(steps.mean(0), mean[0], atol=0.03)
    np.testing.assert_allclose(steps.std(0), std[0], rtol=0.02)
    measured = [np.corrcoef(steps[:, t, 0], steps[:, t, 1])[0, 1] for t in range(4)]
    np.testing.assert_allclose(measured, corr[0], atol=0.02)
    # Steps are independent, as the authors draw them.
    assert abs(np.corrcoef(steps[:, 0, 0], steps[:, 1, 0])[0, 1]) < 0.02
    check_sampler(BivariateGaussianSampler(), forecast, batch)


def _built(pred_len: int = 12, obs_len: int = 10, normalization: str = "laplacian") -> SocialStgcnnPredictor:
    torch.manual_seed(0)
    predictor = SocialStgcnnPredictor()
    predictor.build(SocialStgcnnSettings(pred_len=pred_len, obs_len=obs_len, normalization=normalization, displacement_scale=5.0), "test")
    return predictor


@pytest.mark.parametrize("normalization", ["laplacian", "symmetric"])
def test_predictor_conforms_when_built(normalization):
    check_predictor(_built(normalization=normalization))


def test_padding_changes_nothing_in_training_mode_statistics_either():
    predictor = _built()
    batch = example_batch()
    network = predictor.network.train()
    obs, mask, _ = network_inputs(batch)
    padded_obs, padded_mask, _ = network_inputs(
        Batch(
            np.pad(batch.obs, ((0, 0), (0, 0), (0, 3), (0, 0))),
            np.pad(batch.classes, ((0, 0), (0, 3)), constant_values=2),
            np.pad(batch.mask, ((0, 0), (0, 3))),
            batch.pred_len,
            batch.future,
        )
    )
    mean, _, _ = network(obs, mask)
    padded_mean, _, _ = network(padded_obs, padded_mask)
    torch.testing.assert_close(padded_mean[:, :, : obs.shape[2]], mean)


def test_save_load_round_trip(tmp_path):
    predictor, batch = _built(), example_batch()
    predictor.save(tmp_path)
    np.testing.assert_allclose(SocialStgcnnPredictor.load(tmp_path).predict(batch, 3, 1), predictor.predict(batch, 3, 1))
    (tmp_path / "social_stgcnn.pt").write_bytes(b"not a model")
    with pytest.raises(CheckpointError, match="social_stgcnn.pt"):
        SocialStgcnnPredictor.load(tmp_path)


def test_untrained_and_wrong_horizon_errors():
    with pytest.raises(CheckpointError, match="untrained"):
        SocialStgcnnPredictor().predict(example_batch())
    with pytest.raises(OptionError, match="predict 30 steps, asked 10 and 12"):
        _built(pred_len=30).predict(example_batch())
    with pytest.raises(OptionError, match="normalization"):
        SocialStgcnnSettings(pred_len=12, normalization="random-walk")


def test_plugin_modules_do_not_import_torch():
    assert_runs_without(
        ("torch",),
        "import followme_plugins.predictors.social_stgcnn, followme_plugins.trainers.nll, "
        "followme_plugins.samplers.bivariate_gaussian, followme_plugins.datasets.eth_ucy",
    )


def test_short_training_lowers_the_loss(tmp_path):
    torch.set_num_threads(1)
    data = SyntheticDataset(num_recordings=(2, 1, 1), duration_s=40.0, windows="all", use_cache=False)
    train, val = data.windows("train", "3s").batch, data.windows("val", "3s").batch
    predictor = SocialStgcnnPredictor()
    report = NllTrainer(TrainConfig(out_dir=tmp_path, horizon="3s", epochs=6), recipe="paper").fit(predictor, train, val)
    history = [float(line.split('"loss": ')[1].split(",")[0]) for line in (tmp_path / "train_log.jsonl").read_text().splitlines()]
    assert report.summary["epochs"] == 6 and history[-1] < history[0]
    assert predictor.predict(val[:2], 5, 0).shape == (2, 5, 30, 2)


def _tracks_file(tmp_path: Path) -> Path:
    """25 frames; pedestrian 1 throughout, 2 in frames 0..19 only, 3 throughout, 4 in frames 0..9 only."""
    lines = []
    for f in range(25):
        for ped in (1, 2, 3, 4):
            if (ped == 2 and f >= 20) or (ped == 4 and f >= 10):
                continue
            lines.append(f"{10 * f}\t{ped}\t{ped + 0.1 * f:.5f}\t{-ped + 0.012345 * f}")
    path = tmp_path / "toy.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_scene_windows_lay_out_one_row_per_pedestrian(tmp_path):
    starts, obs, mask, future = scene_windows(*read_tracks(_tracks_file(tmp_path)))
    # Start 0: pedestrians 1, 2, 3; starts 1..5: 1 and 3.
    assert starts.tolist() == [0, 0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5]
    assert mask[:3].all() and mask[3:, :2].all() and not mask[3:, 2].any()
    np.testing.assert_allclose(obs[:3, 0, :, 0], [[1, 2, 3], [2, 1, 3], [3, 1, 2]])
    np.testing.assert_allclose(future[1, :, 0], 2 + 0.1 * np.arange(8, 20))
    assert obs[0, 1, 0, 1] == pytest.approx(-1 + 0.0123)  # rounded to 4 decimals


def test_agent_futures_recovers_every_pedestrians_future(tmp_path):
    starts, obs, mask, future = scene_windows(*read_tracks(_tracks_file(tmp_path)))
    classes = np.where(np.arange(3) == 0, 0, 2)[None].repeat(len(starts), 0).astype(np.int8)
    batch = Batch(obs, classes, mask, 12, future, ("toy.txt",) * len(starts), starts)
    agents = AgentFutures.of(batch)
    assert len(agents.windows) == 6 and agents.known.sum() == 13
    np.testing.assert_allclose(agents.targets[0, 0, :, 0], [1 + 0.8 - (1 + 0.7), 0.1, 0.1])
    np.testing.assert_array_equal(agents.rows(batch[[3, 0]]), [1, 0])


def test_eth_ucy_rejects_unknown_scene_and_says_where_data_is_missing(tmp_path):
    with pytest.raises(OptionError, match="scene: 'zara3'"):
        EthUcyDataset("zara3")
    with pytest.raises(Exception, match="ETH/UCY splits for scene 'eth' not found"):
        EthUcyDataset("eth", data_dir=tmp_path).windows("test", "4.8s")


@pytest.mark.parametrize("scene", SCENES)
def test_eth_ucy_test_counts_match_the_protocol(scene):
    if not (ETH_UCY / scene / "test").is_dir():
        pytest.skip(f"ETH/UCY splits not found at {ETH_UCY}")
    windows = EthUcyDataset(scene, data_dir=ETH_UCY).windows("test", "4.8s")
    batch = windows.batch
    assert (len(set(zip(batch.sources, batch.start_frames.tolist()))), len(batch)) == PROTOCOL_COUNTS[scene]
    assert windows.report.kept == PROTOCOL_COUNTS[scene][0]
    assert (batch.classes[:, 0] == 0).all() and (batch.classes[:, 1:][batch.mask[:, 1:]] == 2).all()


def test_cli_passes_scene_only_when_given():
    from followme_cli.options import dataset_kwargs

    assert "scene" not in dataset_kwargs("followme", None, None, "intersections", False)
    assert dataset_kwargs("eth_ucy", None, None, "intersections", False, "hotel")["scene"] == "hotel"


def test_onnx_export_matches_the_torch_predictor(tmp_path):
    pytest.importorskip("onnx")
    export_onnx = pytest.importorskip("followme_core.runtime.export").export_onnx
    OnnxPredictor = pytest.importorskip("followme_core.runtime").OnnxPredictor

    predictor, batch = _built(), example_batch()
    export_onnx(predictor, tmp_path / "m.onnx", "1.2s", 10, 12, 10.0)
    np.testing.assert_allclose(OnnxPredictor(tmp_path / "m.onnx").predict(batch, 4, 3), predictor.predict(batch, 4, 3), atol=1e-3)
