"""``followme score``: score saved predictions from any source with the registered metrics."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import click
import numpy as np

from followme_core.errors import FollowMeError, PluginError
from followme_core.scoring.evaluation import split_by_context
from followme_core.interfaces import Metric, metric_unit
from followme_core.metric_context import CONTEXT_ARRAYS, MetricContext
from followme_core.data.numpy_files import _READ_ERRORS, read_npz
from followme_core.validation import as_float_array

from .options import echo_json, expected_errors, format_table, split_names

#: Windows per metric update: bounds memory on large files without changing any score.
BATCH_WINDOWS = 2048


@click.command("score")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--metrics", "metric_names", default=None, help="Comma-separated metrics; default every registered metric.")
@click.option("--unit", "length_unit", default=None, help="Length unit of the positions (m for ETH/UCY); default the file's, else ft.")
@click.option("--json", "as_json", is_flag=True, help="One JSON object instead of a table.")
@expected_errors
def score(file: Path, metric_names: str | None, length_unit: str | None, as_json: bool) -> None:
    """Score predictions saved in FILE.npz: `gt` [B, T, 2] and `samples` [B, K, T, 2], feet unless --unit.

    This is the format `followme eval --save-samples` writes. Metrics that need the batch context
    (e.g. the lead's future) read the context arrays that command saves beside them (obs, classes,
    mask, lead_future, lead_plan_*, frame_rate, length_unit); a file without the ones a metric
    needs is refused in one line. Other arrays in FILE are ignored.
    """
    metrics = _create_metrics(split_names(metric_names))
    truth, samples = load_predictions(file)
    # Only the arrays some metric needs, so that other tools' files with arrays of the same names still score.
    needed = {field for metric in metrics.values() for field in metric.context_fields}
    try:
        context = load_context(file, length_unit, tuple(key for key in CONTEXT_ARRAYS if key.startswith(tuple(needed)) or key == "length_unit"))
    except FollowMeError as exc:
        if metric_names is not None:
            raise
        click.echo(f"followme: the file's context arrays are unusable ({exc}); scoring without them", err=True)
        context = load_context(file, length_unit, ("length_unit",))
    if metric_names is None:
        metrics, skipped = split_by_context(metrics, context)
        for problem in skipped:
            click.echo(f"followme: skipped: {problem}", err=True)
    for metric in metrics.values():
        context.require(metric.context_fields, metric.name)
    for start in range(0, len(truth), BATCH_WINDOWS):
        rows = slice(start, start + BATCH_WINDOWS)
        for metric in metrics.values():
            metric(samples[rows], truth[rows], context[rows])
    results = {name: _plain(metric.compute()) for name, metric in metrics.items()}
    b, k, t, _ = samples.shape
    units = {name: metric_unit(metric, context.length_unit) for name, metric in metrics.items()}
    if as_json:
        echo_json({"file": str(file), "n_windows": b, "num_samples": k, "pred_len": t, "metrics": results,
                   "units": units})
        return
    click.echo(f"{file}: {b} windows, K={k} samples, {t} future steps")
    rows = [_row(name, value, units[name]) for name, value in results.items()]
    click.echo(format_table(["metric", "value", "unit", "fit_success", "notes"], rows))


def load_predictions(file: Path) -> tuple[np.ndarray, np.ndarray]:
    """``gt [B, T, 2]`` and ``samples [B, K, T, 2]`` from ``file`` (no pickle), checked; FollowMeError says what is wrong."""
    arrays = read_npz(file, ("gt", "samples"))
    gt, samples = arrays["gt"], arrays["samples"]
    sizes: dict[str, int] = {}
    samples = as_float_array("samples", samples, ("B", "K", "T", 2), sizes)
    gt = as_float_array("gt", gt, ("B", "T", 2), sizes)
    if samples.shape[0] == 0 or samples.shape[1] == 0 or samples.shape[2] == 0:
        raise FollowMeError(f"{file}: samples of shape {samples.shape} hold no windows, samples or steps")
    return gt, samples


def load_context(file: Path, length_unit: str | None, keys: tuple[str, ...] = CONTEXT_ARRAYS) -> MetricContext:
    """The metric context saved in ``file`` from whichever of the arrays ``keys`` it holds, checked; FollowMeError says what is wrong."""
    try:
        with np.load(file, allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in keys if key in archive}
    except _READ_ERRORS as exc:
        raise FollowMeError(f"{file}: truncated or corrupt ({type(exc).__name__}: {exc})") from None
    return MetricContext.from_arrays(arrays, f"file {file}", length_unit)


def _create_metrics(names: list[str] | None) -> dict[str, Metric]:
    from followme_core.plugin_system.manager import get_plugin_manager

    manager = get_plugin_manager()
    available = manager.names("metric")
    unknown = [name for name in names or () if not _registered(manager, name)]
    if unknown:
        raise click.ClickException(f"unknown metric(s) {', '.join(unknown)}; available: {', '.join(available)}")
    return {name: manager.create("metric", name) for name in (names if names else available)}


def _registered(manager, name: str) -> bool:
    try:
        manager.get("metric", name)
    except PluginError:
        return False
    return True


def _plain(value: float | Mapping[str, float]) -> float | dict[str, float]:
    return float(value) if not isinstance(value, Mapping) else {key: float(v) for key, v in value.items()}


def _row(name: str, value: float | dict[str, float], unit: str) -> list[object]:
    if not isinstance(value, dict):
        return [name, value, unit, "", ""]
    notes = ", ".join(f"{key} {v:.3g}" for key, v in value.items() if key not in ("value", "fit_success") and v != 0)
    return [name, value["value"], unit, value.get("fit_success", ""), notes]
