"""Figures: predicted samples on the map, error breakdowns, training curves.

matplotlib is an optional extra (``pip install 'followme-drive[plot]'``), imported only here; figures
are made outside pyplot, so they render headless and leave the user's backend alone. Every
function returns the Figure it saved, so tests can check the data.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from followme_core.errors import MissingDependencyError
from followme_core.scene import Batch, VehicleClass

if TYPE_CHECKING:
    from matplotlib.figure import Figure

COLOURS = {"ego": "black", "lead": "tab:blue", "other": "0.6", "truth": "tab:green", "samples": "tab:red"}


def new_figure(figsize: tuple[float, float]) -> Figure:
    """A figure outside pyplot's registry: nothing global changes (the user's backend stays) and
    it is freed with its last reference."""
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise MissingDependencyError("plotting needs matplotlib: pip install 'followme-drive[plot]'") from None
    return Figure(figsize=figsize)


def confidence_ellipse(points: np.ndarray, quantile_scale: float = 2.4477) -> np.ndarray:
    """``[64, 2]`` outline of the 95% Gaussian confidence ellipse of ``points [K, 2]`` (2.4477 = sqrt of chi2(2) at 0.95)."""
    centre = points.mean(0)
    cov = np.cov(points.T) + 1e-9 * np.eye(2)
    values, vectors = np.linalg.eigh(cov)
    angle = np.linspace(0, 2 * np.pi, 64)
    circle = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return centre + quantile_scale * (circle * np.sqrt(values)) @ vectors.T


def draw_window(ax: Any, batch: Batch, index: int, samples: np.ndarray | None, title: str = "") -> None:
    """One window on ``ax``: observed vehicles, the true future and ``samples [K, T, 2]`` (feet)."""
    num = int(batch.mask[index].sum())
    for row in range(num - 1, -1, -1):
        cls = VehicleClass(int(batch.classes[index, row])).name.lower()
        track = batch.obs[index, :, row]
        ax.plot(
            track[:, 0],
            track[:, 1],
            color=COLOURS[cls],
            lw=2 if row < 2 else 1,
            label=f"observed {cls}" if row < 2 or row == 2 else None,
            gid=f"observed-{row}",
        )
    if batch.future is not None:
        ax.plot(batch.future[index, :, 0], batch.future[index, :, 1], color=COLOURS["truth"], lw=2, label="true future", gid="truth")
    if samples is not None:
        for k, sample in enumerate(samples):
            ax.plot(
                sample[:, 0],
                sample[:, 1],
                color=COLOURS["samples"],
                lw=0.7,
                alpha=0.5,
                label="samples" if k == 0 else None,
                gid=f"sample-{k}",
            )
        if len(samples) > 2:
            outline = confidence_ellipse(samples[:, -1])
            ax.fill(outline[:, 0], outline[:, 1], color=COLOURS["samples"], alpha=0.15, label="95% region, last step", gid="region")
    # The view is square around the ego, its lead and the samples; far-away others may fall outside.
    points = [batch.obs[index, :, : min(num, 2)].reshape(-1, 2)]
    if batch.future is not None:
        points.append(batch.future[index])
    if samples is not None:
        points.append(samples.reshape(-1, 2))
    stacked = np.concatenate(points)
    centre = (stacked.min(0) + stacked.max(0)) / 2
    half = max(float((stacked.max(0) - stacked.min(0)).max()) * 0.6, 20.0)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_title(title, fontsize=8)
    ax.tick_params(labelsize=6)


def plot_windows(batch: Batch, predictions: Mapping[str, np.ndarray], out: Path, scores: Mapping[str, np.ndarray] | None = None) -> Figure:
    """A grid: a row per window of ``batch``, a column per predictor (``predictions``: name ->
    ``[B, K, T, 2]`` feet); ``scores`` (name -> ``[B]`` ADE) goes into the titles."""
    names = list(predictions) or [""]
    fig = new_figure((3.6 * len(names), 3.2 * len(batch)))
    axes = fig.subplots(len(batch), len(names), squeeze=False)
    for i in range(len(batch)):
        for j, name in enumerate(names):
            score = f", ADE {scores[name][i]:.2f} ft" if scores and name in scores else ""
            title = f"{name}{score}\n{batch.sources[i].removesuffix('.daq.csv.npy')}:{batch.start_frames[i]}"
            draw_window(axes[i, j], batch, i, predictions[name][i] if name else None, title)
    axes[0, 0].legend(fontsize=6, loc="best")
    fig.supxlabel("x (ft)")
    fig.supylabel("y (ft)")
    fig.tight_layout()
    save(fig, out)
    return fig


def plot_error_breakdown(breakdowns: Mapping[str, Mapping[str, Mapping[str, Any]]], out: Path) -> Figure:
    """Bars of ADE per group for every predictor; ``breakdowns``: predictor -> grouping -> value -> GroupErrors as a dict."""
    groupings = [g for g in next(iter(breakdowns.values())) if g != "all"]
    fig = new_figure((4 * (len(groupings) + 1), 3.2))
    axes = fig.subplots(1, len(groupings) + 1, squeeze=False)
    width = 0.8 / len(breakdowns)
    for col, grouping in enumerate(groupings):
        ax = axes[0, col]
        values = list(next(iter(breakdowns.values()))[grouping])
        for p, (name, breakdown) in enumerate(breakdowns.items()):
            ax.bar(np.arange(len(values)) + p * width, [breakdown[grouping][v]["ade"] for v in values], width, label=name)
        ax.set_xticks(np.arange(len(values)) + width * (len(breakdowns) - 1) / 2, values, fontsize=7)
        ax.set_title(f"ADE by {grouping}", fontsize=9)
        ax.set_ylabel("ft")
    ax = axes[0, -1]
    for p, (name, breakdown) in enumerate(breakdowns.items()):
        group = breakdown["all"]["all"]
        ax.bar(np.arange(2) + p * width, [group["longitudinal"], group["lateral"]], width, label=name)
    ax.set_xticks(np.arange(2) + width * (len(breakdowns) - 1) / 2, ["longitudinal", "lateral"], fontsize=7)
    ax.set_title("best sample's mean |error|", fontsize=9)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    save(fig, out)
    return fig


def plot_training_curves(records: Sequence[Mapping[str, Any]], out: Path) -> Figure:
    """Training loss and every validation score against the epoch, from a run's JSON-lines log
    (records ``{"epoch", "loss", "val": {name: score}}``)."""
    epochs = [r["epoch"] + 1 for r in records]
    val_keys = sorted({k for r in records for k in r.get("val", {})})
    fig = new_figure((8, 3.2))
    axes = fig.subplots(1, 2)
    axes[0].plot(epochs, [r["loss"] for r in records], label="train loss", gid="loss")
    axes[0].set_xlabel("epoch")
    axes[0].set_ylabel("loss")
    for key in val_keys:
        axes[1].plot(epochs, [r.get("val", {}).get(key, np.nan) for r in records], label=f"val {key}", gid=f"val-{key}")
    axes[1].set_xlabel("epoch")
    axes[1].set_ylabel("validation score")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    save(fig, out)
    return fig


def save(fig: Figure, out: Path) -> None:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


def plot_fusion(summary: Mapping[str, Any], out: Path) -> Figure:
    """The fusion analysis: histograms of the lead's and the others' weights, the mean norms of the
    ego's own embedding and of the fusion contributions over the horizon (from ``fusion_summary``),
    and, where ``summary`` has an ``ablation``, best-of-K ADE/FDE with only some contributions added."""
    ablation = summary.get("ablation")
    fig = new_figure((13.5 if ablation else 9, 3.4))
    hist_ax, norm_ax, *rest = fig.subplots(1, 3 if ablation else 2)
    edges = np.asarray(summary["histogram_edges"])
    centres, width = (edges[:-1] + edges[1:]) / 2, np.diff(edges)
    for name, colour in (("lead", COLOURS["lead"]), ("others", COLOURS["other"])):
        hist_ax.bar(centres, summary["histogram"][name], width, alpha=0.6, color=colour, label=f"{name} (n={summary['count'][name]})")
    hist_ax.set_xlabel("fusion weight (mean over horizon and channels)")
    hist_ax.set_ylabel("fraction of vehicles")
    hist_ax.legend(fontsize=7)
    seconds = np.asarray(summary["seconds"])
    for name in ("own", "fusion", "lead", "others"):
        norm_ax.plot(seconds, summary["mean_norm"][name], label=name)
    norm_ax.set_xlabel("prediction horizon (s)")
    norm_ax.set_ylabel("mean embedding norm")
    norm_ax.legend(fontsize=7)
    if ablation:
        (ablation_ax,) = rest
        names = list(ablation)
        positions = np.arange(len(names))
        for offset, metric in ((-0.2, "ade"), (0.2, "fde")):
            ablation_ax.bar(positions + offset, [ablation[n][metric] for n in names], 0.4, label=metric.upper())
        ablation_ax.set_xticks(positions, names, fontsize=8)
        ablation_ax.set_xlabel("fusion contributions added")
        ablation_ax.set_ylabel(f"best-of-{summary.get('num_samples', 'K')} error (ft)")
        ablation_ax.legend(fontsize=7)
    fig.tight_layout()
    save(fig, out)
    return fig


def plot_whatif(scene: Any, plans: Sequence[Any], results: Sequence[Any], out: Path, title: str = "", margin_ft: float = 40.0) -> Figure:
    """The map of one scene with each candidate's lead path (dashed) and predicted ego samples, overlaid
    in one colour per candidate; ``plans`` are the candidates' one-window ``LeadPlan`` s and ``results``
    their ``followme_core.whatif.WhatIfResult`` s; framed on the ego with ``margin_ft``. Feet."""
    fig = new_figure((6.4, 5.6))
    ax = fig.subplots()
    colours = [f"C{i % 10}" for i in range(len(results))]
    for plan, result, colour in zip(plans, results, colours):
        path = plan.positions[0, plan.valid[0]]
        ax.plot(path[:, 0], path[:, 1], ls="--", lw=1.2, color=colour, gid=f"plan-{result.label}")
        for k, sample in enumerate(result.samples):
            label = (
                f"{result.label}: {result.measures['lateral_deviation_ft']:.2f} ft off, gap {result.measures['time_gap_s']:.2f} s"
                if k == 0
                else None
            )
            ax.plot(sample[:, 0], sample[:, 1], lw=0.7, alpha=0.45, color=colour, label=label, gid=f"samples-{result.label}-{k}")
    for row in range(scene.num_vehicles - 1, -1, -1):
        cls = VehicleClass(int(scene.classes[row])).name.lower()
        ax.plot(
            scene.obs[:, row, 0],
            scene.obs[:, row, 1],
            color=COLOURS[cls],
            lw=2.5 if row < 2 else 1,
            label=f"observed {cls}" if row < 2 else None,
        )
    # Frame the ego: its observation and every candidate's samples, with a margin.
    ego = np.concatenate([scene.obs[:, 0], *(r.samples.reshape(-1, 2) for r in results)])
    low, high = ego.min(axis=0) - margin_ft, ego.max(axis=0) + margin_ft
    centre, half = (low + high) / 2, (high - low).max() / 2
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.set_xlabel("x (ft)")
    ax.set_ylabel("y (ft)")
    ax.set_title(title or "lead plans (dashed) and the ego samples a model predicts on each (not a measurement)", fontsize=8)
    ax.legend(fontsize=6, loc="best")
    fig.tight_layout()
    save(fig, out)
    return fig
