"""Options shared by several commands, and the error translation every command uses."""

from __future__ import annotations

import functools
import json
from pathlib import Path
from collections.abc import Callable
from typing import Any

import click

from followme_core.errors import FollowMeError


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
    """Show a FollowMeError as a one-line click error instead of a traceback."""

    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return function(*args, **kwargs)
        except FollowMeError as exc:
            raise click.ClickException(str(exc)) from None

    return wrapper


def split_names(value: str | None) -> list[str] | None:
    """``"ade,fde"`` -> ``["ade", "fde"]``; None stays None."""
    return None if value is None else [part.strip() for part in value.split(",") if part.strip()]


def echo_json(value: Any) -> None:
    click.echo(json.dumps(value, indent=2, sort_keys=False))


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


def predictor_options(function: Callable[..., Any]) -> Callable[..., Any]:
    """``--predictor NAME[@RUN]`` (repeatable), ``--checkpoint DIR`` and ``--model PATH`` for a single predictor."""
    decorators = [
        click.option("--predictor", "predictor_specs", multiple=True, required=True,
                     help="Registered predictor; repeat to compare. NAME@RUN_DIR loads a trained run."),
        click.option("--checkpoint", type=click.Path(), default=None, help="Run folder of the (single) trained predictor."),
        click.option("--model", "model_path", type=click.Path(dir_okay=False), default=None, help="Model file, for predictors that read one (e.g. onnx)."),
    ]
    for decorator in reversed(decorators):
        function = decorator(function)
    return function


def build_predictors(predictor_specs: tuple[str, ...], checkpoint: str | None, model_path: str | None, frame_rate: float) -> dict[str, Any]:
    """Label -> predictor for each ``NAME[@RUN]`` spec (for data of ``frame_rate`` Hz); ``--checkpoint``/``--model`` apply to a lone predictor."""
    from followme_core.api import create_predictor

    if (checkpoint or model_path) and len(predictor_specs) > 1:
        raise click.UsageError("--checkpoint and --model apply to one --predictor; compare trained runs with NAME@RUN_DIR")
    predictors = {}
    for spec in predictor_specs:
        name, _, run = spec.partition("@")
        options = {"model": model_path} if model_path else {}
        label = f"{name}@{Path(run).name}" if run else name
        predictors[label] = create_predictor(name, run or checkpoint, frame_rate, **options)
    return predictors
