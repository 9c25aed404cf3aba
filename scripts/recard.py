"""Re-measure the shipped models' test metrics with this version's metric definitions, and write them into their cards.

    python scripts/recard.py [CARD ...]      # default: every card under models_onnx/

Each card names the command that measured it (``measured_with`` or ``eval_command``); this runs that
command with ``--json`` and the metrics the card already lists, and replaces the card's metrics with
what it prints, recording the version that measured them (``followme_version``). Run it when a metric's
definition changes, then ``python scripts/model_tables.py`` to regenerate the pages made from the cards.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

from followme_core import __version__

ROOT = Path(__file__).resolve().parents[1]


def card_paths() -> list[Path]:
    models = ROOT / "models_onnx"
    return sorted(
        [
            *models.glob("*.json"),
            *models.glob("baselines/*.json"),
            *models.glob("checkpoints/*/model_card.json"),
            *models.glob("checkpoints/*/card.json"),
        ]
    )


def measured(card: dict) -> tuple[dict, str]:
    """The card's test metrics (name -> value or metric dict) and the command that measured them."""
    tests = card["test_metrics"]
    if "metrics" in tests:
        return tests["metrics"], tests["measured_with"]
    return tests, card["eval_command"]


def remeasure(path: Path) -> bool:
    card = json.loads(path.read_text())
    metrics, command = measured(card)
    argv = [a for a in shlex.split(command) if a != "--json"]
    if "--metrics" in argv:
        del argv[argv.index("--metrics") : argv.index("--metrics") + 2]
    argv = [sys.executable, "-m", "followme_cli", *argv[1:], "--metrics", ",".join(metrics), "--json"]
    result = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    if result.returncode != 0:
        print(f"{path.relative_to(ROOT)}: {result.stderr.strip().splitlines()[-1]}", file=sys.stderr)
        return False
    fresh = json.loads(result.stdout)["metrics"]
    metrics.clear()
    metrics.update(fresh)
    card["test_metrics"]["followme_version"] = __version__
    text = path.read_text().splitlines()
    indent = len(text[1]) - len(text[1].lstrip()) if len(text) > 1 else 2
    path.write_text(json.dumps(card, indent=indent or 2) + "\n")
    print(f"{path.relative_to(ROOT)}: re-measured", file=sys.stderr)
    return True


def main(paths: list[str]) -> int:
    cards = [Path(p).resolve() for p in paths] or card_paths()
    failed = [card for card in cards if not remeasure(card)]
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
