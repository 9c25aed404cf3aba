"""docs/plugins.md describes every hook with its exact signature, and every hook has its own test."""

import inspect
from pathlib import Path

import pytest

from followme_core.plugin_system import hookspecs

import tests.test_hooks as hook_tests

ROOT = Path(__file__).resolve().parents[1]
HOOKS = sorted(name for name, value in vars(hookspecs).items() if name.startswith("register_") and callable(value))


def signature(name: str) -> str:
    parameters = inspect.signature(getattr(hookspecs, name)).parameters
    return f"{name}({', '.join(parameters)})"


@pytest.mark.parametrize("hook", HOOKS)
def test_hook_is_documented_with_its_signature(hook):
    assert f"### `{signature(hook)}`" in (ROOT / "docs" / "plugins.md").read_text(), f"docs/plugins.md does not describe {signature(hook)}"


@pytest.mark.parametrize("hook", HOOKS)
def test_hook_has_a_test_of_its_own(hook):
    assert hasattr(hook_tests, f"test_hook_{hook}"), f"tests/test_hooks.py has no test_hook_{hook}"


def test_docs_describe_no_hook_that_does_not_exist():
    documented = {line.split("`")[1].split("(")[0] for line in (ROOT / "docs" / "plugins.md").read_text().splitlines() if line.startswith("### `register_")}
    assert documented == set(HOOKS)
