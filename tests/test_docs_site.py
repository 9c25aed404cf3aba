"""The README is a landing page, its links and the docs' resolve, and the pages made from the model cards equal the cards.

The site itself is built with warnings as errors by .ci/run (``mkdocs build --strict``), which checks
every link, anchor and nav entry inside docs/; these tests cover what mkdocs does not see.
"""

import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(name, module)  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_the_readme_is_a_landing_page_of_at_most_300_lines():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 300
    assert 'pip install -e ".[dev]"' in text and 'python -m pytest -m "not slow"' in text  # what .ci/run runs


@pytest.mark.parametrize("page", ["README.md", "CHANGELOG.md"])
def test_relative_links_outside_the_site_resolve(page):
    for target in LINK.findall((ROOT / page).read_text()):
        if "://" not in target:
            assert (ROOT / target).exists(), f"{page} links to {target}, which does not exist"


def test_every_docs_page_is_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    pages = {p.relative_to(ROOT / "docs").as_posix() for p in (ROOT / "docs").rglob("*.md")}
    listed = set(re.findall(r"^\s*-\s.*?([\w./-]+\.md)\s*$", nav, flags=re.M))
    assert pages - listed == set(), f"docs pages missing from mkdocs.yml's nav: {sorted(pages - listed)}"


def test_the_results_table_and_the_model_zoo_equal_the_cards():
    tables = load_script("model_tables")
    for page, parts in tables.GENERATED.items():
        text = (ROOT / page).read_text()
        assert tables.render(text, parts) == text, f"{page} differs from the model cards: run python scripts/model_tables.py"


def test_the_tables_show_the_cards_numbers():
    tables = load_script("model_tables")
    card = tables.read_card(ROOT / "models_onnx" / "kalman-3s.json")
    row = next(line for line in tables.results_table().splitlines() if line.startswith("| Kalman"))
    assert f"{card.value('ade'):.2f} / {card.value('fde'):.2f}" in row
