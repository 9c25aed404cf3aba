"""``followme export``: a predictor to an ONNX graph plus the model card the runtime checks.

Needs the ``train`` extra (torch, onnx). What an exportable predictor has is
``followme_core.interfaces.ExportablePredictor``.
"""

from __future__ import annotations

import inspect
import io
import json
import subprocess
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from followme_core.errors import OptionError
from followme_core.interfaces import ExportablePredictor, Predictor
from followme_core.paths import CHECKOUT_ROOT, atomic_write_bytes
from followme_core.runtime import CARD_FORMAT, INPUTS, OUTPUT, OUTPUT_KINDS, card_path

OPSET = 17
PREPROCESSING = (
    "obs: each window's positions minus its last observed ego position, subtracted in float64 then cast "
    "to the inputs' dtype; padded rows zero. Output positions are relative to the same origin: add it back."
)


def _symbolic_shapes(obs_len: int, pred_len: int, noise_dims: tuple[int, ...], dtype: str) -> dict[str, dict[str, Any]]:
    return {
        "obs": {"shape": ["batch", obs_len, "vehicles", 2], "dtype": dtype},
        "classes": {"shape": ["batch", "vehicles"], "dtype": "int64"},
        "mask": {"shape": ["batch", "vehicles"], "dtype": dtype},
        "noise": {"shape": ["batch", "samples", *noise_dims], "dtype": dtype},
        OUTPUT: {"shape": ["batch", "samples", pred_len, 2], "dtype": dtype},
    }


def git_commit() -> str | None:
    try:
        result = subprocess.run(["git", "rev-parse", "HEAD"], cwd=CHECKOUT_ROOT, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return result.stdout.strip() or None


def export_onnx(predictor: Predictor, out: Path, horizon: str, obs_len: int, pred_len: int, frame_rate: float,
                extra_card: dict[str, Any] | None = None, dtype: str = "float32") -> dict[str, Any]:
    """Write ``out`` (.onnx) and its card (.json); returns the card. The graph is checked with onnx's checker.

    ``dtype`` (float32 or float64) is the precision of the graph's floating inputs and output.
    """
    import onnx
    import torch

    if not isinstance(predictor, ExportablePredictor):
        raise OptionError(f"predictor {predictor.name!r} cannot be exported to ONNX (it has no export_module and noise_dims)")
    if dtype not in ("float32", "float64"):
        raise OptionError(f"dtype: {dtype!r} is not one of float32, float64")
    float_type = getattr(torch, dtype)
    module = predictor.export_module(obs_len, pred_len).eval().to(float_type)
    noise_dims = tuple(int(d) for d in predictor.noise_dims(pred_len))
    output_kind = getattr(module, "output_kind", "positions")
    if output_kind not in OUTPUT_KINDS:
        raise OptionError(f"predictor {predictor.name!r}: export module output_kind {output_kind!r} is not one of {', '.join(OUTPUT_KINDS)}")
    used = [name for name in inspect.signature(module.forward).parameters if name in INPUTS]
    if used[0] != "obs" or used[-1] != "noise":
        raise OptionError(f"predictor {predictor.name!r}: export module inputs {used} must start with obs and end with noise")
    shapes = _symbolic_shapes(obs_len, pred_len, noise_dims, dtype)
    example = {
        "obs": torch.randn(2, obs_len, 3, 2, dtype=float_type),
        "classes": torch.tensor([[0, 1, 2], [0, 1, 2]]),
        "mask": torch.ones(2, 3, dtype=float_type),
        "noise": torch.randn(2, 4, *noise_dims, dtype=float_type),
    }
    dynamic = {name: {i: d for i, d in enumerate(shapes[name]["shape"]) if isinstance(d, str)} for name in [*used, OUTPUT]}
    buffer = io.BytesIO()
    with torch.no_grad():
        torch.onnx.export(module, tuple(example[name] for name in used), buffer, input_names=used, output_names=[OUTPUT],
                          dynamic_axes=dynamic, opset_version=OPSET, dynamo=False)
    model = onnx.load_from_string(buffer.getvalue())
    onnx.checker.check_model(model, full_check=True)
    card = {
        "format": CARD_FORMAT,
        "predictor": predictor.name,
        "settings": predictor.describe(),
        "horizon": horizon,
        "obs_len": obs_len,
        "pred_len": pred_len,
        "frame_rate": frame_rate,
        "needs_lead_row": predictor.needs_lead_row,
        "units": "feet, map frame; outputs relative to the last observed ego position",
        "inputs": {name: shapes[name] for name in used},
        "outputs": {OUTPUT: {**shapes[OUTPUT], "kind": output_kind}},
        "preprocessing": PREPROCESSING,
        "noise": {"input": "noise", "distribution": "standard normal", "dims": list(noise_dims),
                  "seeding": "followme_core.seeding.standard_normal(seed, batch, (samples, *dims)), keyed per window"},
        "opset": OPSET,
        "exported_with": {"torch": torch.__version__, "onnx": onnx.__version__},
        "commit": git_commit(),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        **(extra_card or {}),
    }
    out = Path(out)
    atomic_write_bytes(out, model.SerializeToString())
    write_card(out, card)
    return card


def write_card(model_path: Path, card: dict[str, Any]) -> None:
    atomic_write_bytes(card_path(model_path), json.dumps(card, indent=2, default=_jsonable).encode())


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")
