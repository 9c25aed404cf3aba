"""docs/plugins.md describes every hook with its exact signature, every hook has its own test, its code
blocks run as a plugin module, and every public name it uses is importable from followme_core."""

import builtins
import inspect
import re
import sys
import types
from pathlib import Path

import pytest

import followme_core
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
    documented = {
        line.split("`")[1].split("(")[0]
        for line in (ROOT / "docs" / "plugins.md").read_text().splitlines()
        if line.startswith("### `register_")
    }
    assert documented == set(HOOKS)


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_plugins_md_code_blocks_run_as_a_plugin_module(monkeypatch):
    """Every python block of docs/plugins.md, in order, as the module ``my_package.followme_plugin``; then its tests."""
    package, module = types.ModuleType("my_package"), types.ModuleType("my_package.followme_plugin")
    package.followme_plugin = module
    monkeypatch.setitem(sys.modules, "my_package", package)
    monkeypatch.setitem(sys.modules, "my_package.followme_plugin", module)
    blocks = python_blocks((ROOT / "docs" / "plugins.md").read_text())
    assert len(blocks) >= 8
    for number, block in enumerate(blocks, 1):
        exec(compile(block, f"docs/plugins.md python block {number}", "exec"), module.__dict__)
    tests = [value for name, value in vars(module).items() if name.startswith("test_") and callable(value)]
    assert len(tests) >= 2
    for test in tests:
        test()


def test_every_public_name_the_docs_use_is_importable_from_followme_core():
    text = (ROOT / "docs" / "plugins.md").read_text()
    imported = {name.strip() for names in re.findall(r"^from followme_core import (.+)$", text, flags=re.M) for name in names.split(",")}
    # Names written as code in the prose: a capitalised identifier, or followme_core.<name>.
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    mentioned = set(re.findall(r"`([A-Z][A-Za-z]+)[`(.\[ ]", prose)) | set(re.findall(r"followme_core\.([A-Za-z_]+)\b(?!\.)", prose))
    elsewhere = {"ClickException", "UsageError", "CliRunner", "IntEnum", "OTHER", "LEAD", "EGO", "testing"}
    missing = sorted(
        name for name in (imported | mentioned) - elsewhere if not hasattr(followme_core, name) and not hasattr(builtins, name)
    )
    assert not missing, f"docs/plugins.md uses names that followme_core does not export: {missing}"
    assert mentioned | imported >= {"FilterReport", "Windows", "Batch", "Scene", "VehicleClass", "MetricContext", "LeadPlan", "ShapeError"}
