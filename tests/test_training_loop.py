"""The shared training loop: model selection (per epoch, ours; within epochs, the paper's rule) and divergence."""

import json

import pytest

torch = pytest.importorskip("torch", reason="the training loop needs the train extra (torch)")

from followme_core.errors import CheckpointError, OptionError, TrainingDivergedError  # noqa: E402
from followme_core.testing import example_batch  # noqa: E402
from followme_core.train.loop import LOG_FILE, STATE_FILE, fit, read_torch_file  # noqa: E402
from followme_core.train.recipe import BestOnValidation, EveryWindows, LoopSettings  # noqa: E402

SETTINGS = LoopSettings(epochs=4, batch_size=8)

#: 36 windows in minibatches of 8: checks every 16 windows fall after the 2nd and 4th step.
TRAIN = example_batch(36, seed=1)


def last_step(batch):
    """``[B, 2]`` the ego's last observed displacement, feet: a small, well-scaled input."""
    return torch.tensor(batch.obs[:, -1, 0] - batch.obs[:, -2, 0], dtype=torch.float32)


def scripted(values):
    """A score function returning ``values`` one after another as ``{"loss": v}``."""
    remaining = list(values)
    return lambda: {"loss": remaining.pop(0)}


def run(tmp_path, settings, validate, selection=None, check=None, resume=False, epoch_factor=lambda epoch: 1.0):
    """``fit`` of a small linear model; its loss is multiplied by ``epoch_factor(epoch)``."""
    torch.manual_seed(0)
    model = torch.nn.Linear(2, 2)

    def loss(batch, epoch):
        return model(last_step(batch)).pow(2).mean() * epoch_factor(epoch), {}

    return fit(model, loss, TRAIN, validate, settings, 0, tmp_path, resume, selection=selection, check=check)


def test_per_epoch_selection_keeps_the_lowest_score(tmp_path):
    result = run(tmp_path, SETTINGS, scripted([5.0, 3.0, 4.0, 3.5]), BestOnValidation(on="loss"))
    assert (result.best_epoch, result.best_scores) == (1, {"loss": 3.0})


def test_min_gain_needs_a_relative_improvement(tmp_path):
    result = run(tmp_path, SETTINGS, scripted([10.0, 9.8, 9.5, 9.4]), BestOnValidation(on="loss", min_gain=0.03))
    # 9.8 is only 2% below 10; 9.5 is 5% below; 9.4 is 1% below 9.5.
    assert (result.best_epoch, result.best_scores) == (2, {"loss": 9.5})


def test_the_papers_rule_checks_within_epochs_from_its_first_epoch(tmp_path):
    selection = EveryWindows(on="loss", min_gain=0.03, every_windows=16, from_epoch=1)
    check = scripted([10.0, 9.9, 9.0, 8.9])  # epoch 1: two checks, epoch 2: two checks
    result = run(tmp_path, LoopSettings(epochs=3, batch_size=8), lambda: {"ade": 1.0}, selection, check)
    assert (result.best_epoch, result.best_scores) == (2, {"loss": 9.0})
    log = [json.loads(line) for line in (tmp_path / LOG_FILE).read_text().splitlines()]
    assert log[0]["checks"] == []
    assert [(c["windows"], c["loss"], c["selected"]) for c in log[1]["checks"]] == [(16, 10.0, True), (32, 9.9, False)]
    assert [c["selected"] for c in log[2]["checks"]] == [True, False]


def test_without_any_check_the_last_epochs_model_stands_in(tmp_path):
    selection = EveryWindows(on="loss", every_windows=16, from_epoch=5)
    result = run(tmp_path, LoopSettings(epochs=2, batch_size=8), lambda: {"ade": 2.0}, selection, scripted([]))
    assert (result.best_epoch, result.best_scores) == (1, {"ade": 2.0})


def test_resume_keeps_the_selection_state(tmp_path):
    settings, selection = LoopSettings(epochs=3, batch_size=8), BestOnValidation(on="loss", min_gain=0.03)
    whole = run(tmp_path / "whole", settings, scripted([10.0, 9.9, 9.8]), selection)
    with pytest.raises(IndexError):  # the third validation fails: the run stops after two saved epochs
        run(tmp_path / "split", settings, scripted([10.0, 9.9]), selection)
    resumed = run(tmp_path / "split", settings, scripted([9.8]), selection, resume=True)
    # 9.8 is 2% below the epoch-0 model restored from the checkpoint, so that model stays selected.
    assert (resumed.best_epoch, resumed.best_scores) == (whole.best_epoch, whole.best_scores) == (0, {"loss": 10.0})


def test_bad_selection_settings_are_refused():
    with pytest.raises(OptionError, match="min_gain"):
        BestOnValidation(min_gain=1.5)
    with pytest.raises(OptionError, match="every_windows"):
        EveryWindows(every_windows=0)


def test_a_nan_loss_stops_training_with_the_last_good_epoch_kept(tmp_path):
    with pytest.raises(TrainingDivergedError, match=r"loss nan at epoch 2, step 1; .*train_state.pt holds epoch 1"):
        run(
            tmp_path,
            LoopSettings(epochs=3, batch_size=8),
            lambda: {"ade": 1.0},
            epoch_factor=lambda epoch: float("nan") if epoch == 1 else 1.0,
        )
    assert len(json.loads(read_torch_file(tmp_path / STATE_FILE)["history"])) == 1


@pytest.mark.parametrize("drop_last, sizes", [(False, [8, 8, 8, 8, 4]), (True, [8, 8, 8, 8])])
def test_drop_last_skips_the_short_minibatch_as_the_papers_loop_does(tmp_path, drop_last, sizes):
    torch.manual_seed(0)
    model = torch.nn.Linear(2, 2)
    seen = []

    def loss(batch, epoch):
        seen.append(len(batch))
        return model(last_step(batch)).pow(2).mean(), {}

    fit(model, loss, TRAIN, lambda: {"ade": 1.0}, LoopSettings(epochs=1, batch_size=8, drop_last=drop_last), 0, tmp_path)
    assert seen == sizes
    with pytest.raises(OptionError, match="leaves no full minibatch of the 36"):
        fit(model, loss, TRAIN, lambda: {"ade": 1.0}, LoopSettings(epochs=1, batch_size=64, drop_last=True), 0, tmp_path / "big")


def test_resume_with_other_settings_names_the_setting(tmp_path):
    selection = BestOnValidation(on="loss")
    run(tmp_path, LoopSettings(epochs=1, batch_size=8), scripted([1.0]), selection)
    with pytest.raises(CheckpointError, match=r"other settings than the run was started with \(loop\.epochs: 1 -> 2\)"):
        run(tmp_path, LoopSettings(epochs=2, batch_size=8), scripted([1.0]), selection, resume=True)
