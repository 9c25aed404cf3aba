"""``followme export``: a predictor to an ONNX graph plus the model card the runtime checks.

Needs the ``train`` extra (torch, onnx). What an exportable predictor has is
``followme_core.interfaces.ExportablePredictor``.
"""

from __future__ import annotations

import importlib.util
import inspect
import io
import json
import subprocess
import tempfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from followme_core import __version__
from followme_core.errors import MissingDependencyError, OptionError
from followme_core.interfaces import ExportablePredictor, Predictor
from followme_core.paths import CHECKOUT_ROOT, atomic_write_bytes
from followme_core.runtime import CARD_FORMAT, INPUTS, OUTPUT, OUTPUT_KINDS, candidates_path, card_path

OPSET = 17
PREPROCESSING = (
    "obs: each window's positions minus its last observed ego position, subtracted in float64 then cast "
    "to the inputs' dtype; padded rows zero. Output positions are relative to the same origin: add it back."
)


PLAN_PREPROCESSING = (
    "plan: the lead's planned positions (LeadPlan.positions, one row per frame from first_frame through pred_len) minus "
    "each window's last observed ego position, subtracted in float64; plan_valid: LeadPlan.valid as 1/0."
)


def _symbolic_shapes(obs_len: int, pred_len: int, noise_dims: tuple[int, ...], dtype: str, plan_frames: int) -> dict[str, dict[str, Any]]:
    return {
        "obs": {"shape": ["batch", obs_len, "vehicles", 2], "dtype": dtype},
        "classes": {"shape": ["batch", "vehicles"], "dtype": "int64"},
        "mask": {"shape": ["batch", "vehicles"], "dtype": dtype},
        "plan": {"shape": ["batch", plan_frames, 2], "dtype": dtype},
        "plan_valid": {"shape": ["batch", plan_frames], "dtype": dtype},
        "noise": {"shape": ["batch", "samples", *noise_dims], "dtype": dtype},
        OUTPUT: {"shape": ["batch", "samples", pred_len, 2], "dtype": dtype},
    }


