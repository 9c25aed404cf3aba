"""Saved runs survive an upgrade: a run made by an earlier version resumes when this version only adds
settings at their defaults, and says which version made it when a setting differs; files record their version."""

import json

import pytest

torch = pytest.importorskip("torch", reason="the training loop needs the train extra (torch)")

import followme_core  # noqa: E402
from followme_core.errors import CheckpointError  # noqa: E402
from followme_core.testing import example_batch  # noqa: E402
from followme_core.train.loop import STATE_FILE, config_changes, field_defaults, fit, read_torch_file  # noqa: E402
from followme_core.train.recipe import LoopSettings  # noqa: E402

TRAIN = example_batch(16, seed=1)
RECIPE_DEFAULTS = {"recipe_settings": {"new_weight": 1.0}}


def run(tmp_path, epochs, resume=False, recipe_settings=None):
    """``fit`` of a small linear model with a recipe whose settings are ``recipe_settings``."""
    torch.manual_seed(0)
    model = torch.nn.Linear(2, 2)

    def loss(batch, epoch):
        return model(torch.tensor(batch.obs[:, -1, 0] - batch.obs[:, -2, 0], dtype=torch.float32)).pow(2).mean(), {}

    config = {"recipe_settings": recipe_settings or {"old_weight": 0.5, "new_weight": 1.0}}
    settings = LoopSettings(epochs=epochs, batch_size=8)
    return fit(model, loss, TRAIN, lambda: {"ade": 1.0}, settings, 0, tmp_path, resume, config, run_config_defaults=RECIPE_DEFAULTS)


def as_if_made_by_an_earlier_version(run_dir, drop=("new_weight",), version=None):
    """Rewrite the run's checkpoint as a version without the recipe setting(s) ``drop`` wrote it."""
    state = read_torch_file(run_dir / STATE_FILE)
    config = json.loads(state["config"])
    for name in drop:
        del config["recipe_settings"][name]
    del config["loop"]["drop_last"]  # a loop setting that came in a later release, at its default
    state["config"] = json.dumps(config, sort_keys=True)
    state.pop("followme_version")
    if version:
        state["followme_version"] = version
    torch.save(state, run_dir / STATE_FILE)


def test_the_checkpoint_records_the_version_that_wrote_it(tmp_path):
    run(tmp_path, epochs=1)
    assert read_torch_file(tmp_path / STATE_FILE)["followme_version"] == followme_core.__version__


def test_a_run_of_an_earlier_version_resumes_with_new_settings_at_their_defaults(tmp_path, capsys):
    run(tmp_path, epochs=2)
    as_if_made_by_an_earlier_version(tmp_path)
    result = run(tmp_path, epochs=2, resume=True)
    assert len(result.history) == 2
    note = capsys.readouterr().err
    assert "made by a followme before 0.2.0" in note and "loop.drop_last, recipe_settings.new_weight at their defaults" in note


def test_a_new_setting_away_from_its_default_names_the_version_that_made_the_run(tmp_path):
    run(tmp_path, epochs=2, recipe_settings={"old_weight": 0.5, "new_weight": 3.0})
    as_if_made_by_an_earlier_version(tmp_path, version="0.1.0")
    with pytest.raises(CheckpointError, match=r"made by followme 0\.1\.0.*recipe_settings\.new_weight.*followme-drive==0\.1\.0"):
        run(tmp_path, epochs=2, resume=True, recipe_settings={"old_weight": 0.5, "new_weight": 3.0})


def test_a_changed_setting_of_this_version_is_refused_as_before(tmp_path):
    run(tmp_path, epochs=2)
    with pytest.raises(
        CheckpointError, match=r"other settings than the run was started with \(recipe_settings\.old_weight: 0\.5 -> 0\.7\)"
    ):
        run(tmp_path, epochs=2, resume=True, recipe_settings={"old_weight": 0.7, "new_weight": 1.0})


def test_config_changes_tells_added_defaults_from_changes():
    saved = {"a": 1, "nested": {"x": 1}}
    current = {"a": 1, "b": 2, "c": 3, "nested": {"x": 1, "y": 0}}
    assert config_changes(saved, current, {"b": 2, "c": 0, "nested": {"y": 0}}) == (["c: unset -> 3"], ["b", "nested.y"])


def test_field_defaults_are_the_dataclass_defaults():
    assert field_defaults(LoopSettings)["drop_last"] is False and "epochs" not in field_defaults(LoopSettings)


def test_a_model_file_of_another_format_names_the_version_that_made_it(tmp_path):
    from followme_core.train.loop import load_network, save_network

    save_network(tmp_path, "net", {"format": "net/1"}, {"w": torch.zeros(1)})
    (tmp_path / "run.json").write_text(json.dumps({"followme_version": "0.1.0"}))
    with pytest.raises(CheckpointError, match=r"format 'net/1' \(made by followme 0\.1\.0\), this version reads 'net/2'"):
        load_network(tmp_path, "net", "net/2")


def test_a_window_cache_records_the_version_that_wrote_it(tmp_path):
    from followme_core.data.cache import META_FILE, save_windows
    from followme_core.interfaces import FilterReport, Windows

    save_windows(tmp_path / "entry", Windows(example_batch(3), {"pred_len": 12}, FilterReport(3)))
    assert json.loads((tmp_path / "entry" / META_FILE).read_text())["followme_version"] == followme_core.__version__
