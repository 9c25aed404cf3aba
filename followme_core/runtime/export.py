"""``followme export``: a predictor to an ONNX graph plus the model card the runtime checks.

Needs the ``train`` extra (torch, onnx). What an exportable predictor has is
``followme_core.interfaces.ExportablePredictor``.
"""

from __future__ import annotations

import inspect
import io
import json
import shlex
import subprocess
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from followme_core.errors import OptionError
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


def _graph(module: Any, example: dict[str, Any], names: list[str], shapes: dict[str, dict[str, Any]]) -> Any:
    """``module`` traced on ``example``'s inputs ``names`` to an ONNX model, with ``shapes``' named dimensions dynamic, checked by onnx."""
    import onnx
    import torch

    dynamic = {name: {i: d for i, d in enumerate(shapes[name]["shape"]) if isinstance(d, str)} for name in [*names, OUTPUT]}
    buffer = io.BytesIO()
    with torch.no_grad():
        torch.onnx.export(
            module,
            tuple(example[name] for name in names),
            buffer,
            input_names=names,
            output_names=[OUTPUT],
            dynamic_axes=dynamic,
            opset_version=OPSET,
            dynamo=False,
        )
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
) -> dict[str, Any]:
    """Write ``out`` (.onnx) and, with ``card_file``, its card (.json); returns the card. The graph is checked with onnx's checker.

    ``dtype`` (float32 or float64) is the precision of the graph's floating inputs and output. A plan
    model whose predictor has a ``candidates_module`` (see ``followme_core.runtime``) also gets its
    candidate-plans graph, ``NAME.candidates.onnx``, named in the card's ``candidates``.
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
    model = _graph(module, example, used, shapes)
    candidates_module = getattr(predictor, "candidates_module", None) if plan_frames else None
    candidates = None
    if candidates_module is not None:
        candidate_shapes = _candidate_shapes(shapes)
        plans = {"plan": example["plan"][:, None].repeat(1, 3, 1, 1), "plan_valid": example["plan_valid"][:, None].repeat(1, 3, 1)}
        candidates = _graph(candidates_module(obs_len, pred_len).eval().to(float_type), {**example, **plans}, used, candidate_shapes)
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
        },
        "opset": OPSET,
        "exported_with": {"torch": torch.__version__, "onnx": onnx.__version__},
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


def export_model(
    out: str | Path,
    checkpoint: str | Path | None = None,
    predictor: str | None = None,
    horizon: str | None = None,
    dataset_options: dict[str, Any] | None = None,
    dtype: str = "float32",
    score: bool = True,
    num_samples: int = 20,
    seed: int = 0,
    command: str = "",
    predictor_options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """``followme export``: a trained run (``checkpoint``) or an untrained ``predictor`` at ``horizon``
    to the ONNX graph ``out``, scored on the test split when ``score``, and its card written once beside it. Returns the card."""
    from followme_core.api import create_predictor, evaluate, open_dataset, read_run
    from followme_core.plugin_system.manager import get_plugin_manager
    from followme_core.runtime import OnnxPredictor

    if (checkpoint is None) == (predictor is None):
        raise OptionError("export: give exactly one of a checkpoint (a run folder) or a predictor name")
    options = dict(dataset_options or {})
    extra: dict[str, Any] = {}
    if checkpoint is not None:
        run = read_run(checkpoint)
        predictor, horizon = run["predictor"], run["config"]["horizon"]
        options["name"] = run["dataset"]
        extra = {"source_checkpoint": str(checkpoint), "training_command": run.get("command"), "training_summary": run.get("summary")}
    elif horizon is None:
        raise OptionError("export: a horizon is needed with a predictor name")
    dataset = open_dataset(options.pop("name", "followme"), **options)
    model = create_predictor(predictor, checkpoint, dataset.frame_rate, dataset.length_unit, **(predictor_options or {}))
    out = Path(out)
    windows = dataset.windows("test", horizon)
    card = export_onnx(
        model,
        out,
        horizon,
        windows.protocol["obs_len"],
        dataset.pred_len(horizon),
        dataset.frame_rate,
        {"dataset": dataset.name, **extra},
        dtype,
        card_file=False,
    )
    if score:
        # Every metric by name: one the data lacks the context for is an error rather than left off the card.
        metrics = get_plugin_manager().names("metric")
        result = evaluate(OnnxPredictor(out, card=card), dataset, "test", horizon, metrics, num_samples, seed).report
        card["test_metrics"] = {
            "split": "test",
            "n_windows": result["n_windows"],
            "num_samples": num_samples,
            "seed": seed,
            "protocol": result["protocol"],
            "metrics": result["metrics"],
            "units": result["units"],
            "measured_with": shlex.join(
                [
                    "followme",
                    "eval",
                    "--predictor",
                    "onnx",
                    "--model",
                    str(out),
                    "--horizon",
                    horizon,
                    "--dataset",
                    dataset.name,
                    "--samples",
                    str(num_samples),
                    "--seed",
                    str(seed),
                    "--json",
                ]
            ),
        }
    card["export_command"] = command
    write_card(out, card)  # once, complete
    return card
