"""Options shared by several commands, and the error translation every command uses."""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from collections.abc import Callable
from typing import Any

import click
import numpy as np

from followme_core.api import DATA_PARAMETERS
from followme_core.errors import FollowMeError, missing_extra


def dataset_options(function: Callable[..., Any]) -> Callable[..., Any]:
    """``--dataset``, ``--data``, ``--cache-dir``, ``--windows``, ``--skip-bad-files``, ``--scene``."""
    decorators = [
        click.option("--dataset", "dataset_name", default="followme", show_default=True, help="Registered data set (see `followme plugins`)."),
        click.option("--data", "data_dir", type=click.Path(file_okay=False), default=None,
                     help="Data folder; default $FOLLOWME_DATA, then ../shared/data beside the checkout, then the user data folder."),
        click.option("--cache-dir", type=click.Path(file_okay=False), default=None, help="Window cache; default $FOLLOWME_CACHE or the user cache folder."),
        click.option("--windows", "window_mode", type=click.Choice(["intersections", "all"]), default=None,
                     help="The paper's intersection windows, or every start frame; default the data set's (followme: intersections)."),
        click.option("--skip-bad-files", is_flag=True, help="Skip malformed recordings with a warning instead of failing."),
        click.option("--scene", default=None, help="Scene of data sets that have several (eth_ucy: the held-out one, e.g. zara1)."),
    ]
    for decorator in reversed(decorators):
        function = decorator(function)
    return function


def dataset_kwargs(dataset_name: str, data_dir: str | None, cache_dir: str | None, window_mode: str | None, skip_bad_files: bool,
                   scene: str | None = None) -> dict[str, Any]:
    kwargs = {"name": dataset_name, "data_dir": data_dir, "cache_dir": cache_dir, "skip_bad_files": skip_bad_files}
    # Only when given, so each data set keeps its own default and data sets without scenes never see the option.
    if window_mode is not None:
        kwargs["windows"] = window_mode
    if scene is not None:
        kwargs["scene"] = scene
    return kwargs


def open_dataset_from_options(**options: Any):
    from followme_core.api import open_dataset

    kwargs = dataset_kwargs(**options)
    return open_dataset(kwargs.pop("name"), **kwargs)


def expected_errors(function: Callable[..., Any]) -> Callable[..., Any]:
    """Show a FollowMeError, a missing extra (torch, onnx, matplotlib) or a file system error as a
    one-line click error instead of a traceback."""

    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return function(*args, **kwargs)
        except FollowMeError as exc:
            raise click.ClickException(str(exc)) from None
        except ModuleNotFoundError as exc:
            missing = missing_extra(exc, f"`{click.get_current_context().command_path}`")
            if missing is None:
                raise
            raise click.ClickException(str(missing)) from None
        except OSError as exc:
            if exc.filename is None:
                raise
            raise click.ClickException(f"{exc.filename}: {exc.strerror or exc}") from None

    return wrapper


def split_names(value: str | None) -> list[str] | None:
    """``"ade,fde"`` -> ``["ade", "fde"]``; None stays None."""
    return None if value is None else [part.strip() for part in value.split(",") if part.strip()]


def echo_json(value: Any) -> None:
    """Print ``value`` as strict JSON: NaN and infinities (a metric with no successful point) become null."""
    click.echo(json.dumps(strict_json(value), indent=2, allow_nan=False))


def strict_json(value: Any) -> Any:
    """``value`` with every non-finite float (numpy's too) replaced by None, recursively."""
    if isinstance(value, dict):
        return {key: strict_json(v) for key, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def format_table(header: list[str], rows: list[list[Any]]) -> str:
    cells = [header] + [[_cell(v) for v in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}" if abs(value) < 1e-2 and value != 0 else f"{value:.3f}"
    return str(value)


#: ``--predictor-option [NAME:]KEY=VALUE`` alone, for commands that name their predictor otherwise (train, export).
predictor_option_values = click.option(
    "--predictor-option", "option_values", multiple=True, metavar="[NAME:]KEY=VALUE",
    help="An option of the predictor's factory (VALUE as JSON, else a string), e.g. accel_psd=3; NAME: limits it to one "
         "predictor. Repeatable; `followme plugins --json` lists each predictor's options.")


def predictor_options(multiple: bool = False) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--predictor NAME[@RUN]`` (repeatable where ``multiple``), ``--checkpoint DIR``, ``--model PATH``
    and ``--predictor-option [NAME:]KEY=VALUE``; the command receives them as ``predictor_specs``
    (a tuple, or one name), ``checkpoint``, ``model_path`` and ``option_values``."""
    decorators = [
        click.option("--predictor", "predictor_specs", multiple=multiple, required=True,
                     help="Registered predictor (see `followme plugins`)" + ("; repeat to compare. NAME@RUN_DIR loads a trained run." if multiple else ".")),
        click.option("--checkpoint", type=click.Path(), default=None, help="Run folder of the (single) trained predictor (from `followme train`)."),
        click.option("--model", "model_path", type=click.Path(dir_okay=False), default=None, help="Model file, for predictors that read one (e.g. onnx)."),
        predictor_option_values,
    ]

    def decorate(function: Callable[..., Any]) -> Callable[..., Any]:
        for decorator in reversed(decorators):
            function = decorator(function)
        return function

    return decorate


def parse_predictor_options(option_values: tuple[str, ...], predictor: str) -> dict[str, Any]:
    """The ``--predictor-option`` values that apply to ``predictor``: ``KEY=VALUE`` to every one, ``NAME:KEY=VALUE`` to NAME's."""
    options: dict[str, Any] = {}
    for text in option_values:
        target, colon, assignment = text.partition(":") if ":" in text.partition("=")[0] else ("", "", text)
        key, equals, raw = assignment.partition("=")
        if not equals or not key.strip():
            raise click.UsageError(f"--predictor-option {text!r}: expected KEY=VALUE or NAME:KEY=VALUE")
        if colon and target != predictor:
            continue
        if key.strip() in DATA_PARAMETERS:
            raise click.UsageError(f"--predictor-option {text!r}: {key.strip()} comes from the data set, not an option")
        try:
            options[key.strip()] = json.loads(raw)
        except ValueError:
            options[key.strip()] = raw
    return options


def build_predictors(predictor_specs: tuple[str, ...] | str, checkpoint: str | None, model_path: str | None, option_values: tuple[str, ...],
                     dataset: Any = None) -> dict[str, Any]:
    """Label -> predictor for each ``NAME[@RUN]`` spec, for the data of ``dataset`` (its frame rate and
    length unit); ``--checkpoint``/``--model`` apply to a lone predictor."""
    from followme_core.api import create_predictor

    specs = (predictor_specs,) if isinstance(predictor_specs, str) else predictor_specs
    if (checkpoint or model_path) and len(specs) > 1:
        raise click.UsageError("--checkpoint and --model apply to one --predictor; compare trained runs with NAME@RUN_DIR")
    data = {"frame_rate": dataset.frame_rate, "length_unit": dataset.length_unit} if dataset is not None else {}
    predictors = {}
    for spec in specs:
        name, _, run = spec.partition("@")
        options = {**({"model": model_path} if model_path else {}), **parse_predictor_options(option_values, name)}
        label = f"{name}@{Path(run).name}" if run else name
        predictors[label] = create_predictor(name, run or checkpoint, **data, **options)
    return predictors
