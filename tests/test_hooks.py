"""One test per hook: a fake plugin implements it in-process and the framework uses what it gave.

tests/test_docs.py fails when a hook has no ``test_hook_<name>`` here.
"""

import click
import numpy as np
from click.testing import CliRunner

from followme_core import Batch, Dataset, Metric, Predictor, Sampler, Trainer, TrainReport, Windows, hookimpl
from followme_core.api import create_metrics, create_predictor, open_dataset
from followme_core.scoring.evaluation import evaluate
from followme_core.testing import example_batch


class StandStill(Predictor):
    name = "stand-still"

    def predict(self, batch, num_samples=20, seed=0):
        return np.broadcast_to(batch.last_ego_position[:, None, None], (len(batch), num_samples, batch.pred_len, 2)).copy()


class Jitter(Sampler):
    name = "jitter"

    def sample(self, distribution, batch, num_samples, seed):
        rng = np.random.default_rng(seed)
        return distribution[:, None] + rng.normal(size=(len(batch), num_samples, batch.pred_len, 2))


class Count(Metric):
    name = "count"
    unit = "windows"

    def __init__(self):
        super().__init__()
        self.add_state("n", 0)

    def update(self, samples, truth):
        self.n += len(truth)

    def compute(self):
        return float(self.n)


class Nothing(Trainer):
    name = "nothing"

    def __init__(self, config=None):
        self.config = config

    def fit(self, predictor, train, val):
        return TrainReport(self.name, {"train": len(train), "val": len(val)})


class Tiny(Dataset):
    name = "tiny"
    horizons = {"1s": 12}
    frame_rate = 10.0

    def __init__(self, **options):
        self.options = options

    def windows(self, split, horizon):
        return Windows(example_batch(pred_len=self.pred_len(horizon)), {"pred_len": 12}, None)

    def info(self):
        return {"dataset": self.name}


class FakePlugin:
    @hookimpl
    def register_predictors(self, register):
        register("stand-still", StandStill)

    @hookimpl
    def register_samplers(self, register):
        register("jitter", Jitter)

    @hookimpl
    def register_trainers(self, register):
        register("nothing", Nothing)

    @hookimpl
    def register_metrics(self, register):
        register("count", Count)

    @hookimpl
    def register_datasets(self, register):
        register("tiny", Tiny)

    @hookimpl
    def register_commands(self, cli):
        @cli.command()
        def hello():
            click.echo("hello")


def test_hook_register_predictors(builtin_plugins_only):
    builtin_plugins_only.register(FakePlugin(), "fake")
    samples = create_predictor("stand-still").predict(example_batch(), 3)
    assert samples.shape == (6, 3, 12, 2)


def test_hook_register_samplers(builtin_plugins_only):
    builtin_plugins_only.register(FakePlugin(), "fake")
    batch = example_batch()
    sampler = builtin_plugins_only.create("sampler", "jitter")
    assert sampler.sample(batch.future, batch, 4, seed=0).shape == (6, 4, 12, 2)


def test_hook_register_trainers(builtin_plugins_only):
    builtin_plugins_only.register(FakePlugin(), "fake")
    trainer = builtin_plugins_only.create("trainer", "nothing", config=None)
    batch = example_batch()
    assert trainer.fit(StandStill(), batch, batch[:2]).summary == {"train": 6, "val": 2}


def test_hook_register_metrics(builtin_plugins_only):
    builtin_plugins_only.register(FakePlugin(), "fake")
    result = evaluate(StandStill(), example_batch(), create_metrics(["count", "ade"]), num_samples=2, batch_size=4)
    assert result.metrics["count"] == 6.0


def test_hook_register_datasets(builtin_plugins_only):
    builtin_plugins_only.register(FakePlugin(), "fake")
    dataset = open_dataset("tiny", data_dir="x")
    assert isinstance(dataset.windows("test", "1s").batch, Batch) and dataset.options == {"data_dir": "x"}


def test_hook_register_commands(builtin_plugins_only):
    from followme_cli.main import cli

    builtin_plugins_only.register(FakePlugin(), "fake")
    assert CliRunner().invoke(cli, ["hello"]).output == "hello\n"
    assert "hello" in CliRunner().invoke(cli, ["--help"]).output
