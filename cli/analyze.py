"""``followme analyze``: the paper's analyses of errors and of the fusion block (``followme_core.api.analyze_*``)."""

from __future__ import annotations

from pathlib import Path

import click

from followme_core import api

from .options import (
    checkpoint_option,
    dataset_options,
    echo_json,
    expected_errors,
    format_table,
    horizon_option,
    json_option,
    open_data,
    prediction_options,
    samples_option,
    seed_option,
    split_names,
    split_option,
)


@click.group()
def analyze() -> None:
    """Break errors down, and look inside models."""


@analyze.command("errors")
@prediction_options(multiple=True)
@click.option(
    "--out", type=click.Path(dir_okay=False), default=None, help="Also write a bar chart here (.png) and its numbers beside it (.json)."
)
@json_option
@dataset_options
@expected_errors
def errors(chosen, horizon, split, num_samples, seed, out, as_json, data) -> None:
    """Best-of-K ADE/FDE by manoeuvre, traffic and lead speed, and the best sample's error split
    into longitudinal and lateral parts along the true heading; every predictor in one table (feet)."""
    if out is not None:
        api.check_writable(out, "--out")
    dataset = open_data(data)
    predictors = chosen.build(dataset)
    report = api.analyze_errors(
        predictors,
        dataset,
        split,
        horizon,
        num_samples,
        seed,
        progress=lambda label, n: click.echo(f"followme: predicting {label} on {n} windows", err=True),
    )
    if as_json:
        echo_json(report)
    else:
        rows = [
            [label, grouping, value, e["n_windows"], e["ade"], e["fde"], e["longitudinal"], e["lateral"]]
            for label, b in report["errors"].items()
            for grouping, values in b.items()
            for value, e in values.items()
        ]
        click.echo(format_table(["predictor", "grouping", "group", "windows", "ADE", "FDE", "|long|", "|lat|"], rows))
    if out is not None:  # after the results are out, so a failed write loses none of them
        api.write_error_analysis(report, out)
        click.echo(f"followme: wrote {out} and {Path(out).with_suffix('.json')}", err=True)


@analyze.command("lead-plan")
@horizon_option("8s")
@click.option("--split", "split_names_", default="train,val,test", show_default=True, help="Comma-separated splits, one row each.")
@json_option
@dataset_options
@expected_errors
def lead_plan(horizon, split_names_, as_json, data) -> None:
    """Per-window check that the lead drives a plan: its future speed residual (against the mean speed of
    other recordings' leads of the same condition at the same place) regressed on the ego's gap to it."""
    report = api.lead_plan_check(open_data(data), horizon, split_names(split_names_))
    if as_json:
        echo_json(report)
        return
    rows = [
        [
            split,
            r["windows"],
            r["slope_per_100ft"],
            r["correlation"],
            f"{r['correlation_95'][0]:.3f}..{r['correlation_95'][1]:.3f}",
            r["time_gap_correlation"],
            r["residual_std"],
            r["lead_speed_std"],
            r["mean_gap_ft"],
        ]
        for split, r in report["checks"].items()
    ]
    click.echo(
        format_table(
            [
                "split",
                "windows",
                "slope ft/s per 100 ft",
                "corr",
                "corr 95%",
                "corr (time gap)",
                "resid std ft/s",
                "lead speed std",
                "mean gap ft",
            ],
            rows,
        )
    )


@analyze.command("fusion")
@checkpoint_option(required=True, help="Run folder of a trained model with a fusion block (stgcnn).")
@split_option
@seed_option
@samples_option
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="Figure (.png); its numbers go beside it (.json).")
@json_option
@dataset_options
@expected_errors
def fusion(checkpoint, split, seed, num_samples, out, as_json, data) -> None:
    """The paper's behaviour analysis: how much the lead and the other vehicles contribute to the
    ego's embedding (weight histograms), the fusion's size against the ego's own embedding over
    the horizon, and best-of-K ADE/FDE with only some vehicles' contributions added (ablation)."""
    api.check_writable(out, "--out")
    options = {key: value for key, value in data.items() if key != "name"}  # the run's own data set
    click.echo("followme: fusion ablation (best-of-K with only some contributions added)", err=True)
    summary = api.analyze_fusion(checkpoint, split, num_samples, seed, **options)
    if as_json:
        echo_json(summary)
    else:
        others = summary["mean_weight"]["others"]
        click.echo(
            f"{summary['n_windows']} windows; mean fusion weight: lead {summary['mean_weight']['lead']:.3f}, "
            f"others {others if others is None else round(others, 3)}"
        )
        click.echo(f"mean |fusion| / mean |own embedding| over the horizon: {summary['fusion_to_own_ratio']:.3f}")
        click.echo(
            format_table(
                ["contributions added", f"ADE ({num_samples})", f"FDE ({num_samples})"],
                [[name, scores["ade"], scores["fde"]] for name, scores in summary["ablation"].items()],
            )
        )
    api.write_fusion_analysis(summary, out)
    click.echo(f"followme: wrote {out} and {Path(out).with_suffix('.json')}", err=True)
