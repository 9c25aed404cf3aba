"""Every hook a followme plugin can implement.

Each ``register_*`` hook receives a ``register`` callback with the signature
``register(name, factory, *, aliases=(), description="")``: ``factory`` is a class or a
callable returning an instance, so a plugin module stays cheap to import (no torch until a
factory runs). Implement hooks with ``followme_core.hookimpl``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    import click

    from followme_core.plugin_system.manager import Register

hookspec = pluggy.HookspecMarker("followme")
hookimpl = pluggy.HookimplMarker("followme")


@hookspec
def register_predictors(register: Register) -> None:
    """Register Predictor factories: ``register("kalman", KalmanPredictor)``."""


@hookspec
def register_samplers(register: Register) -> None:
    """Register Sampler factories: ``register("linear-gaussian", LinearGaussianSampler)``."""


@hookspec
def register_trainers(register: Register) -> None:
    """Register Trainer factories: ``register("imle", make_imle_trainer)``."""


@hookspec
def register_metrics(register: Register) -> None:
    """Register Metric factories: ``register("ade", BestOfKADE)``."""


@hookspec
def register_datasets(register: Register) -> None:
    """Register Dataset factories called with ``data_dir=`` and options: ``register("followme", FollowMeDataset)``."""


@hookspec
def register_commands(cli: click.Group) -> None:
    """Add click commands to the ``followme`` command group: ``@cli.command() def mine(): ...``."""
