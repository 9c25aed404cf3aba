"""Shared fixtures: entry-point autoloading off, caches in a temporary folder, the real data's path."""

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
