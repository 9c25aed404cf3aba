"""Data-parallel training: 2 gloo workers on 127.0.0.1 against 1, resume, and a worker that dies."""

import json
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="distributed training needs the train extra (torch)")

from followme_core.train.distributed import DistributedError, rank_and_world_size, run_workers  # noqa: E402
from followme_core.testing import example_batch  # noqa: E402
from followme_core.train.loop import LOG_FILE, STATE_FILE, fit, read_torch_file  # noqa: E402
from followme_core.train.recipe import LoopSettings  # noqa: E402

SETTINGS = LoopSettings(epochs=3, batch_size=8, optimizer="adam", lr=0.05)


class Linear(torch.nn.Module):
    """Predicts the future from the ego's observed positions, relative to the last one."""

    def __init__(self, obs_len=10, pred_len=12):
        super().__init__()
        self.layer = torch.nn.Linear(obs_len * 2, pred_len * 2)
        self.pred_len = pred_len

    def forward(self, batch):
        origin = batch.last_ego_position[:, None]
        obs = torch.tensor((batch.obs[:, :, 0] - origin).reshape(len(batch), -1), dtype=torch.float32)
        return self.layer(obs).reshape(len(batch), self.pred_len, 2), torch.tensor(batch.future - origin, dtype=torch.float32)


def train_linear(run_dir, epochs=3, die_at_epoch=None, resume=False):
    torch.manual_seed(0)
    model = Linear()
    rank, _ = rank_and_world_size()

    def loss(batch, epoch):
        if epoch == die_at_epoch and rank == 1:
            os._exit(3)
        prediction, truth = model(batch)
        value = (prediction - truth).pow(2).mean((1, 2)).mean()
        return value, {"rmse": float(value.detach().sqrt())}

    def validate():
        with torch.no_grad():
            prediction, truth = model(example_batch(8, seed=9))
            return {"ade": float((prediction - truth).norm(dim=-1).mean())}

    fit(model, loss, example_batch(36, seed=1), validate, LoopSettings(**{**SETTINGS.__dict__, "epochs": epochs}), 0, run_dir, resume)


def losses(run_dir):
    return [(r["loss"], r["val"]["ade"]) for r in map(json.loads, (run_dir / LOG_FILE).read_text().splitlines())]


def test_two_workers_follow_the_one_worker_loss_curve(tmp_path):
    train_linear(tmp_path / "one")
    run_workers(2, train_linear, tmp_path / "two")
    np.testing.assert_allclose(losses(tmp_path / "two"), losses(tmp_path / "one"), rtol=1e-4)
    assert [json.loads(line)["workers"] for line in (tmp_path / "two" / LOG_FILE).read_text().splitlines()] == [2, 2, 2]


def test_distributed_resume_after_a_crash_equals_an_uninterrupted_run(tmp_path):
    run_workers(2, train_linear, tmp_path / "whole")
    with pytest.raises(DistributedError):
        run_workers(2, train_linear, tmp_path / "split", 3, 2)
    run_workers(2, train_linear, tmp_path / "split", 3, None, True)
    np.testing.assert_allclose(losses(tmp_path / "split"), losses(tmp_path / "whole"), rtol=1e-6)


def test_a_dying_worker_stops_the_run_and_leaves_the_checkpoint_loadable(tmp_path, monkeypatch):
    monkeypatch.setenv("FOLLOWME_DIST_TIMEOUT", "30")
    with pytest.raises(DistributedError, match=r"training worker \d (died|failed)"):
        run_workers(2, train_linear, tmp_path / "run", 3, 1)
    state = read_torch_file(tmp_path / "run" / STATE_FILE)
    assert len(json.loads(state["history"])) == 1


@pytest.mark.slow
def test_cli_nproc_2_trains_stgcnn_like_one_worker(tmp_path):
    from click.testing import CliRunner

    from followme_cli.main import cli

    for name, nproc in (("one", "1"), ("two", "2")):
        args = [
            "train",
            "--predictor",
            "stgcnn",
            "--dataset",
            "synthetic",
            "--horizon",
            "3s",
            "--epochs",
            "2",
            "--out",
            str(tmp_path / name),
            "--nproc",
            nproc,
            "--json",
        ]
        result = CliRunner().invoke(cli, args)
        assert result.exit_code == 0, result.output
    np.testing.assert_allclose(losses(tmp_path / "two"), losses(tmp_path / "one"), rtol=1e-4)
    assert (tmp_path / "two" / "run.json").exists()
