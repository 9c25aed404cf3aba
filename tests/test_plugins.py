import types
from importlib import metadata

import numpy as np
import pytest

from followme_core import Predictor, hookimpl
from followme_core.errors import PluginError
from followme_core.plugin_system.manager import BUILTIN_PLUGINS, KINDS, FollowMePlugins
from tests.helpers import assert_runs_without


class FakeEntryPoint:
    def __init__(self, name, load, dist="fake-dist", version="9.9"):
        self.name, self._load = name, load
        self.dist = types.SimpleNamespace(name=dist, version=version)

    def load(self):
        return self._load()


class StandStill(Predictor):
    name = "stand-still"

    def predict(self, batch, num_samples=20, seed=0):
        return np.repeat(batch.obs[:, -1:, 0][:, None], batch.pred_len, axis=2).repeat(num_samples, axis=1)


class FakePlugin:
    @hookimpl
    def register_predictors(self, register):
        register("stand-still", StandStill, aliases=("still",), description="never moves")


def with_entry_points(monkeypatch, *points):
    monkeypatch.setattr(metadata, "entry_points", lambda group: list(points) if group == "followme" else [])


def test_builtins_register_every_kind(builtin_plugins_only):
    for kind in KINDS:
        assert builtin_plugins_only.names(kind), kind
    assert builtin_plugins_only.get("predictor", "cv").name == "constant-velocity"


def test_in_process_plugin_registers_a_predictor(builtin_plugins_only):
    builtin_plugins_only.register(FakePlugin(), "fake")
    entry = builtin_plugins_only.get("predictor", "still")
    assert entry.factory is StandStill and entry.plugin == "fake"
    assert "register_predictors" in builtin_plugins_only.plugin_hooks("fake")


def test_unknown_name_lists_the_available_ones(builtin_plugins_only):
    with pytest.raises(PluginError, match=r"unknown predictor 'nope'; available: constant-velocity, idm, kalman"):
        builtin_plugins_only.get("predictor", "nope")


def test_entry_point_plugin_loads(monkeypatch):
    with_entry_points(monkeypatch, FakeEntryPoint("fake", FakePlugin))
    manager = FollowMePlugins()
    entry = manager.get("predictor", "stand-still")
    assert (entry.distribution, entry.version) == ("fake-dist", "9.9")
    assert not manager.failures


def test_broken_entry_point_is_reported_and_the_rest_work(monkeypatch, capsys):
    def explode():
        raise ImportError("no module named torchy")

    with_entry_points(monkeypatch, FakeEntryPoint("broken", explode, dist="broken-dist"), FakeEntryPoint("fake", FakePlugin))
    manager = FollowMePlugins()
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["followme: plugin 'broken' (broken-dist 9.9) failed to load: ImportError: no module named torchy"]
    assert [f.plugin for f in manager.failures] == ["broken"]
    assert manager.get("predictor", "stand-still")
    assert manager.get("predictor", "kalman")


def test_strict_mode_reraises(monkeypatch):
    def explode():
        raise ImportError("boom")

    with_entry_points(monkeypatch, FakeEntryPoint("broken", explode))
    monkeypatch.setenv("FOLLOWME_STRICT_PLUGINS", "1")
    with pytest.raises(ImportError, match="boom"):
        FollowMePlugins()


def test_misspelled_hook_is_caught_by_check_pending(builtin_plugins_only):
    class Misspelled:
        @hookimpl
        def register_predictor(self, register):  # missing the "s"
            pass

    builtin_plugins_only.register(Misspelled(), "misspelled")
    assert builtin_plugins_only.failures[-1].plugin == "misspelled"
    assert "register_predictor" in builtin_plugins_only.failures[-1].error
    assert not builtin_plugins_only.pm.has_plugin("misspelled")


def test_hook_that_raises_is_reported(builtin_plugins_only):
    class Raising:
        @hookimpl
        def register_metrics(self, register):
            raise RuntimeError("bad metric plugin")

    builtin_plugins_only.register(Raising(), "raising")
    assert "ade" in builtin_plugins_only.names("metric")
    assert "bad metric plugin" in builtin_plugins_only.failures[-1].error


def test_name_clash_keeps_the_builtin_and_warns(builtin_plugins_only, capsys):
    class Clash:
        @hookimpl
        def register_predictors(self, register):
            register("kalman", StandStill)

    builtin_plugins_only.register(Clash(), "clash", "clash-dist")
    assert builtin_plugins_only.get("predictor", "kalman").plugin == "followme_plugins.predictors.kalman"
    assert "claimed by 'followme_plugins.predictors.kalman' (followme-drive) and 'clash' (clash-dist)" in capsys.readouterr().err


def test_a_plugin_entry_whose_name_a_builtin_took_is_reached_as_dist_colon_name(builtin_plugins_only, capsys):
    class Clash:
        @hookimpl
        def register_predictors(self, register):
            register("kalman", StandStill)

    builtin_plugins_only.register(Clash(), "clash", "clash-dist")
    assert builtin_plugins_only.get("predictor", "clash-dist:kalman").factory is StandStill
    assert "(the other is 'clash-dist:kalman')" in capsys.readouterr().err
    assert builtin_plugins_only.get("predictor", "followme-drive:kalman") is builtin_plugins_only.get("predictor", "kalman")
    assert builtin_plugins_only.names("predictor").count("kalman") == 1


