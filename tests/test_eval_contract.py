"""`followme eval` checks each batch's predictions against the predictor contract (issue 19,
item 7), refuses a split with no windows, and a hook's import error names the hook (item 8)."""

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core import Batch, Dataset, Predictor, hookimpl
from followme_core.scoring.evaluation import check_predictions
from followme_core.interfaces import FilterReport, Windows
from followme_core.plugin_system.manager import FollowMePlugins
from followme_core.testing import example_batch

SYNTHETIC = ("--dataset", "synthetic")


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def positions(batch, num_samples):
    """Constant-velocity positions ``[B, K, T, 2]`` with a little spread across samples."""
    last = batch.last_ego_position
    velocity = batch.obs[:, -1, 0] - batch.obs[:, -2, 0]
    steps = np.arange(1, batch.pred_len + 1)[None, None, :, None]
    spread = np.linspace(0.9, 1.1, num_samples)[None, :, None, None]
    return last[:, None, None] + velocity[:, None, None] * steps * spread


BREACHES = {
    "list": lambda s, b: s.tolist(),
    "integers": lambda s, b: s.round().astype(np.int64),
    "displacements": lambda s, b: s - b.last_ego_position[:, None, None],
    "swapped": lambda s, b: s.transpose(0, 2, 1, 3).copy(),
}


class Breaking(Predictor):
    name = "breaking"

    def __init__(self, breach: str = "none") -> None:
        self.breach = breach

    def predict(self, batch, num_samples=20, seed=0):
        samples = positions(batch, num_samples)
        if self.breach == "nan":
            samples[3, 1, 5, 0] = np.nan
            return samples
        return BREACHES[self.breach](samples, batch) if self.breach in BREACHES else samples


class Empty(Dataset):
    name = "empty"
    horizons = {"3s": 30}
    frame_rate = 10.0

    def __init__(self, **options) -> None:
        pass

    def windows(self, split, horizon):
        batch = Batch(np.zeros((0, 10, 2, 2)), np.zeros((0, 2), np.int64), np.zeros((0, 2), bool), 30, np.zeros((0, 30, 2)))
        return Windows(batch, {"pred_len": 30, "obs_len": 10}, FilterReport(candidates=4, removed={"intersections": 4}))

    def info(self):
        return {}


class TestPlugin:
    @hookimpl
    def register_predictors(self, register):
        register("breaking", Breaking)

    @hookimpl
    def register_datasets(self, register):
        register("empty", Empty)


@pytest.fixture
def plugins(builtin_plugins_only):
    builtin_plugins_only.register(TestPlugin(), "contract-test")
    return builtin_plugins_only


def test_contract_keeping_predictions_pass(plugins):
    result = run("eval", "--predictor", "breaking", *SYNTHETIC, "--metrics", "ade")
    assert result.exit_code == 0, result.output


@pytest.mark.parametrize(
    "breach, message",
    [
        ("list", "it returned a list, not a numpy array [B, K, T, 2]"),
        ("integers", "it returned dtype int64; positions are floats"),
        ("displacements", "a sample's first step lies"),
        ("swapped", "a sample's first step lies"),
    ],
)
def test_eval_refuses_predictions_that_break_the_contract(plugins, breach, message):
    # --samples 30 at 3 s: K == T, so a [B, T, K, 2] array has the right shape and only its values give it away.
    result = run(
        "eval", "--predictor", "breaking", "--predictor-option", f"breach={breach}", *SYNTHETIC, "--samples", "30", "--metrics", "ade"
    )
    assert result.exit_code == 1, result.output
    line = result.stderr.strip().splitlines()[-1]
    assert line.startswith("Error: predictor 'breaking' broke its contract") and message in line, line


def test_nan_names_the_window(plugins):
    result = run("eval", "--predictor", "breaking", "--predictor-option", "breach=nan", *SYNTHETIC, "--metrics", "ade")
    assert result.exit_code == 1
    line = result.stderr.strip().splitlines()[-1]
    assert "returned NaN or inf for window " in line and ".npy:" in line and "(sample 1, step 5)" in line, line


def test_the_window_named_is_the_bad_one():
    batch = example_batch()
    samples = positions(batch, 4)
    samples[2] -= batch.last_ego_position[2]  # only window 2 holds displacements
    with pytest.raises(ValueError, match=f"in window {batch.sources[2]}:{batch.start_frames[2]} a sample's first step"):
        check_predictions("p", samples, batch, 4)


def test_a_poor_but_well_formed_prediction_passes():
    # An untrained model may start far from the ego; that is a bad prediction, not a broken contract.
    batch = example_batch()
    samples = positions(batch, 4)
    samples[2, 0] += 1e3
    check_predictions("p", samples, batch, 4)


def test_a_split_with_no_windows_is_an_error(plugins):
    result = run("eval", "--predictor", "constant-velocity", "--dataset", "empty", "--json")
    assert result.exit_code == 1 and result.stdout == ""
    assert "windows: none to evaluate" in result.stderr


def test_a_hooks_import_error_names_the_hook(capsys):
    class Broken:
        @hookimpl
        def register_metrics(self, register):
            import followme_no_such_module  # noqa: F401

    manager = FollowMePlugins(load_entrypoints=False)
    manager.register(Broken(), "broken", "broken-dist", "1.0")
    manager.names("metric")
    (failure,) = manager.failures
    assert failure.error.startswith("register_metrics: ModuleNotFoundError: No module named 'followme_no_such_module'")
    assert "register_metrics" in capsys.readouterr().err
