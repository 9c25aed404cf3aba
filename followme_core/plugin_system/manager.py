"""The plugin manager: built-ins from one explicit list, third parties from entry points.

Third-party packages declare, in their pyproject.toml::

    [project.entry-points.followme]
    myplugin = "my_package.followme_plugin"

Environment:
    FOLLOWME_LOAD_PLUGINS: comma-separated allow-list of entry-point names; set but empty loads none.
    FOLLOWME_DISABLE_PLUGINS: comma-separated plugin names (entry-point or built-in module) to skip.
    FOLLOWME_STRICT_PLUGINS=1: a plugin that fails to load raises instead of being reported.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import pluggy

from followme_core import __version__
from followme_core.plugin_system import hookspecs
from followme_core.errors import PluginError

ENTRY_POINT_GROUP = "followme"
#: The distribution the built-in plugins come with (the name on the package index).
BUILTIN_DISTRIBUTION = "followme-drive"

BUILTIN_PLUGINS: tuple[str, ...] = (
    "followme_plugins.predictors.constant_velocity",
    "followme_plugins.predictors.kalman",
    "followme_plugins.predictors.onnx",
    "followme_plugins.predictors.social_stgcnn",
    "followme_plugins.predictors.stgcnn",
    "followme_plugins.predictors.stgcnn_plan",
    "followme_plugins.predictors.route_follow",
    "followme_plugins.predictors.idm",
    "followme_plugins.predictors.simulator",
    "followme_plugins.samplers.linear_gaussian",
    "followme_plugins.samplers.bivariate_gaussian",
    "followme_plugins.trainers.kalman_noise",
    "followme_plugins.trainers.nll",
    "followme_plugins.trainers.imle",
    "followme_plugins.trainers.idm_fit",
    "followme_plugins.trainers.simulator_fit",
    "followme_plugins.metrics.ade_fde",
    "followme_plugins.metrics.amd_amv",
    "followme_plugins.metrics.kde_nll",
    "followme_plugins.metrics.along_track",
    "followme_plugins.metrics.cross_track",
    "followme_plugins.metrics.lateral_deviation",
    "followme_plugins.metrics.time_gap",
    "followme_plugins.metrics.within_car_length",
    "followme_plugins.metrics.miss_rate",
    "followme_plugins.metrics.kinematics",
    "followme_plugins.datasets.followme",
    "followme_plugins.datasets.synthetic",
    "followme_plugins.datasets.synthetic_plans",
    "followme_plugins.datasets.tracks",
    "followme_plugins.datasets.eth_ucy",
)

#: Plugin kind -> the hook that registers it.
KINDS: dict[str, str] = {
    "predictor": "register_predictors",
    "sampler": "register_samplers",
    "trainer": "register_trainers",
    "metric": "register_metrics",
    "dataset": "register_datasets",
}


class Register(Protocol):
    """The callback each ``register_*`` hook receives."""

    def __call__(self, name: str, factory: Callable[..., Any], *, aliases: Sequence[str] = (), description: str = "") -> None: ...


@dataclass(frozen=True)
class Entry:
    """One registered predictor, sampler, trainer, metric or data set."""

    kind: str
    name: str
    factory: Callable[..., Any]
    plugin: str
    distribution: str
    version: str
    aliases: tuple[str, ...] = ()
    description: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "aliases": list(self.aliases),
            "description": self.description,
            "plugin": self.plugin,
            "distribution": self.distribution,
            "version": self.version,
        }


@dataclass(frozen=True)
class PluginFailure:
    """A plugin that could not be loaded or whose hook raised."""

    plugin: str
    distribution: str
    version: str
    error: str

    def message(self) -> str:
        return f"followme: plugin {self.plugin!r} ({self.distribution} {self.version}) failed to load: {self.error}"


@dataclass(frozen=True)
class _Origin:
    distribution: str
    version: str
    builtin: bool


@dataclass
class FollowMePlugins:
    """Registers plugins and answers which predictors, metrics, ... exist.

    Args:
        load_entrypoints: load third-party plugins from the ``followme`` entry-point group.
        builtins: module names of the built-in plugins.
        strict: re-raise plugin failures; defaults to ``FOLLOWME_STRICT_PLUGINS``.
    """

    load_entrypoints: bool = True
    builtins: Sequence[str] = BUILTIN_PLUGINS
    strict: bool | None = None
    failures: list[PluginFailure] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.strict is None:
            self.strict = os.environ.get("FOLLOWME_STRICT_PLUGINS", "") not in ("", "0")
        self.pm = pluggy.PluginManager("followme")
        self.pm.add_hookspecs(hookspecs)
        self._origins: dict[str, _Origin] = {}
        self._builtin_error: BaseException | None = None
        self._entries: dict[str, dict[str, Entry]] | None = None
        disabled = _env_list("FOLLOWME_DISABLE_PLUGINS") or []
        for module_name in self.builtins:
            if module_name not in disabled:
                self._register(importlib.import_module(module_name), module_name, _Origin(BUILTIN_DISTRIBUTION, __version__, True))
        self.pm.check_pending()
        if self.load_entrypoints:
            self._load_entrypoints(disabled)

    def _register(self, plugin: object, name: str, origin: _Origin) -> None:
        self.pm.register(plugin, name=name)
        self._origins[name] = origin
        for caller in self.pm.get_hookcallers(plugin) or []:
            for impl in caller.get_hookimpls():
                if impl.plugin is plugin:
                    self._guard(impl, origin)
        self._entries = None

    def register(self, plugin: object, name: str, distribution: str = "(in-process)", version: str = "") -> None:
        """Register an already imported plugin object (a module or class with hook implementations)."""
        try:
            self._register(plugin, name, _Origin(distribution, version, False))
            self.pm.check_pending()
        except Exception as exc:
            if self.pm.is_registered(plugin):
                self.pm.unregister(plugin)
            self._fail(name, distribution, version, exc)

    def _load_entrypoints(self, disabled: Sequence[str]) -> None:
        allowed = _env_list("FOLLOWME_LOAD_PLUGINS")
        for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            if (allowed is not None and ep.name not in allowed) or ep.name in disabled:
                continue
            dist = getattr(ep, "dist", None)
            dist_name, dist_version = (dist.name, dist.version) if dist is not None else ("unknown", "")
            if self.pm.has_plugin(ep.name):
                self.warnings.append(f"followme: plugin name {ep.name!r} from {dist_name} is already taken; skipped")
                continue
            try:
                plugin = ep.load()
            except Exception as exc:
                self._fail(ep.name, dist_name, dist_version, exc)
                continue
            self.register(plugin, ep.name, dist_name, dist_version)

    def _fail(self, plugin: str, distribution: str, version: str, exc: BaseException, hook: str | None = None) -> None:
        """Record (or, when strict, raise) a plugin's failure; ``hook`` names the hook that raised, if one did."""
        if self.strict:
            raise exc
        failure = PluginFailure(plugin, distribution, version, f"{hook + ': ' if hook else ''}{type(exc).__name__}: {exc}")
        self.failures.append(failure)
        print(failure.message(), file=sys.stderr)

    def _guard(self, impl: pluggy.HookImpl, origin: _Origin) -> None:
        """Make ``impl`` isolate its plugin: pluggy stops a hook call at the first raising
        implementation, so each one is wrapped to report its own failure and let the rest run. It
        also hands the implementation a ``register`` callback bound to its plugin's name."""
        function, plugin_name = impl.function, impl.plugin_name
        register_at = impl.argnames.index("register") if "register" in impl.argnames else None

        def guarded(*args: Any) -> Any:
            if register_at is not None:
                args = (*args[:register_at], args[register_at].bound_to(plugin_name), *args[register_at + 1 :])
            if impl.wrapper or impl.hookwrapper:
                return function(*args)
            try:
                return function(*args)
            except Exception as exc:
                if origin.builtin:
                    self._builtin_error = exc
                    raise
                self._fail(plugin_name, origin.distribution, origin.version, exc, function.__name__)
                return None

        impl.function = guarded

    def call_each(self, hook_name: str, **kwargs: Any) -> list[Any]:
        """Call ``hook_name`` through pluggy (wrappers, ``tryfirst`` and ``trylast`` apply); a
        plugin whose implementation raises is reported and the others still run. A third-party
        wrapper that raises is reported, unregistered, and the call made again without it."""
        hook = getattr(self.pm.hook, hook_name)
        while True:
            self._builtin_error = None
            try:
                return hook(**kwargs)
            except Exception as exc:
                wrappers = [i for i in hook.get_hookimpls() if (i.wrapper or i.hookwrapper) and not self._origins[i.plugin_name].builtin]
                if exc is self._builtin_error or not wrappers:
                    raise
                for impl in wrappers:
                    origin = self._origins[impl.plugin_name]
                    self.pm.unregister(name=impl.plugin_name)
                    self._fail(impl.plugin_name, origin.distribution, origin.version, exc, hook_name)
                if "register" in kwargs:
                    kwargs["register"].clear()

    def _collect(self) -> dict[str, dict[str, Entry]]:
        if self._entries is None:
            self._entries = {}
            for kind, hook_name in KINDS.items():
                claims = _Claims(kind, self)
                self.call_each(hook_name, register=claims)
                self._entries[kind] = claims.table
        return self._entries

    def entries(self, kind: str) -> list[Entry]:
        """Every distinct entry of ``kind`` that holds its name, aliases folded, sorted by name (one a built-in
        took is left out: ``get`` reaches it as ``DIST:NAME``)."""
        table = self._collect()[_check_kind(kind)]
        unique = {id(e): e for e in table.values() if table.get(e.name) is e}
        return sorted(unique.values(), key=lambda e: e.name)

    def names(self, kind: str) -> list[str]:
        return [e.name for e in self.entries(kind)]

    def get(self, kind: str, name: str) -> Entry:
        """The entry called ``name`` (or an alias, or ``DIST:NAME``: distribution DIST's entry of that name,
        also where another plugin took the name); PluginError lists the available ones."""
        table = self._collect()[_check_kind(kind)]
        if name not in table:
            available = ", ".join(self.names(kind)) or "none"
            raise PluginError(f"unknown {kind} {name!r}; available: {available}")
        return table[name]

    def create(self, kind: str, name: str, **kwargs: Any) -> Any:
        """Instantiate the named entry's factory with ``kwargs``."""
        return self.get(kind, name).factory(**kwargs)

    def plugin_origins(self) -> dict[str, tuple[str, str, bool]]:
        """Plugin name -> (distribution, version, built-in)."""
        return {name: (o.distribution, o.version, o.builtin) for name, o in self._origins.items() if self.pm.has_plugin(name)}

    def plugin_hooks(self, plugin_name: str) -> list[str]:
        """Names of the hooks ``plugin_name`` implements."""
        callers = self.pm.get_hookcallers(self.pm.get_plugin(plugin_name)) or []
        return sorted(c.name for c in callers)


