"""``followme plugins``: what is installed, from which distribution, and what failed to load."""

from __future__ import annotations

import click

from followme_core.api import predictor_option_names
from followme_core.plugin_system.manager import KINDS, get_plugin_manager

from .options import echo_json, format_table


@click.command()
@click.option("--json", "as_json", is_flag=True, help="One JSON object instead of tables.")
def plugins(as_json: bool) -> None:
    """List every predictor, sampler, trainer, metric and data set, and every plugin."""
    manager = get_plugin_manager()
    report = {
        "kinds": {kind: [_describe(kind, e) for e in manager.entries(kind)] for kind in KINDS},
        "plugins": [
            {"name": name, "distribution": dist, "version": version, "builtin": builtin, "hooks": manager.plugin_hooks(name)}
            for name, (dist, version, builtin) in manager.plugin_origins().items()
        ],
        "failed": [f.__dict__ for f in manager.failures],
        "warnings": list(manager.warnings),
    }
    if as_json:
        echo_json(report)
        return
    for kind, entries in report["kinds"].items():
        click.echo(f"{kind}s:")
        rows = [[e["name"] + (f" ({', '.join(e['aliases'])})" if e["aliases"] else ""), f"{e['distribution']} {e['version']}", e["description"]] for e in entries]
        click.echo(format_table(["name", "from", "description"], rows) if rows else "  (none)")
        click.echo()
    click.echo("plugins:")
    click.echo(format_table(["plugin", "from", "hooks"], [[p["name"], f"{p['distribution']} {p['version']}", ", ".join(p["hooks"])] for p in report["plugins"]]))
    if report["failed"]:
        click.echo("\nfailed to load:")
        for failure in report["failed"]:
            click.echo(f"  {failure['plugin']} ({failure['distribution']} {failure['version']}): {failure['error']}")


def _describe(kind: str, entry) -> dict:
    """The entry's facts; a predictor's also list the options ``--predictor-option`` accepts (null: any)."""
    described = entry.to_dict()
    if kind == "predictor":
        described["options"] = predictor_option_names(entry.name)
    return described
