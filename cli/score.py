"""``followme score``: score saved predictions from any source with the registered metrics."""

from __future__ import annotations

import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path

import click
import numpy as np

from followme_core.errors import FollowMeError, PluginError
from followme_core.interfaces import Metric, metric_unit
from followme_core.validation import as_float_array

from .options import echo_json, expected_errors, format_table, split_names

#: Windows per metric update: bounds memory on large files without changing any score.
BATCH_WINDOWS = 2048
_READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)


@click.command("score")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--metrics", "metric_names", default=None, help="Comma-separated metrics; default every registered metric.")
@click.option("--unit", "length_unit", default="ft", show_default=True, help="Length unit of the positions (m for ETH/UCY).")
@click.option("--json", "as_json", is_flag=True, help="One JSON object instead of a table.")
@expected_errors
def score(file: Path, metric_names: str | None, length_unit: str, as_json: bool) -> None:
    """Score predictions saved in FILE.npz: `gt` [B, T, 2] and `samples` [B, K, T, 2], feet unless --unit.

    This is the format `followme eval --save-samples` writes; other arrays in FILE are ignored.
    """
    metrics = _create_metrics(split_names(metric_names))
    truth, samples = load_predictions(file)
    for start in range(0, len(truth), BATCH_WINDOWS):
        for metric in metrics.values():
            metric(samples[start : start + BATCH_WINDOWS], truth[start : start + BATCH_WINDOWS])
    results = {name: _plain(metric.compute()) for name, metric in metrics.items()}
    b, k, t, _ = samples.shape
    units = {name: metric_unit(metric, length_unit) for name, metric in metrics.items()}
    if as_json:
        echo_json({"file": str(file), "n_windows": b, "num_samples": k, "pred_len": t, "metrics": _strict_json(results),
                   "units": units})
        return
    click.echo(f"{file}: {b} windows, K={k} samples, {t} future steps")
    rows = [_row(name, value, units[name]) for name, value in results.items()]
    click.echo(format_table(["metric", "value", "unit", "fit_success", "notes"], rows))


def load_predictions(file: Path) -> tuple[np.ndarray, np.ndarray]:
    """``gt [B, T, 2]`` and ``samples [B, K, T, 2]`` from ``file`` (no pickle), checked; FollowMeError says what is wrong."""
    try:
        loaded = np.load(file, allow_pickle=False)
    except FileNotFoundError:
        raise FollowMeError(f"{file}: no such file") from None
    except _READ_ERRORS as exc:
        raise FollowMeError(f"{file}: cannot read as .npz ({type(exc).__name__}: {exc})") from None
    if not isinstance(loaded, Mapping):
        raise FollowMeError(f"{file}: a single array, not an .npz archive of named arrays (gt, samples)")
    with loaded as archive:
        missing = [key for key in ("gt", "samples") if key not in archive]
        if missing:
            raise FollowMeError(f"{file}: missing array(s) {', '.join(missing)}; it holds: {', '.join(archive) or 'nothing'}")
        try:
            gt, samples = archive["gt"], archive["samples"]
        except _READ_ERRORS as exc:
            raise FollowMeError(f"{file}: truncated or corrupt ({type(exc).__name__}: {exc})") from None
    sizes: dict[str, int] = {}
    samples = as_float_array("samples", samples, ("B", "K", "T", 2), sizes)
    gt = as_float_array("gt", gt, ("B", "T", 2), sizes)
    if samples.shape[0] == 0 or samples.shape[1] == 0 or samples.shape[2] == 0:
        raise FollowMeError(f"{file}: samples of shape {samples.shape} hold no windows, samples or steps")
    return gt, samples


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


def _strict_json(results: dict[str, float | dict[str, float]]) -> dict[str, object]:
    """NaN (a metric with no successful point) as null, so that the output is valid JSON."""
    def clean(v: float) -> float | None:
        return None if np.isnan(v) else v

    return {name: {key: clean(v) for key, v in value.items()} if isinstance(value, dict) else clean(value) for name, value in results.items()}


def _row(name: str, value: float | dict[str, float], unit: str) -> list[object]:
    if not isinstance(value, dict):
        return [name, value, unit, "", ""]
    notes = ", ".join(f"{key} {v:.3g}" for key, v in value.items() if key not in ("value", "fit_success") and v != 0)
    return [name, value["value"], unit, value.get("fit_success", ""), notes]
