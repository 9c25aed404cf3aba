"""Shared fixtures: entry-point autoloading off, caches in a temporary folder, the real data's path, a small trained STGCNN."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from followme_core.plugin_system.manager import FollowMePlugins, set_plugin_manager

from tests.helpers import SHARED_DATA

SHARED_FOLLOWME = SHARED_DATA / "followme"


@pytest.fixture(autouse=True)
def builtin_plugins_only(monkeypatch, tmp_path_factory):
    """Every test sees the built-in plugins only, and writes caches under a temporary folder."""
    monkeypatch.setenv("FOLLOWME_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
    for variable in ("FOLLOWME_LOAD_PLUGINS", "FOLLOWME_DISABLE_PLUGINS", "FOLLOWME_STRICT_PLUGINS", "FOLLOWME_DATA"):
        monkeypatch.delenv(variable, raising=False)
    manager = FollowMePlugins(load_entrypoints=False)
    set_plugin_manager(manager)
    yield manager
    set_plugin_manager(None)


@pytest.fixture(scope="session")
def real_data() -> Path:
    """The FollowMe recordings (``processed/`` parent); skips where they are absent."""
    path = Path(os.environ.get("FOLLOWME_TEST_DATA", SHARED_FOLLOWME))
    if not (path / "processed" / "test").is_dir():
        pytest.skip(f"FollowMe recordings not found at {path} (set FOLLOWME_TEST_DATA or fetch them with `followme data download`)")
    return path


@pytest.fixture(scope="session")
def calibrated_stgcnn_run(tmp_path_factory):
    """``(run folder, TrainReport)`` of a 1-epoch `default` stgcnn on synthetic data; the default recipe calibrates
    it after training (spread and smoothing). Shared: tests copy the folder before changing it."""
    pytest.importorskip("torch")
    from followme_core import TrainConfig
    from followme_core.api import open_dataset, train_predictor

    out = tmp_path_factory.mktemp("stgcnn-run")
    report = train_predictor("stgcnn", open_dataset("synthetic"), TrainConfig(out_dir=out, horizon="3s", epochs=1, seed=0))
    return out, report
