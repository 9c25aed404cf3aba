"""No module below the API imports it: followme_core.api sits on top of the core, the CLI and plugins on top of it."""

import ast
from pathlib import Path

import pytest

CORE = Path(__file__).resolve().parents[1] / "followme_core"
BELOW_THE_API = sorted(p for p in CORE.rglob("*.py") if p.name != "api.py")


def imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports, at the top or inside a function (``from followme_core import api`` as ``followme_core.api``)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names |= {node.module, *(f"{node.module}.{alias.name}" for alias in node.names)}
    return names


@pytest.mark.parametrize("path", BELOW_THE_API, ids=lambda p: p.relative_to(CORE).as_posix())
def test_no_module_below_the_api_imports_it(path):
    assert "followme_core.api" not in imported_modules(path), f"{path.relative_to(CORE.parent)} imports followme_core.api"


def test_the_check_sees_an_import_inside_a_function(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("def f():\n    from followme_core import api\n")
    assert "followme_core.api" in imported_modules(module)