class _Claims:
    """What one ``register_*`` call collects: name (or alias) -> entry. Pluggy calls the latest
    registered plugin first, so a clash is settled by registration order: the earlier plugin (a
    built-in before any third party) keeps the name."""

    def __init__(self, kind: str, manager: FollowMePlugins) -> None:
        self.kind, self.manager = kind, manager
        self.table: dict[str, Entry] = {}

    def clear(self) -> None:
        self.table.clear()

    def bound_to(self, plugin: str) -> Register:
        origin = self.manager._origins[plugin]

        def register(name: str, factory: Callable[..., Any], *, aliases: Sequence[str] = (), description: str = "") -> None:
            entry = Entry(self.kind, name, factory, plugin, origin.distribution, origin.version, tuple(aliases), description)
            for key in (name, *aliases):
                # DIST:NAME always reaches this distribution's entry, also where another plugin holds NAME.
                self.table.setdefault(f"{origin.distribution}:{key}", entry)
                held = self.table.get(key)
                if held is not None and held.plugin != plugin:
                    order = list(self.manager._origins)
                    first, second = sorted((held, entry), key=lambda e: order.index(e.plugin))
                    self.manager.warnings.append(
                        f"followme: {self.kind} {key!r} is claimed by {first.plugin!r} ({first.distribution}) and "
                        f"{second.plugin!r} ({second.distribution}); keeping {first.plugin!r} "
                        f"(the other is {(second.distribution + ':' + key)!r})"
                    )
                    print(self.manager.warnings[-1], file=sys.stderr)
                    if first is held:
                        continue
                self.table[key] = entry

        return register


def _check_kind(kind: str) -> str:
    if kind not in KINDS:
        raise PluginError(f"unknown plugin kind {kind!r}; available: {', '.join(KINDS)}")
    return kind


def _env_list(variable: str) -> list[str] | None:
    value = os.environ.get(variable)
    if value is None:
        return None
    return [part.strip() for part in value.split(",") if part.strip()]


_manager: FollowMePlugins | None = None


def get_plugin_manager() -> FollowMePlugins:
    """The process-wide manager, built on first use."""
    global _manager
    if _manager is None:
        _manager = FollowMePlugins()
    return _manager


def set_plugin_manager(manager: FollowMePlugins | None) -> None:
    """Replace the process-wide manager (tests use this); None rebuilds it on next use."""
    global _manager
    _manager = manager
