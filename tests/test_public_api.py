"""The public API: every name in followme_core.__all__ imports (without torch), the docs list them, and
the names earlier docs told users to import still work, with a DeprecationWarning naming their new home."""

import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import followme_core

ROOT = Path(__file__).resolve().parents[1]


def test_every_public_name_imports_without_torch():
    code = "import sys, followme_core; [getattr(followme_core, n) for n in followme_core.__all__]; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
    assert len(set(followme_core.__all__)) == len(followme_core.__all__)


def test_the_api_page_documents_followme_core_from_its_all():
    page = (ROOT / "docs" / "api.md").read_text()
    assert "::: followme_core\n" in page and "::: followme_core.api" in page and "::: followme_core.runtime" in page


@pytest.mark.parametrize(
    ("old", "name", "new"),
    [
        ("followme_core.plugins", "FollowMePlugins", "followme_core.plugin_system.manager"),
        ("followme_core.plugins", "get_plugin_manager", "followme_core.plugin_system.manager"),
        ("followme_core.hookspecs", "register_predictors", "followme_core.plugin_system.hookspecs"),
    ],
)
def test_a_moved_name_works_with_a_warning_naming_its_new_home(old, name, new):
    module = __import__(old, fromlist=[name])
    with pytest.warns(DeprecationWarning, match=rf"{old}\.{name} moved to {new}\.{name}; {old} goes in followme 0\.3\.0"):
        value = getattr(module, name)
    assert value is getattr(__import__(new, fromlist=[name]), name)


def test_the_earlier_plugin_docs_manager_still_registers_a_plugin():
    """docs/plugins.md of 0.1: ``FollowMePlugins(load_entrypoints=False)`` and ``register()`` a plugin in-process."""
    from followme_core import Predictor, hookimpl

    class StandStill(Predictor):
        name = "stand-still"

        def predict(self, batch, num_samples=20, seed=0):
            last = batch.obs[:, -1, 0]
            return last[:, None, None].repeat(num_samples, 1).repeat(batch.pred_len, 2)

    class Plugin:
        @hookimpl
        def register_predictors(self, register):
            register("stand-still", StandStill)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        from followme_core.plugins import FollowMePlugins

        manager = FollowMePlugins(load_entrypoints=False)
    manager.register(Plugin(), "old-docs-plugin")
    assert "stand-still" in manager.names("predictor")
    assert [w.category for w in caught] == [DeprecationWarning] and caught[0].filename == __file__
