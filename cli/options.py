"""Options shared by several commands, declared once here, and the error translation every command uses."""

from __future__ import annotations

import math

import functools
import json
import shlex
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

from followme_core.api import DATA_PARAMETERS, create_predictor, open_dataset
from followme_core.errors import FollowMeError, missing_extra
from followme_core.paths import strict_json

Decorator = Callable[[Callable[..., Any]], Callable[..., Any]]


def gathered(gather: Callable[..., dict[str, Any]], *names: str) -> Decorator:
    """Hand the command ``gather(**the options names)``'s keyword arguments in place of those options."""

    def decorate(function: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(function)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            gathered_kwargs = gather(**{name: kwargs.pop(name) for name in names})
            return function(*args, **kwargs, **gathered_kwargs)

        return wrapper

    return decorate


def stacked(*decorators: Decorator) -> Decorator:
    """One decorator applying ``decorators`` so that the options appear in ``--help`` in the given order."""

    def decorate(function: Callable[..., Any]) -> Callable[..., Any]:
        for decorator in reversed(decorators):
            function = decorator(function)
        return function

    return decorate


seed_option = click.option("--seed", type=int, default=0, show_default=True, help="Seed: the same seed gives the same samples (or model).")
samples_option = click.option(
    "--samples", "num_samples", type=click.IntRange(min=1), default=20, show_default=True, help="Samples K per window."
)
split_option = click.option("--split", default="test", show_default=True, help="Which split.")
json_option = click.option("--json", "as_json", is_flag=True, help="One strict JSON object (null for NaN) instead of a table.")
threads_option = click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True, help="onnxruntime intra-op threads.")
#: How an exported model is sampled: ``--samples`` (as ``num_samples``), ``--seed`` and ``--threads``.
model_sampling_options = stacked(samples_option, seed_option, threads_option)


class FiniteFloat(click.ParamType):
    """A finite number (NaN and inf refused, which ``float`` and ``click.FloatRange`` let through), above ``minimum``
    (strictly where ``above``)."""

    name = "number"

    def __init__(self, minimum: float | None = None, above: bool = False) -> None:
        self.minimum, self.above = minimum, above

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> float:
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        if self.minimum is not None and (number <= self.minimum if self.above else number < self.minimum):
            self.fail(f"{value!r} must be {'above' if self.above else 'at least'} {self.minimum:g}", param, ctx)
        return number


#: A finite number above zero (lane widths, frame rates).
POSITIVE = FiniteFloat(0.0, above=True)
#: A finite number of at least zero (time gaps).
NON_NEGATIVE = FiniteFloat(0.0)


def file_option(*names: str, **settings: Any) -> Decorator:
    """An option naming a file, which the command gets as a Path (None when not given)."""
    return click.option(*names, type=click.Path(dir_okay=False, path_type=Path), **settings)


def folder_option(*names: str, **settings: Any) -> Decorator:
    """An option naming a folder, which the command gets as a Path (None when not given)."""
    return click.option(*names, type=click.Path(file_okay=False, path_type=Path), **settings)


def checkpoint_option(
    required: bool = False, help: str = "Run folder of the (single) trained predictor (from `followme train`)."
) -> Decorator:
    return click.option("--checkpoint", type=click.Path(file_okay=False), required=required, default=None, help=help)


def model_option(required: bool = False, help: str = "Model file, for predictors that read one (e.g. onnx).") -> Decorator:
    return click.option("--model", "model_path", type=click.Path(dir_okay=False), required=required, default=None, help=help)


def horizon_option(default: str | None = "3s", help: str = "Prediction horizon, e.g. 3s, 5s, 8s.", required: bool = False) -> Decorator:
    return click.option("--horizon", default=default, show_default=default is not None, required=required, help=help)


#: ``--data``: the data folder, as the command's ``data_dir`` (None: the data set looks in its default places).
data_dir_option = click.option(
    "--data",
    "data_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Data folder; default $FOLLOWME_DATA, then ../shared/data beside the checkout, then the user data folder.",
)

dataset_options = stacked(
    click.option("--dataset", "dataset_name", default="followme", show_default=True, help="Registered data set (see `followme plugins`)."),
    data_dir_option,
    click.option(
        "--cache-dir",
        type=click.Path(file_okay=False),
        default=None,
        help="Window cache; default $FOLLOWME_CACHE or the user cache folder.",
    ),
    click.option(
        "--windows",
        "window_mode",
        type=click.Choice(["intersections", "all"]),
        default=None,
        help="The paper's intersection windows, or every start frame; default the data set's (followme: intersections).",
    ),
    click.option("--skip-bad-files", is_flag=True, help="Skip malformed recordings with a warning instead of failing."),
    click.option("--scene", default=None, help="Scene of data sets that have several (eth_ucy: the held-out one, e.g. zara1)."),
    gathered(
        lambda **options: {"data": dataset_kwargs(**options)},
        "dataset_name",
        "data_dir",
        "cache_dir",
        "window_mode",
        "skip_bad_files",
        "scene",
    ),
)
"""``--dataset``, ``--data``, ``--cache-dir``, ``--windows``, ``--skip-bad-files``, ``--scene``: the command gets
them as ``data``, ``open_dataset``'s keyword arguments (``dataset_kwargs``), which ``open_data`` opens."""