@pytest.mark.parametrize("allow, loaded", [("", []), ("fake", ["fake"]), ("other", [])])
def test_load_plugins_allow_list(monkeypatch, allow, loaded):
    with_entry_points(monkeypatch, FakeEntryPoint("fake", FakePlugin))
    monkeypatch.setenv("FOLLOWME_LOAD_PLUGINS", allow)
    manager = FollowMePlugins()
    assert [n for n, (_, _, builtin) in manager.plugin_origins().items() if not builtin] == loaded


def test_disable_plugins_by_name(monkeypatch):
    with_entry_points(monkeypatch, FakeEntryPoint("fake", FakePlugin))
    monkeypatch.setenv("FOLLOWME_DISABLE_PLUGINS", "fake,followme_plugins.predictors.kalman")
    manager = FollowMePlugins()
    assert "stand-still" not in manager.names("predictor")
    assert "kalman" not in manager.names("predictor")


def test_register_commands_hook_adds_a_command(builtin_plugins_only):
    import click
    from click.testing import CliRunner

    class Commands:
        @hookimpl
        def register_commands(self, cli):
            @cli.command()
            def hello():
                click.echo("hello from a plugin")

    group = click.Group()
    builtin_plugins_only.register(Commands(), "commands")
    builtin_plugins_only.call_each("register_commands", cli=group)
    assert CliRunner().invoke(group, ["hello"]).output == "hello from a plugin\n"


def test_hook_implementations_exist_for_every_hookspec():
    from followme_core.plugin_system import hookspecs

    specs = {name for name in dir(hookspecs) if name.startswith("register_")}
    assert specs == set(KINDS.values()) | {"register_commands"}
    assert all(getattr(hookspecs, name).__doc__ for name in specs)


@pytest.mark.parametrize("args", [["--help"], ["plugins"]])
def test_cli_does_not_import_torch(args):
    assert_runs_without(("torch", "onnx"), f"from followme_cli.main import cli\ntry:\n    cli({args!r})\nexcept SystemExit:\n    pass\n")


def test_builtin_modules_are_importable():
    import importlib

    for name in BUILTIN_PLUGINS:
        importlib.import_module(name)


def test_wrapper_hookimpl_runs_around_every_plugin(builtin_plugins_only):
    seen = []

    class Wrapper:
        @hookimpl(wrapper=True)
        def register_predictors(self, register):
            seen.append("before")
            result = yield
            seen.append("after")
            register("wrapped", StandStill)
            return result

    builtin_plugins_only.register(Wrapper(), "wrapper")
    assert builtin_plugins_only.get("predictor", "wrapped").plugin == "wrapper"
    assert "kalman" in builtin_plugins_only.names("predictor")
    assert seen == ["before", "after"]


def test_tryfirst_plugin_cannot_take_a_builtin_name(builtin_plugins_only):
    class First:
        @hookimpl(tryfirst=True)
        def register_predictors(self, register):
            register("kalman", StandStill)
            register("first", StandStill)

    builtin_plugins_only.register(First(), "first")
    assert builtin_plugins_only.get("predictor", "kalman").plugin == "followme_plugins.predictors.kalman"
    assert builtin_plugins_only.get("predictor", "first").plugin == "first"


def test_raising_wrapper_is_reported_and_dropped(builtin_plugins_only):
    class BadWrapper:
        @hookimpl(wrapper=True)
        def register_metrics(self, register):
            yield
            raise RuntimeError("bad wrapper")

    builtin_plugins_only.register(BadWrapper(), "bad-wrapper")
    builtin_plugins_only.register(FakePlugin(), "fake")
    assert "ade" in builtin_plugins_only.names("metric") and "stand-still" in builtin_plugins_only.names("predictor")
    assert [f.plugin for f in builtin_plugins_only.failures] == ["bad-wrapper"]
    assert not builtin_plugins_only.pm.has_plugin("bad-wrapper")


def test_one_raising_hook_spares_the_plugins_after_it(builtin_plugins_only):
    class Raising:
        @hookimpl(trylast=True)
        def register_predictors(self, register):
            raise RuntimeError("bad predictor plugin")

    builtin_plugins_only.register(FakePlugin(), "fake")
    builtin_plugins_only.register(Raising(), "raising")
    assert {"stand-still", "kalman"} <= set(builtin_plugins_only.names("predictor"))
    assert builtin_plugins_only.failures[-1].plugin == "raising"


def test_plugins_for_test_registers_a_plugin_in_process_and_restores_the_manager():
    from types import SimpleNamespace

    from followme_core import hookimpl
    from followme_core.api import create_predictor
    from followme_core.plugin_system.manager import get_plugin_manager
    from followme_core.testing import plugins_for_test

    from tests.test_hooks import StandStill

    @hookimpl
    def register_predictors(register):
        register("stand-still", StandStill, aliases=("still",))

    before = get_plugin_manager()
    with plugins_for_test(SimpleNamespace(__name__="my-plugin", register_predictors=register_predictors)) as plugins:
        assert get_plugin_manager() is plugins
        assert isinstance(create_predictor("still"), StandStill) and "kalman" in plugins.names("predictor")
    assert get_plugin_manager() is before
    with plugins_for_test(SimpleNamespace(__name__="alone", register_predictors=register_predictors), builtins=False) as plugins:
        assert plugins.names("predictor") == ["stand-still"]

    @hookimpl
    def register_predictor(register):  # a typo: no such hook
        pass

    with pytest.raises(Exception, match="register_predictor"):
        with plugins_for_test(SimpleNamespace(__name__="typo", register_predictor=register_predictor)):
            pass
    assert get_plugin_manager() is before