def _candidate_shapes(shapes: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """``shapes`` with the plan inputs and the output given a ``candidates`` dimension after ``batch``."""
    return {
        **shapes,
        **{name: {**shapes[name], "shape": ["batch", "candidates", *shapes[name]["shape"][1:]]} for name in ("plan", "plan_valid", OUTPUT)},
    }


CANDIDATES_CONTRACT = (
    "Each window on C candidate plans at once (followme whatif): the model's inputs, with plan [batch, candidates, P, 2] and "
    "plan_valid [batch, candidates, P]; future[:, c] equals the model's future with plan[:, c] and the same obs, classes, mask "
    "and noise. The scene's part of the network (everything before the plan's features) runs once per window."
)


#: The torch ONNX exporters ``export_onnx`` can use. ``torchscript`` (torch's legacy exporter) is the
#: default: on the shipped models the ``dynamo`` exporter (torch.export; needs onnxscript) gives graphs
#: within the same parity bound, but takes 7-80 times as long to export (docs/onnx.md).
EXPORTERS = ("torchscript", "dynamo")


def _graph(module: Any, example: dict[str, Any], names: list[str], shapes: dict[str, dict[str, Any]], exporter: str = "torchscript") -> Any:
    """``module`` traced on ``example``'s inputs ``names`` to an ONNX model by ``exporter``, with ``shapes``' named
    dimensions dynamic, checked by onnx."""
    import warnings

    import onnx
    import torch

    dynamic = {name: {i: d for i, d in enumerate(shapes[name]["shape"]) if isinstance(d, str)} for name in [*names, OUTPUT]}
    args = tuple(example[name] for name in names)
    with torch.no_grad():
        if exporter == "dynamo":
            dims: dict[str, Any] = {}
            dynamic_shapes = tuple({i: dims.setdefault(d, torch.export.Dim(d)) for i, d in dynamic[name].items()} for name in names)
            with tempfile.TemporaryDirectory() as folder:  # it saves large graphs beside the file, so not to a buffer
                path = Path(folder) / "graph.onnx"
                torch.onnx.export(
                    module, args, path, input_names=names, output_names=[OUTPUT], dynamic_shapes=dynamic_shapes,
                    opset_version=OPSET, dynamo=True, verbose=False,
                )  # fmt: skip
                model = onnx.load(path)
        else:
            buffer = io.BytesIO()
            with warnings.catch_warnings():
                # The legacy exporter's own notice that it is legacy: kept deliberately (EXPORTERS above).
                warnings.filterwarnings(
                    "ignore", message="You are using the legacy TorchScript-based ONNX export", category=DeprecationWarning
                )
                warnings.filterwarnings("ignore", message="The feature will be removed", category=DeprecationWarning)
                torch.onnx.export(
                    module, args, buffer, input_names=names, output_names=[OUTPUT], dynamic_axes=dynamic,
                    opset_version=OPSET, dynamo=False,
                )  # fmt: skip
            model = onnx.load_from_string(buffer.getvalue())
    onnx.checker.check_model(model, full_check=True)
    return model


def git_commit() -> str | None:
    try:
        result = subprocess.run(["git", "rev-parse", "HEAD"], cwd=CHECKOUT_ROOT, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return result.stdout.strip() or None


def export_onnx(
    predictor: Predictor,
    out: Path,
    horizon: str,
    obs_len: int,
    pred_len: int,
    frame_rate: float,
    extra_card: dict[str, Any] | None = None,
    dtype: str = "float32",
    card_file: bool = True,
    exporter: str = "torchscript",
) -> dict[str, Any]:
    """Write ``out`` (.onnx) and, with ``card_file``, its card (.json); returns the card. The graph is checked with onnx's checker.

    ``dtype`` (float32 or float64) is the precision of the graph's floating inputs and output; ``exporter``
    one of ``EXPORTERS``. A plan
    model whose predictor has a ``candidates_module`` (see ``followme_core.runtime``) also gets its
    candidate-plans graph, ``NAME.candidates.onnx``, named in the card's ``candidates``.
    """
    import onnx
    import torch

    if not isinstance(predictor, ExportablePredictor):
        raise OptionError(f"predictor {predictor.name!r} cannot be exported to ONNX (it has no export_module and noise_dims)")
    if dtype not in ("float32", "float64"):
        raise OptionError(f"dtype: {dtype!r} is not one of float32, float64")
    if exporter not in EXPORTERS:
        raise OptionError(f"exporter: {exporter!r} is not one of {', '.join(EXPORTERS)}")
    if exporter == "dynamo" and importlib.util.find_spec("onnxscript") is None:
        raise MissingDependencyError("the dynamo exporter needs onnxscript, which no extra installs: pip install onnxscript")
    float_type = getattr(torch, dtype)
    module = predictor.export_module(obs_len, pred_len).eval().to(float_type)
    noise_dims = tuple(int(d) for d in predictor.noise_dims(pred_len))
    output_kind = getattr(module, "output_kind", "positions")
    if output_kind not in OUTPUT_KINDS:
        raise OptionError(
            f"predictor {predictor.name!r}: export module output_kind {output_kind!r} is not one of {', '.join(OUTPUT_KINDS)}"
        )
    used = [name for name in inspect.signature(module.forward).parameters if name in INPUTS]
    if used[0] != "obs" or used[-1] != "noise":
        raise OptionError(f"predictor {predictor.name!r}: export module inputs {used} must start with obs and end with noise")
    # A model reading the lead's plan (inputs plan, plan_valid) names its plan's frame count.
    plan_frames = int(getattr(module, "plan_frames", 0))
    if ("plan" in used) != bool(plan_frames):
        raise OptionError(f"predictor {predictor.name!r}: export module reads a plan but declares no plan_frames, or the reverse")
    shapes = _symbolic_shapes(obs_len, pred_len, noise_dims, dtype, plan_frames)
    example = {
        "obs": torch.randn(2, obs_len, 3, 2, dtype=float_type),
        "classes": torch.tensor([[0, 1, 2], [0, 1, 2]]),
        "mask": torch.ones(2, 3, dtype=float_type),
        "plan": torch.randn(2, plan_frames, 2, dtype=float_type) * 100,
        "plan_valid": torch.ones(2, plan_frames, dtype=float_type),
        "noise": torch.randn(2, 4, *noise_dims, dtype=float_type),
    }
    model = _graph(module, example, used, shapes, exporter)
    candidates_module = getattr(predictor, "candidates_module", None) if plan_frames else None
    candidates = None
    if candidates_module is not None:
        candidate_shapes = _candidate_shapes(shapes)
        plans = {"plan": example["plan"][:, None].repeat(1, 3, 1, 1), "plan_valid": example["plan_valid"][:, None].repeat(1, 3, 1)}
        candidates = _graph(
            candidates_module(obs_len, pred_len).eval().to(float_type), {**example, **plans}, used, candidate_shapes, exporter
        )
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
        "preprocessing": PREPROCESSING + (" " + PLAN_PREPROCESSING if plan_frames else ""),
        **(
            {
                "plan": {
                    "form": "space-time",
                    "first_frame": pred_len + 1 - plan_frames,
                    "frames": plan_frames,
                    "inputs": ["plan", "plan_valid"],
                    "units": "feet, map axes, relative to the last observed ego position",
                }
            }
            if plan_frames
            else {}
        ),
        **(
            {
                "candidates": {
                    "file": candidates_path(Path(out)).name,
                    "contract": CANDIDATES_CONTRACT,
                    "inputs": {name: candidate_shapes[name] for name in used},
                    "outputs": {OUTPUT: {**candidate_shapes[OUTPUT], "kind": output_kind}},
                }
            }
            if candidates is not None
            else {}
        ),
        "noise": {
            "input": "noise",
            "distribution": "standard normal",
            "dims": list(noise_dims),
            "seeding": "followme_core.seeding.standard_normal(seed, batch, (samples, *dims)), keyed per window",
            # "per_driver": the noise is a driver's style, which a closed-loop engine draws once per driver and keeps.
            **({"held": predictor.noise_held} if getattr(predictor, "noise_held", None) else {}),
            # How many leading dims are held, where fewer than all (the rest is drawn afresh at each prediction).
            **(
                {"held_dims": int(predictor.noise_held_dims)}
                if getattr(predictor, "noise_held", None) and getattr(predictor, "noise_held_dims", None) not in (None, noise_dims[0])
                else {}
            ),
        },
        "opset": OPSET,
        "exported_with": {"torch": torch.__version__, "onnx": onnx.__version__, "exporter": exporter},
        "followme_version": __version__,
        "commit": git_commit(),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        **(extra_card or {}),
    }
    out = Path(out)
    atomic_write_bytes(out, model.SerializeToString())
    if candidates is not None:
        atomic_write_bytes(candidates_path(out), candidates.SerializeToString())
    if card_file:
        write_card(out, card)
    return card


def write_card(model_path: Path, card: dict[str, Any]) -> None:
    atomic_write_bytes(card_path(model_path), json.dumps(card, indent=2, default=_jsonable).encode())


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")