def dataset_kwargs(
    dataset_name: str, data_dir: str | None, cache_dir: str | None, window_mode: str | None, skip_bad_files: bool, scene: str | None = None
) -> dict[str, Any]:
    """The data set options as ``open_dataset``'s keyword arguments, its name under ``name``."""
    kwargs = {"name": dataset_name, "data_dir": data_dir, "cache_dir": cache_dir, "skip_bad_files": skip_bad_files}
    # Only when given, so each data set keeps its own default and data sets without scenes never see the option.
    if window_mode is not None:
        kwargs["windows"] = window_mode
    if scene is not None:
        kwargs["scene"] = scene
    return kwargs


def open_data(data: dict[str, Any]):
    """The data set ``dataset_options`` chose (its ``data`` argument)."""
    return open_dataset(**data)


#: ``--predictor-option [NAME:]KEY=VALUE``, the command gets its values as ``option_values``.
predictor_option_values = click.option(
    "--predictor-option",
    "option_values",
    multiple=True,
    metavar="[NAME:]KEY=VALUE",
    help="An option of the predictor's factory (VALUE as JSON, else a string), e.g. accel_psd=3; NAME: limits it to one "
    "predictor. Repeatable; `followme plugins --json` lists each predictor's options.",
)


@dataclass(frozen=True)
class PredictorChoice:
    """The predictors ``--predictor NAME[@RUN]``, ``--checkpoint``, ``--model`` and ``--predictor-option`` name."""

    specs: tuple[str, ...]
    checkpoint: str | None
    model_path: str | None
    option_values: tuple[str, ...]

    def build(self, dataset: Any) -> dict[str, Any]:
        """Label -> predictor for each ``NAME[@RUN]`` spec, for ``dataset``'s data (its frame rate and
        length unit); ``--checkpoint``/``--model`` apply to a lone predictor."""
        if (self.checkpoint or self.model_path) and len(self.specs) > 1:
            raise click.UsageError("--checkpoint and --model apply to one --predictor; compare trained runs with NAME@RUN_DIR")
        predictors = {}
        for spec in self.specs:
            name, _, run = spec.partition("@")
            options = {**({"model": self.model_path} if self.model_path else {}), **parse_predictor_options(self.option_values, name)}
            label = f"{name}@{Path(run).name}" if run else name
            predictors[label] = create_predictor(name, run or self.checkpoint, dataset.frame_rate, dataset.length_unit, **options)
        return predictors


def _predictor_choice(
    predictor_specs: tuple[str, ...] | str, checkpoint: str | None, model_path: str | None, option_values: tuple[str, ...]
):
    specs = (predictor_specs,) if isinstance(predictor_specs, str) else tuple(predictor_specs)
    return {"chosen": PredictorChoice(specs, checkpoint, model_path, option_values)}


def prediction_options(multiple: bool = False) -> Decorator:
    """What to predict and how: ``--predictor NAME[@RUN]`` (repeatable where ``multiple``), ``--checkpoint DIR``,
    ``--model PATH`` and ``--predictor-option [NAME:]KEY=VALUE``, which the command gets as ``chosen``, a
    ``PredictorChoice``; then ``--horizon``, ``--split``, ``--samples`` (as ``num_samples``) and ``--seed``."""
    return stacked(
        click.option(
            "--predictor",
            "predictor_specs",
            multiple=multiple,
            required=True,
            help="Registered predictor (see `followme plugins`)"
            + ("; repeat to compare. NAME@RUN_DIR loads a trained run." if multiple else "."),
        ),
        checkpoint_option(),
        model_option(),
        predictor_option_values,
        gathered(_predictor_choice, "predictor_specs", "checkpoint", "model_path", "option_values"),
        horizon_option(),
        split_option,
        samples_option,
        seed_option,
    )


def predictor_by_name(required: bool, help: str) -> Decorator:
    """The predictor a command builds itself (train, export): ``--predictor NAME`` and ``--predictor-option
    [NAME:]KEY=VALUE``; the command gets ``predictor_name`` and ``predictor_options``, the options that apply
    to it ({} without a name)."""

    def gather(predictor_name: str | None, option_values: tuple[str, ...]) -> dict[str, Any]:
        options = parse_predictor_options(option_values, predictor_name) if predictor_name else {}
        return {"predictor_name": predictor_name, "predictor_options": options}

    return stacked(
        click.option("--predictor", "predictor_name", required=required, default=None, help=help),
        predictor_option_values,
        gathered(gather, "predictor_name", "option_values"),
    )


