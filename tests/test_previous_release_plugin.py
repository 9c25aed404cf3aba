"""A plugin package written to the previous release's docs (followme 0.1's example, kept verbatim in
tests/fixtures/plugin_0_1) still registers, passes its own tests and runs, with a DeprecationWarning
where it uses a moved name; its `miss-rate`, which a built-in took since, is reached as DIST:NAME."""

import warnings
from pathlib import Path

import pytest

from followme_core import api
from followme_core.testing import check_metric, check_predictor, plugins_for_test

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "plugin_0_1"


@pytest.fixture
def old_plugin(monkeypatch):
    monkeypatch.syspath_prepend(str(FIXTURE))
    import followme_example_0_1.plugin as plugin

    return plugin


def test_its_own_tests_still_pass(old_plugin):
    from followme_example_0_1.ctrv import CTRVPredictor
    from followme_example_0_1.miss_rate import MissRate

    check_predictor(CTRVPredictor())
    check_metric(MissRate)


def test_it_registers_the_way_the_old_docs_said_with_a_deprecation_warning(old_plugin):
    with pytest.warns(DeprecationWarning, match="followme_core.plugins.FollowMePlugins moved to followme_core.plugin_system.manager"):
        from followme_core.plugins import FollowMePlugins
    manager = FollowMePlugins(load_entrypoints=False)
    manager.register(old_plugin, "ctrv", "followme-plugin-example", "0.1.0")
    assert "ctrv" in manager.names("predictor")
    assert manager.get("metric", "miss-rate").distribution == "followme-drive"  # the built-in took the name
    assert manager.get("metric", "followme-plugin-example:miss-rate").factory.__module__ == "followme_example_0_1.miss_rate"


def test_it_runs_in_an_evaluation(old_plugin, tmp_path, monkeypatch):
    monkeypatch.setenv("FOLLOWME_CACHE", str(tmp_path))
    with plugins_for_test() as manager, warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing here uses a moved name
        manager.register(old_plugin, "ctrv", "followme-plugin-example", "0.1.0")
        metrics = ["ade", "fde", "followme-plugin-example:miss-rate"]
        report = api.evaluate("ctrv", "synthetic", split="test", horizon="3s", metrics=metrics, num_samples=4).report
    assert set(report["metrics"]) == set(metrics) and 0 <= report["metrics"]["followme-plugin-example:miss-rate"] <= 1
