"""torch's two ONNX exporters on the shipped models: each model exported both ways (``--exporter
torchscript`` and ``dynamo``), the time each export takes, and each graph against torch eager on the
first 256 FollowMe test windows of its horizon, with the shipped models' parity bound (1e-4 ft or
1e-6 of the window's largest position; tests/test_shipped_models.py). The table in docs/onnx.md.

    python benchmarks/onnx_exporters.py kalman-3s stgcnn-default-3s stgcnn-plan-3s   # names in models_onnx/

Needs the train extra, onnxscript (for dynamo) and the FollowMe recordings.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # tests.test_shipped_models: the parity test's own inputs and torch module

from tests.test_shipped_models import read_card, relative_positions, torch_module  # noqa: E402

from followme_core.api import create_predictor, open_dataset  # noqa: E402
from followme_core.runtime import OnnxPredictor  # noqa: E402
from followme_core.runtime.export import EXPORTERS, export_onnx  # noqa: E402
from followme_core.seeding import standard_normal  # noqa: E402


def feeds_of(card: dict, batch) -> dict[str, np.ndarray]:
    """The graph inputs for ``batch`` as the parity test builds them."""
    origin = batch.last_ego_position
    feeds = {
        "obs": np.where(batch.mask[:, None, :, None], batch.obs - origin[:, None, None], 0.0),
        "classes": batch.classes,
        "mask": batch.mask,
        "noise": standard_normal(0, batch, (20, *card["noise"]["dims"])),
    }
    if "plan" in card["inputs"]:
        feeds["plan"], feeds["plan_valid"] = batch.lead_plan.positions - origin[:, None], batch.lead_plan.valid
    return {name: feeds[name].astype(card["inputs"][name]["dtype"]) for name in card["inputs"]}


def main() -> None:
    import torch

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="+", help="shipped model names, e.g. kalman-3s")
    args = parser.parse_args()
    dataset = open_dataset("followme")
    print("| model | exporter | export s | max abs(ONNX - torch) ft | beyond the bound ft |")
    print("| --- | --- | ---: | ---: | ---: |")
    for name in args.models:
        card = read_card(ROOT / "models_onnx" / f"{name}.onnx")
        checkpoint = card.get("source_checkpoint")
        settings = {k: v for k, v in card["settings"].items() if k != "name"}
        predictor = (
            create_predictor(card["predictor"], ROOT / checkpoint) if checkpoint else create_predictor(card["predictor"], **settings)
        )
        batch = dataset.windows("test", card["horizon"]).batch[:256]
        feeds = feeds_of(card, batch)
        with torch.inference_mode():
            module = torch_module(card).to(getattr(torch, card["outputs"]["future"]["dtype"]))
            expected = relative_positions(card, module(*(torch.from_numpy(feeds[n]) for n in card["inputs"])).numpy())
        bound = 1e-4 + 1e-6 * np.abs(expected).max(axis=(1, 2, 3), keepdims=True)
        for exporter in EXPORTERS:
            with tempfile.TemporaryDirectory() as folder:
                out = Path(folder) / f"{name}.onnx"
                start = time.perf_counter()
                export_onnx(predictor, out, card["horizon"], card["obs_len"], card["pred_len"], card["frame_rate"], exporter=exporter)
                seconds = time.perf_counter() - start
                (got,) = OnnxPredictor(out).session.run(["future"], feeds)
            difference = np.abs(relative_positions(card, got) - expected)
            print(
                f"| {name} | {exporter} | {seconds:.1f} | {difference.max():.2e} | {max(0.0, (difference - bound).max()):.2e} |", flush=True
            )


if __name__ == "__main__":
    main()
