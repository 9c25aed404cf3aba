"""The results table (README.md) and the model zoo (docs/model-zoo.md), generated from the model cards.

    python scripts/model_tables.py           # rewrite the generated parts of both pages
    python scripts/model_tables.py --check   # exit 1 if a page differs from the cards

The cards are ``models_onnx/NAME.json`` (exported models), ``models_onnx/checkpoints/NAME/model_card.json``
or ``card.json`` (checkpoints) and ``models_onnx/baselines/*.json`` (baselines with no model file);
each holds the test metrics and the command that measured them (``scripts/recard.py`` re-measures them).
A page's generated part lies between ``<!-- BEGIN GENERATED: NAME -->`` and ``<!-- END GENERATED: NAME -->``.
"""

from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models_onnx"
HORIZONS = ("3s", "5s", "8s")

# The results table's rows: a label and where each horizon's card is ({h}: the horizon).
RESULT_ROWS = (
    ("constant velocity (null baseline)", "baselines/constant-velocity-{h}.json"),
    ("Kalman filter (ONNX export)", "kalman-{h}.json"),
    ("Social-STGCNN (ego-only NLL, 50 epochs)", "checkpoints/social-stgcnn-followme-{h}/card.json"),
    ("FollowMe-STGCNN, `default` recipe", "checkpoints/stgcnn-default-{h}/model_card.json"),
    ("FollowMe-STGCNN given the lead's plan (`stgcnn-plan`)", "checkpoints/stgcnn-plan-{h}/model_card.json"),
    ("FollowMe-STGCNN, `paper` recipe", "checkpoints/stgcnn-paper-{h}/model_card.json"),
    ("FollowMe-STGCNN, the paper's own weights (imported)", "checkpoints/stgcnn-published-{h}/model_card.json"),
)


@dataclass(frozen=True)
class Card:
    """One model card's test measurement."""

    path: Path
    name: str
    predictor: str
    dataset: str
    horizon: str
    unit: str
    metrics: dict[str, object]
    command: str
    windows: int | None

    @property
    def kind(self) -> str:
        """Where the card lives: an ONNX export, a checkpoint or a baseline without a model file."""
        if self.path.parent.parent.name == "checkpoints":
            return "checkpoint"
        return "baseline" if self.path.parent.name == "baselines" else "ONNX"

    def value(self, metric: str) -> float | None:
        entry = self.metrics.get(metric)
        return entry.get("value") if isinstance(entry, dict) else entry


def read_card(path: Path) -> Card:
    card = json.loads(path.read_text())
    tests = card["test_metrics"]
    nested = "metrics" in tests
    metrics = tests["metrics"] if nested else {k: v for k, v in tests.items() if k != "followme_version"}
    command = tests["measured_with"] if nested else card["eval_command"]
    name = path.parent.name if path.parent.parent.name == "checkpoints" else path.stem
    predictor = card.get("predictor") or card.get("model") or card.get("settings", {}).get("name", "")
    if not predictor:
        predictor = json.loads((path.parent / "kalman.json").read_text())["name"] if (path.parent / "kalman.json").exists() else "?"
    horizon = card.get("horizon") or _option(command, "--horizon") or "?"
    dataset = card.get("dataset") or _option(command, "--dataset") or "followme"
    unit = card.get("unit") or ("m" if dataset == "eth_ucy" else "ft")
    return Card(path, name, predictor, dataset, horizon, unit, metrics, command, tests.get("n_windows") if nested else None)


def _option(command: str, option: str) -> str | None:
    match = re.search(rf"{option} (\S+)", command)
    return match.group(1) if match else None


def all_cards() -> list[Card]:
    paths = [*MODELS.glob("*.json"), *MODELS.glob("baselines/*.json"), *MODELS.glob("checkpoints/*/model_card.json")]
    paths += MODELS.glob("checkpoints/*/card.json")
    return sorted((read_card(p) for p in paths), key=lambda c: (c.dataset, c.name))


def _number(value: float | None, digits: int = 2) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f}" if abs(value) < 1000 else f"{value:.0f}"


def _pair(card: Card | None, first: str, second: str) -> str:
    if card is None:
        return "-"
    return f"{_number(card.value(first))} / {_number(card.value(second))}"


def results_table() -> str:
    lines = [
        "| model | 3 s ADE / FDE | 5 s ADE / FDE | 8 s ADE / FDE | KDE NLL 3 / 5 / 8 s | miss rate 3 / 5 / 8 s |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for label, pattern in RESULT_ROWS:
        cards = [read_card(MODELS / pattern.format(h=h)) if (MODELS / pattern.format(h=h)).exists() else None for h in HORIZONS]
        pairs = " | ".join(_pair(card, "ade", "fde") for card in cards)
        nll = " / ".join(_number(card.value("kde-nll")) if card else "-" for card in cards)
        miss = " / ".join(_number(card.value("miss-rate")) if card else "-" for card in cards)
        lines.append(f"| {label} | {pairs} | {nll} | {miss} |")
    return "\n".join(lines)


def zoo_table() -> str:
    sections = []
    for dataset in sorted({card.dataset for card in all_cards()}):
        cards = [card for card in all_cards() if card.dataset == dataset]
        unit = cards[0].unit
        lines = [
            f"### `{dataset}` (test split, {unit})",
            "",
            f"| model | kind | predictor | horizon | ADE / FDE ({unit}) | AMD / AMV | KDE NLL | miss rate |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for card in cards:
            lines.append(
                f"| `{card.name}` | {card.kind} | {card.predictor} | {card.horizon} | {_pair(card, 'ade', 'fde')} | {_pair(card, 'amd', 'amv')} "
                f"| {_number(card.value('kde-nll'))} | {_number(card.value('miss-rate'))} |"
            )
        lines += ["", "Measured with:", "", "```bash"]
        lines += sorted({card.command for card in cards})
        lines.append("```")
        sections.append("\n".join(lines))
    return "\n\n".join(sections)


GENERATED = {"README.md": {"results": results_table}, "docs/model-zoo.md": {"results": results_table, "zoo": zoo_table}}


def render(text: str, parts: dict) -> str:
    for name, make in parts.items():
        begin, end = f"<!-- BEGIN GENERATED: {name} -->", f"<!-- END GENERATED: {name} -->"
        if begin not in text or end not in text:
            raise SystemExit(f"the page has no {begin} ... {end} part")
        head, rest = text.split(begin, 1)
        text = f"{head}{begin}\n{make()}\n{end}{rest.split(end, 1)[1]}"
    return text


def main(argv: list[str]) -> int:
    stale = []
    for page, parts in GENERATED.items():
        path = ROOT / page
        text = path.read_text()
        fresh = render(text, parts)
        if fresh != text:
            stale.append(page)
            if "--check" not in argv:
                path.write_text(fresh)
    if stale and "--check" in argv:
        print(f"differs from the model cards: {', '.join(stale)} (run python scripts/model_tables.py)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