def parse_predictor_options(option_values: tuple[str, ...], predictor: str) -> dict[str, Any]:
    """The ``--predictor-option`` values that apply to ``predictor``: ``KEY=VALUE`` to every one, ``NAME:KEY=VALUE`` to NAME's."""
    options: dict[str, Any] = {}
    for text in option_values:
        target, colon, assignment = text.partition(":") if ":" in text.partition("=")[0] else ("", "", text)
        key, equals, raw = assignment.partition("=")
        key = key.strip()
        if not equals or not key:
            raise click.UsageError(f"--predictor-option {text!r}: expected KEY=VALUE or NAME:KEY=VALUE")
        if colon and target != predictor:
            continue
        if key in DATA_PARAMETERS:
            raise click.UsageError(f"--predictor-option {text!r}: {key} comes from the data set, not an option")
        try:
            options[key] = json.loads(raw)
        except ValueError:
            options[key] = raw
    return options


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


class Progress:
    """``progress(done, total)`` callbacks drawn as a click progress bar on stderr, opened at the first call."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.bar: Any = None

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            self.bar = click.progressbar(length=total, label=self.label, file=sys.stderr).__enter__()
        self.bar.update(done)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc_info)


def command_line() -> str:
    """The command as run, for the records a command writes."""
    return shlex.join(["followme", *sys.argv[1:]])


def warn(message: str) -> None:
    """A ``followme: ...`` line on stderr, for what the API reports while it works."""
    click.echo(f"followme: {message}", err=True)


def split_names(value: str | None) -> list[str] | None:
    """``"ade,fde"`` -> ``["ade", "fde"]``; None stays None."""
    return None if value is None else [part.strip() for part in value.split(",") if part.strip()]


def echo_json(value: Any, one_line: tuple[str, ...] = ()) -> None:
    """Print ``value`` as strict JSON: NaN and infinities (a metric with no successful point) become null.

    The top-level lists named in ``one_line`` print one element a line (e.g. one sample of ``[K, T, 2]``
    positions a line) instead of one number a line."""
    value = strict_json(value)
    compact = {key: value.pop(key) for key in one_line if key in value}
    text = json.dumps(value, indent=2, allow_nan=False)
    if compact:
        parts = [
            f'  "{key}": [\n' + ",\n".join(f"    {json.dumps(item, allow_nan=False, separators=(',', ':'))}" for item in items) + "\n  ]"
            for key, items in compact.items()
        ]
        text = text[: text.rindex("}")].rstrip() + ("," if value else "") + "\n" + ",\n".join(parts) + "\n}"
    click.echo(text)


#: Metric details that count failures: shown only where not zero.
FAILURE_KEYS = ("failed_", "not_converged", "degenerate", "no_lead_path")
#: Metrics listed first, in this order; the rest by name.
LEADING_METRICS = ("ade", "fde")


def metric_rows(metrics: dict[str, Any], units: dict[str, str]) -> list[list[Any]]:
    """Rows [metric, value, unit, notes] for a table of a report's metrics: ADE then FDE, the rest by
    name; a fitted metric's details in its notes, its failure fractions only where they are not zero
    (``fit_success`` only below 1)."""
    order = sorted(metrics, key=lambda name: (LEADING_METRICS.index(name) if name in LEADING_METRICS else len(LEADING_METRICS), name))
    rows = []
    for name in order:
        value = metrics[name]
        if not isinstance(value, dict):
            rows.append([name, value, units.get(name, ""), ""])
            continue
        notes = []
        for key, detail in value.items():
            if key == "value" or (key == "fit_success" and detail == 1) or (key.startswith(FAILURE_KEYS) and not detail):
                continue
            notes.append(f"{key} {_cell(detail)}")
        rows.append([name, value.get("value"), units.get(name, ""), ", ".join(notes)])
    return rows


def summary_lines(summary: dict[str, Any], indent: str = "") -> list[str]:
    """A nested summary (``followme train``'s) as ``key: value`` lines, nested dicts indented below their key."""
    lines = []
    for key, value in summary.items():
        if isinstance(value, dict):
            lines.append(f"{indent}{key}:")
            lines.extend(summary_lines(value, indent + "  "))
        elif isinstance(value, list) and all(not isinstance(v, (dict, list)) for v in value):
            lines.append(f"{indent}{key}: {', '.join(_cell(v) for v in value)}")
        else:
            lines.append(f"{indent}{key}: {_cell(value)}")
    return lines


def format_table(header: list[str], rows: list[list[Any]]) -> str:
    cells = [header] + [[_cell(v) for v in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}" if abs(value) < 1e-2 and value != 0 else f"{value:.3f}"
    if value is None:
        return "-"
    return str(value)
