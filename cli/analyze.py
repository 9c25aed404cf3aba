"""``followme analyze``: the paper's analyses of errors and of the fusion block."""

from __future__ import annotations

import json

from dataclasses import asdict
from pathlib import Path

import click
import numpy as np

from followme_core.scoring.analysis import error_breakdown, fusion_ablation, fusion_summary
from followme_core.scoring.evaluation import predict_checked
from followme_core.paths import atomic_write_bytes, check_writable
from followme_core.api import create_predictor, read_run
from followme_core.errors import OptionError
from followme_core.interfaces import AnalysablePredictor
from followme_core.scoring.lead_plan_check import lead_reaction_check
from followme_core.scoring.plotting import plot_error_breakdown, plot_fusion

from .options import build_predictors, dataset_options, echo_json, expected_errors, format_table, open_dataset_from_options, predictor_options


@click.group()
def analyze() -> None:
    """Break errors down, and look inside models."""


@analyze.command("errors")
@predictor_options(multiple=True)
@click.option("--horizon", default="3s", show_default=True)
@click.option("--split", default="test", show_default=True)
@click.option("--samples", "num_samples", type=click.IntRange(min=1), default=20, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", type=click.Path(dir_okay=False), default=None, help="Also write a bar chart here (.png) and its numbers beside it (.json).")
@click.option("--json", "as_json", is_flag=True)
@dataset_options
@expected_errors
def errors(predictor_specs, checkpoint, model_path, option_values, horizon, split, num_samples, seed, out, as_json, **data_options) -> None:
    """Best-of-K ADE/FDE by manoeuvre, traffic and lead speed, and the best sample's error split
    into longitudinal and lateral parts along the true heading; every predictor in one table (feet)."""
    if out is not None:
        check_writable(out, "--out")
    dataset = open_dataset_from_options(**data_options)
    predictors = build_predictors(predictor_specs, checkpoint, model_path, option_values, dataset)
    batch = dataset.windows(split, horizon).batch
    breakdowns = {}
    for label, predictor in predictors.items():
        click.echo(f"followme: predicting {label} on {len(batch)} windows", err=True)
        samples = np.concatenate([predict_checked(predictor, b, num_samples, seed) for b in batch.batches(512)])
        breakdowns[label] = error_breakdown(samples, batch)
    numbers = {label: {g: {v: asdict(e) for v, e in values.items()} for g, values in b.items()} for label, b in breakdowns.items()}
    if as_json:
        echo_json({"dataset": dataset.name, "split": split, "horizon": horizon, "num_samples": num_samples, "seed": seed, "errors": numbers})
    else:
        rows = [[label, grouping, value, e.n_windows, e.ade, e.fde, e.longitudinal, e.lateral]
                for label, b in breakdowns.items() for grouping, values in b.items() for value, e in values.items()]
        click.echo(format_table(["predictor", "grouping", "group", "windows", "ADE", "FDE", "|long|", "|lat|"], rows))
    if out is not None:  # after the results are out, so a failed write loses none of them
        atomic_write_bytes(Path(out).with_suffix(".json"), json.dumps(numbers, indent=2).encode())
        plot_error_breakdown(breakdowns, Path(out))
        click.echo(f"followme: wrote {out} and {Path(out).with_suffix('.json')}", err=True)




@analyze.command("lead-plan")
@click.option("--horizon", default="8s", show_default=True)
@click.option("--split", "split_names_", default="train,val,test", show_default=True, help="Comma-separated splits, one row each.")
@click.option("--json", "as_json", is_flag=True)
@dataset_options
@expected_errors
def lead_plan(horizon, split_names_, as_json, **data_options) -> None:
    """Per-window check that the lead drives a plan: its future speed residual (against the mean speed of
    other recordings' leads of the same condition at the same place) regressed on the ego's gap to it."""
    dataset = open_dataset_from_options(**data_options)
    recordings = [r for split in dataset.splits for r in dataset.recordings(split)]
    results = {}
    for split in split_names_.split(","):
        windows = dataset.windows(split, horizon)
        results[split] = lead_reaction_check(windows.batch, recordings, dataset.plan_group, dataset.frame_rate, windows.protocol["obs_len"]).to_dict()
    if as_json:
        echo_json({"dataset": dataset.name, "horizon": horizon, "checks": results})
        return
    rows = [[split, r["windows"], r["slope_per_100ft"], r["correlation"], f"{r['correlation_95'][0]:.3f}..{r['correlation_95'][1]:.3f}",
             r["time_gap_correlation"], r["residual_std"], r["lead_speed_std"], r["mean_gap_ft"]] for split, r in results.items()]
    click.echo(format_table(["split", "windows", "slope ft/s per 100 ft", "corr", "corr 95%", "corr (time gap)", "resid std ft/s", "lead speed std", "mean gap ft"], rows))


@analyze.command("fusion")
@click.option("--checkpoint", type=click.Path(file_okay=False), required=True, help="Run folder of a trained model with a fusion block (stgcnn).")
@click.option("--split", default="test", show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--samples", "num_samples", type=click.IntRange(min=1), default=20, show_default=True, help="Samples K for the ablation's best-of-K.")
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="Figure (.png); its numbers go beside it (.json).")
@click.option("--json", "as_json", is_flag=True)
@dataset_options
@expected_errors
def fusion(checkpoint, split, seed, num_samples, out, as_json, **data_options) -> None:
    """The paper's behaviour analysis: how much the lead and the other vehicles contribute to the
    ego's embedding (weight histograms), the fusion's size against the ego's own embedding over
    the horizon, and best-of-K ADE/FDE with only some vehicles' contributions added (ablation)."""
    check_writable(out, "--out")
    run = read_run(checkpoint)
    predictor = create_predictor(run["predictor"], checkpoint)
    if not isinstance(predictor, AnalysablePredictor):
        raise OptionError(f"predictor {run['predictor']!r} has no fusion block to analyse")
    data_options["dataset_name"] = run["dataset"]
    dataset = open_dataset_from_options(**data_options)
    batch = dataset.windows(split, run["config"]["horizon"]).batch
    parts = [predictor.fusion_breakdown(b, seed) for b in batch.batches(256)]
    width = max(p["weights"].shape[1] for p in parts)
    breakdown = {key: np.concatenate([p[key] for p in parts]) for key in ("own", "fusion", "lead", "others")}
    breakdown["weights"] = np.concatenate([np.pad(p["weights"], ((0, 0), (0, width - p["weights"].shape[1])), constant_values=np.nan) for p in parts])
    click.echo("followme: fusion ablation (best-of-K with only some contributions added)", err=True)
    summary = {"checkpoint": str(checkpoint), "split": split, "horizon": run["config"]["horizon"], "n_windows": len(batch), "seed": seed,
               **fusion_summary(breakdown, dataset.frame_rate), "num_samples": num_samples,
               "ablation": fusion_ablation(predictor, batch, num_samples, seed)}
    if as_json:
        echo_json(summary)
    else:
        _print_fusion(summary)
    atomic_write_bytes(Path(out).with_suffix(".json"), json.dumps(summary, indent=2).encode())
    plot_fusion(summary, Path(out))
    click.echo(f"followme: wrote {out} and {Path(out).with_suffix('.json')}", err=True)


def _print_fusion(summary: dict) -> None:
    num_samples = summary["num_samples"]
    click.echo(f"{summary['n_windows']} windows; mean fusion weight: lead {summary['mean_weight']['lead']:.3f}, "
               f"others {summary['mean_weight']['others'] if summary['mean_weight']['others'] is None else round(summary['mean_weight']['others'], 3)}")
    click.echo(f"mean |fusion| / mean |own embedding| over the horizon: {summary['fusion_to_own_ratio']:.3f}")
    click.echo(format_table(["contributions added", f"ADE ({num_samples})", f"FDE ({num_samples})"],
                            [[name, scores["ade"], scores["fde"]] for name, scores in summary["ablation"].items()]))
