"""``followme plot``: predicted samples of one or more predictors on chosen windows."""

from __future__ import annotations

import click
import numpy as np

from followme_core.errors import OptionError
from followme_core.scoring.evaluation import predict_checked
from followme_core.paths import check_writable
from followme_core.scoring.plotting import plot_windows
from followme_core.scoring.displacement import best_of_k_ade

from .options import build_predictors, dataset_options, expected_errors, open_dataset_from_options, predictor_options

def select_windows(batch, window_ids: tuple[str, ...], random: int | None, worst: int | None, seed: int, first_ade) -> np.ndarray:
    """Row indices: named FILE:FRAME windows, N random ones, or the N with the largest ADE."""
    if sum(bool(x) for x in (window_ids, random, worst)) != 1:
        raise click.UsageError("choose the windows with exactly one of --window, --random, --worst")
    if window_ids:
        index = {(source, int(frame)): i for i, (source, frame) in enumerate(zip(batch.sources, batch.start_frames))}
        rows = []
        for window_id in window_ids:
            source, _, frame = window_id.rpartition(":")
            if not frame.isdigit() or (source, int(frame)) not in index:
                raise OptionError(f"--window {window_id}: no such window (FILE:FRAME, e.g. {batch.sources[0]}:{batch.start_frames[0]})")
            rows.append(index[source, int(frame)])
        return np.array(rows)
    if random:
        return np.sort(np.random.default_rng(seed).choice(len(batch), size=min(random, len(batch)), replace=False))
    return np.argsort(-first_ade())[:worst]

@click.command()
@predictor_options(multiple=True)
@click.option("--horizon", default="3s", show_default=True, help="Prediction horizon.")
@click.option("--split", default="test", show_default=True)
@click.option("--window", "window_ids", multiple=True, help="A window as FILE:FRAME (its first observed frame); repeatable.")
@click.option("--random", type=click.IntRange(min=1), default=None, help="N random windows (seeded by --seed).")
@click.option("--worst", type=click.IntRange(min=1), default=None, help="The N windows where the first predictor's ADE is largest.")
@click.option("--samples", "num_samples", type=click.IntRange(min=1), default=20, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="Figure file (.png, .pdf, .svg).")
@dataset_options
@expected_errors
def plot(predictor_specs, checkpoint, model_path, option_values, horizon, split, window_ids, random, worst, num_samples, seed, out, **data_options) -> None:
    """Plot observed vehicles, the true future and K samples per predictor, side by side (feet)."""
    check_writable(out, "--out")
    dataset = open_dataset_from_options(**data_options)
    predictors = build_predictors(predictor_specs, checkpoint, model_path, option_values, dataset)
    batch = dataset.windows(split, horizon).batch
    first = next(iter(predictors.values()))

    def first_ade():
        samples = np.concatenate([predict_checked(first, b, num_samples, seed) for b in batch.batches(512)])
        return best_of_k_ade(samples, batch.future)

    chosen = batch[select_windows(batch, window_ids, random, worst, seed, first_ade)]
    predictions = {label: predict_checked(p, chosen, num_samples, seed) for label, p in predictors.items()}
    scores = {label: best_of_k_ade(s, chosen.future) for label, s in predictions.items()}
    plot_windows(chosen, predictions, out, scores)
    click.echo(f"followme: wrote {out}", err=True)
    for source, frame in zip(chosen.sources, chosen.start_frames):
        click.echo(f"{source}:{frame}")
