"""Ship a training run as models_onnx/checkpoints/NAME/ with its model card.

    python models_onnx/checkpoints/make_card.py RUN_DIR EVAL.json models_onnx/checkpoints/NAME [MORE_EVAL.json ...]

RUN_DIR is a `followme train` output folder (or a `followme import-checkpoint` one, shipped in
place: then RUN_DIR is NAME and the card carries the import's provenance), EVAL.json what `followme eval --checkpoint RUN_DIR
--json` printed for its test split (MORE_EVAL.json: the same with other options, e.g. --samples 2,
the paper's own K). Copies the model, its log and config (not the resumable
train_state.pt), and writes model_card.json: recipe, seed, training command, epochs, the data
fingerprint (SHA-256 over the data files' SHA-256s, checked against the project's manifest),
validation and test metrics with K and the protocol, the sample spread chosen on validation (by
`followme calibrate`, its calibration.json, else by the training run itself) where there is one, a plan
model's lateral-head fit where it has one, and the commit.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

from followme_core import __version__
from followme_core.api import open_dataset
from followme_core.paths import file_sha256

SHIPPED = ("*.pt", "*.json", "*.jsonl")
NOT_SHIPPED = {"train_state.pt"}
MANIFEST = Path(__file__).resolve().parents[2] / "plugins" / "datasets" / "followme" / "followme_data.sha256"


def data_fingerprint(dataset_name: str) -> dict[str, object]:
    dataset = open_dataset(dataset_name)
    files = sorted(f for split in dataset.splits for f in dataset.files(split))
    lines = [f"{file_sha256(f)}  {f.relative_to(dataset.root.parent)}" for f in files]
    fingerprint = {
        "sha256_of_file_hashes": hashlib.sha256("".join(line + "\n" for line in lines).encode()).hexdigest(),
        "files": len(files),
    }
    if dataset_name == "followme":
        manifest = sorted(line for line in MANIFEST.read_text().splitlines() if line.strip())
        fingerprint["matches_followme_data_sha256"] = sorted(lines) == manifest
    return fingerprint


def evaluation_entry(run: Path, eval_json: Path, dest: Path, horizon: str) -> dict[str, object]:
    evaluation = json.loads(eval_json.read_text())
    if evaluation["split"] != "test" or Path(evaluation["checkpoint"]).resolve() != run.resolve():
        raise SystemExit(f"{eval_json}: not the test evaluation of {run}")
    return {
        "split": "test",
        "num_samples": evaluation["num_samples"],
        "seed": evaluation["seed"],
        "n_windows": evaluation["n_windows"],
        "metrics": evaluation["metrics"],
        "units": evaluation["units"],
        "protocol": evaluation["protocol"],
        "measured_with": f"followme eval --predictor {evaluation['predictor']['name']} --checkpoint {dest} --horizon {horizon} "
        f"--samples {evaluation['num_samples']} --seed {evaluation['seed']}",
    }


def main(run: Path, eval_json: Path, dest: Path, *more_evals: Path) -> None:
    run_info = json.loads((run / "run.json").read_text())
    dest.mkdir(parents=True, exist_ok=True)
    if run.resolve() != dest.resolve():
        for pattern in SHIPPED:
            for file in run.glob(pattern):
                if file.name not in NOT_SHIPPED:
                    shutil.copy2(file, dest / file.name)
    summary, config = run_info["summary"], run_info["config"]
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    if "imported" in run_info:
        origin = {
            "recipe": run_info["predictor_settings"].get("recipe"),
            "imported": run_info["imported"],
            "import_command": run_info["command"],
        }
    else:
        origin = {
            "recipe": summary.get("recipe"),
            "seed": config["seed"],
            "epochs_trained": summary.get("epochs"),
            "best_epoch": summary.get("best_epoch"),
            "training_command": run_info["command"],
            "val_best": summary.get("val_best"),
        }
    calibration = run / "calibration.json"
    if calibration.exists():
        origin["sample_spread"] = json.loads(calibration.read_text())
    elif "sample_spread" in summary:
        origin["sample_spread"] = summary["sample_spread"]
    if "lateral_head" in summary:
        origin["lateral_head"] = summary["lateral_head"]
    card = {
        "model": run_info["predictor"],
        "horizon": config["horizon"],
        **origin,
        "commit": commit,
        "followme_version": __version__,
        "data_fingerprint": data_fingerprint(run_info["dataset"]),
        "test_metrics": evaluation_entry(run, eval_json, dest, config["horizon"]),
        **({"also_measured": [evaluation_entry(run, e, dest, config["horizon"]) for e in more_evals]} if more_evals else {}),
    }
    (dest / "model_card.json").write_text(json.dumps(card, indent=2) + "\n")
    print(json.dumps(card["test_metrics"]["metrics"]))


if __name__ == "__main__":
    if len(sys.argv) < 4:
        raise SystemExit(__doc__)
    main(*map(Path, sys.argv[1:]))
