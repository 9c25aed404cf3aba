"""The ``followme`` command line: thin click commands over the core API.

Progress goes to stderr, results to stdout; ``--json`` prints one JSON object for machines.
Commands live one module per topic in this package; plugins add theirs via ``register_commands``.
"""

from __future__ import annotations

import click

from followme_core import __version__


class FollowMeGroup(click.Group):
    """The built-in commands plus those the current plugin manager's plugins add.

    Plugin commands are looked up when the CLI runs, not at import, so importing the CLI loads no
    plugin and tests can swap the plugin manager.
    """

    def _plugin_commands(self) -> dict[str, click.Command]:
        from followme_core import api

        group = click.Group()
        api.register_plugin_commands(group)
        return {name: command for name, command in group.commands.items() if name not in self.commands}

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted([*super().list_commands(ctx), *self._plugin_commands()])

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        return super().get_command(ctx, cmd_name) or self._plugin_commands().get(cmd_name)


@click.group(cls=FollowMeGroup)
@click.version_option(__version__, prog_name="followme")
def cli() -> None:
    """followme: predict where a driver goes while following a lead vehicle."""


def _add_builtin_commands() -> None:
    from . import analyze, calibrate, data, evaluate, export, imports, plan, plot, plugins, predict, realism, score, simulate, train, whatif

    commands = (
        plugins.plugins,
        data.data,
        evaluate.eval_command,
        train.train,
        calibrate.calibrate_command,
        score.score,
        export.export,
        predict.predict,
        plot.plot,
        analyze.analyze,
        imports.import_command,
        whatif.whatif,
        simulate.simulate,
        plan.plan,
        realism.realism,
    )
    for command in commands:
        cli.add_command(command)


_add_builtin_commands()
