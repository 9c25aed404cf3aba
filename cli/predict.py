"""``followme predict``: K sampled futures of one scene from an exported model (no torch; ``followme_core.api.load_model``)."""

from __future__ import annotations


import click

from followme_core import api

from .options import echo_json, expected_errors, file_option, horizon_option, json_option, model_option, model_sampling_options


@click.command()
@model_option(required=True, help="An exported .onnx model (its card beside it).")
@file_option("--input", "input_path", required=True, help="scene.npy or scene.json.")
@horizon_option(None, "Refuse the model unless it predicts this horizon (e.g. 3s).")
@model_sampling_options
@file_option("--lead-plan", "plan_path", help="The lead's plan (plan.json, space-time form), for models that read it.")
@json_option
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None, help="Also draw the scene and samples here (.png).")
@expected_errors
def predict(model_path, input_path, horizon, num_samples, seed, threads, plan_path, as_json, plot_path) -> None:
    """Predict K futures of the ego (row 0) of one observed scene; positions in feet."""
    if plot_path is not None:
        api.check_writable(plot_path, "--plot")
    predictor = api.load_model(model_path, threads)
    if horizon is not None and horizon != predictor.horizon:
        raise click.ClickException(f"{model_path} predicts {predictor.horizon}, not {horizon}")
    if plan_path is not None and predictor.plan_form is None:
        raise click.ClickException(f"{model_path} does not read the lead's plan; leave out --lead-plan")
    if plan_path is None and predictor.plan_form is not None:
        raise click.ClickException(f"{model_path} reads the lead's plan: pass --lead-plan plan.json")
    scene = api.read_scene(input_path)
    scene, dropped, radius = api.model_scene(scene, predictor)
    if dropped:
        click.echo(
            f"followme: left out {dropped} of the scene's vehicles farther than {radius:g} ft from the ego (the data set's window filter)",
            err=True,
        )
    plan = None if plan_path is None else api.read_space_time_plan(plan_path, predictor.pred_len, predictor.frame_rate)
    samples = predictor.predict_scene(scene, num_samples, seed, lead_plan=plan)  # [K, T_pred, 2]
    if plot_path is not None:
        api.plot_scene(scene, {predictor.card["predictor"]: samples}, plot_path)
        click.echo(f"followme: wrote {plot_path}", err=True)
    if as_json:
        echo_json(
            # [K, T, 2] feet to the thousandth (0.3 mm), one sample a line
            {"model": str(model_path), "horizon": predictor.horizon, "units": "ft", "seed": seed, "samples": samples.round(3).tolist()},
            one_line=("samples",),
        )
        return
    click.echo(f"{num_samples} samples of {predictor.pred_len} frames ({predictor.horizon}); last predicted position, ft:")
    for k, sample in enumerate(samples):
        click.echo(f"  {k:3d}  x {sample[-1, 0]:10.2f}  y {sample[-1, 1]:10.2f}")
