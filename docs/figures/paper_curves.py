"""Our `paper` training curves against the published runs' own, per horizon (needs the plot extra).

    python docs/figures/paper_curves.py PUBLISHED_DIR OUT.png RUN_DIR [RUN_DIR ...]

PUBLISHED_DIR holds the paper's ``FMSTGCNN_{30,50,80}_curves.json`` (../shared/data/followme/published);
each RUN_DIR is a `followme train --recipe paper` folder, finished or not (its horizon, seed and
triplet weight from its train_config.json). Top row: mean training loss per epoch; bottom row: the one-sample
validation loss at each check (every 2000 training windows from the fourth epoch), against the
epoch (fractional within an epoch). Log scale: the first epochs are 100 times the last.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from followme_core.scoring.plotting import new_figure, save

HORIZONS = {"3s": 30, "5s": 50, "8s": 80}
CHECK_EVERY, FIRST_CHECKED_EPOCH = 2000, 3


def published_curves(folder: Path, horizon: str, train_windows: int) -> tuple[list[float], list[float], list[float]]:
    """(train loss per epoch, check positions in epochs, val loss per check) of the published run."""
    curves = json.loads((folder / f"FMSTGCNN_{HORIZONS[horizon]}_curves.json").read_text())
    per_epoch = (train_windows - 1) // CHECK_EVERY
    val = curves["val_loss_per_check"]
    at = [FIRST_CHECKED_EPOCH + i // per_epoch + CHECK_EVERY * (i % per_epoch + 1) / train_windows for i in range(len(val))]
    return curves["train_loss_per_epoch"], at, val


def run_curves(run: Path) -> tuple[str, str, int, list[float], list[float], list[float]]:
    """(horizon, label, train windows, train loss per epoch, check positions, val loss per check) of our run."""
    config = json.loads((run / "train_config.json").read_text())
    log = [json.loads(line) for line in (run / "train_log.jsonl").read_text().splitlines()]
    n = config["train_windows"]
    checks = [(r["epoch"] + c["windows"] / n, c["loss"]) for r in log for c in r.get("checks", [])]
    drop_last = ", drop_last" if config["loop"].get("drop_last") else ""
    label = f"ours, seed {config['seed']}, w_trip {config['recipe_settings']['triplet_weight']:g}{drop_last}"
    return config["horizon"], label, n, [r["loss"] for r in log], [c[0] for c in checks], [c[1] for c in checks]


def main(published: Path, out: Path, *runs: Path) -> None:
    ours = [run_curves(run) for run in runs]
    fig = new_figure((12, 6.4))
    axes = fig.subplots(2, len(HORIZONS), squeeze=False)
    for column, horizon in enumerate(HORIZONS):
        mine = [r for r in ours if r[0] == horizon]
        windows = mine[0][2] if mine else 5400
        train, at, val = published_curves(published, horizon, windows)
        top, bottom = axes[0, column], axes[1, column]
        top.plot(range(1, len(train) + 1), train, color="black", lw=2, label="published")
        bottom.plot(at, val, color="black", lw=2, label="published")
        for _, label, _, loss, check_at, check_val in mine:
            top.plot(range(1, len(loss) + 1), loss, lw=1, label=label)
            bottom.plot(check_at, check_val, lw=1, label=label)
        top.set_title(f"{horizon}: train loss per epoch")
        bottom.set_title(f"{horizon}: one-sample val loss per check")
        for ax in (top, bottom):
            ax.set_yscale("log")
            ax.set_xlabel("epoch")
            ax.legend(fontsize=7)
    fig.tight_layout()
    save(fig, out)


if __name__ == "__main__":
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    main(*map(Path, sys.argv[1:]))
