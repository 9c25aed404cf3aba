"""``followme plugins``: what is installed, from which distribution, and what failed to load."""

from __future__ import annotations

import click

from followme_core import api

from .options import echo_json, format_table, json_option


@click.command()
@json_option
def plugins(as_json: bool) -> None:
    """List every predictor, sampler, trainer, metric and data set, and every plugin."""
    report = api.plugin_report()
    if as_json:
        echo_json(report)
        return
    for kind, entries in report["kinds"].items():
        click.echo(f"{kind}s:")
        rows = [
            [e["name"] + (f" ({', '.join(e['aliases'])})" if e["aliases"] else ""), f"{e['distribution']} {e['version']}", e["description"]]
            for e in entries
        ]
        click.echo(format_table(["name", "from", "description"], rows) if rows else "  (none)")
        click.echo()
    click.echo("plugins:")
    click.echo(
        format_table(
            ["plugin", "from", "hooks"],
            [[p["name"], f"{p['distribution']} {p['version']}", ", ".join(p["hooks"])] for p in report["plugins"]],
        )
    )
    if report["failed"]:
        click.echo("\nfailed to load:")
        for failure in report["failed"]:
            click.echo(f"  {failure['plugin']} ({failure['distribution']} {failure['version']}): {failure['error']}")
