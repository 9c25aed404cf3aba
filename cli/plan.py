"""``followme plan``: write the lead's recorded plan of a recording's window, or an edit of it, as a plan file."""

from __future__ import annotations

from pathlib import Path

import click

from followme_core import api

from .options import expected_errors, horizon_option


@click.command("plan")
@click.option(
    "--recording", "recording_path", required=True, type=click.Path(dir_okay=False, path_type=Path), help="A recording ([T, N, 5] .npy)."
)
@click.option("--frame", "start_frame", required=True, type=click.IntRange(min=0), help="First observed frame of the window.")
@horizon_option()
@click.option("--shift-lateral", "shift_lateral", type=float, default=None, help="Move the plan FT feet along its normal, left positive.")
@click.option("--speed-scale", "speed_scale", type=float, default=None, help="Play the plan X times as fast after frame 0.")
@click.option("--turn-radius-scale", "turn_radius_scale", type=float, default=None, help="Scale each completed turn's radius by X.")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False, path_type=Path), help="The plan file to write (.json).")
@expected_errors
def plan(recording_path, start_frame, horizon, shift_lateral, speed_scale, turn_radius_scale, out) -> None:
    """Write the lead's recorded plan of one window of a recording (optionally edited) as a plan file.

    The file is what `followme whatif --plan` and `followme predict --lead-plan` read (space-time
    form, feet, 10 Hz); the edits are whatif's (followme_core.plan_edits).
    """
    api.check_writable(out, "--out")
    edits = {"shift_lateral": shift_lateral, "speed_scale": speed_scale, "turn_radius_scale": turn_radius_scale}
    pred_len = int(round(float(horizon.removesuffix("s")) * 10.0))
    lead_plan = api.recorded_plan(recording_path, start_frame, pred_len, {k: v for k, v in edits.items() if v is not None})
    api.write_plan(lead_plan, out)
    click.echo(f"followme: wrote the plan of frames {start_frame}.. of {recording_path.name} to {out}", err=True)
