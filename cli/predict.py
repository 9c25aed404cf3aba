"""``followme predict``: K sampled futures of one scene from an exported model (no torch)."""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from followme_core.errors import DataError
from followme_core.data.numpy_files import read_npy
from followme_core.paths import check_writable
from followme_core.runtime import OnnxPredictor, scene_from_positions
from followme_core.scene import Batch, Scene

from .options import echo_json, expected_errors


def read_scene(path: Path) -> Scene:
    """A scene from ``.npy`` (the data set's ``[T_obs, N, 5]`` layout) or ``.json``
    (``{"positions": [T_obs][N][2] feet, "classes": [N]}`` or ``{"scene": [T_obs][N][5]}``)."""
    if path.suffix == ".npy":
        return Scene.from_array(read_npy(path, DataError))
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (ValueError, OSError) as exc:
        raise DataError(f"{path}: cannot read a scene as JSON ({exc})") from None
    if not isinstance(data, dict) or not ({"positions", "classes"} <= data.keys() or "scene" in data):
        raise DataError(f'{path}: expected {{"positions": [T][N][2], "classes": [N]}} or {{"scene": [T][N][5]}}')
    return Scene.from_array(np.asarray(data["scene"], float)) if "scene" in data else scene_from_positions(data["positions"], data["classes"])


@click.command()
@click.option("--model", "model_path", type=click.Path(dir_okay=False), required=True, help="An exported .onnx model (its card beside it).")
@click.option("--input", "input_path", type=click.Path(dir_okay=False, path_type=Path), required=True, help="scene.npy or scene.json.")
@click.option("--horizon", default=None, help="Refuse the model unless it predicts this horizon (e.g. 3s).")
@click.option("--samples", "num_samples", type=click.IntRange(min=1), default=20, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True, help="onnxruntime intra-op threads.")
@click.option("--json", "as_json", is_flag=True, help="Print the samples as JSON.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None, help="Also draw the scene and samples here (.png).")
@expected_errors
def predict(model_path, input_path, horizon, num_samples, seed, threads, as_json, plot_path) -> None:
    """Predict K futures of the ego (row 0) of one observed scene; positions in feet."""
    if plot_path is not None:
        check_writable(plot_path, "--plot")
    predictor = OnnxPredictor(model_path, threads)
    if horizon is not None and horizon != predictor.horizon:
        raise click.ClickException(f"{model_path} predicts {predictor.horizon}, not {horizon}")
    scene = read_scene(input_path)
    samples = predictor.predict_scene(scene, num_samples, seed)  # [K, T_pred, 2]
    if plot_path is not None:
        from followme_core.scoring.plotting import plot_windows

        plot_windows(Batch.from_scenes([scene], pred_len=predictor.pred_len), {predictor.card["predictor"]: samples[None]}, Path(plot_path))
        click.echo(f"followme: wrote {plot_path}", err=True)
    if as_json:
        echo_json({"model": str(model_path), "horizon": predictor.horizon, "units": "ft", "seed": seed, "samples": samples.round(4).tolist()})
        return
    click.echo(f"{num_samples} samples of {predictor.pred_len} frames ({predictor.horizon}); last predicted position, ft:")
    for k, sample in enumerate(samples):
        click.echo(f"  {k:3d}  x {sample[-1, 0]:10.2f}  y {sample[-1, 1]:10.2f}")
