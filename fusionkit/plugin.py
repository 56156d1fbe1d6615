"""The plugin manager and the registry of what plugins provide.

Built-in plugins are published in fusionkit's own ``fusionkit`` entry-point group, exactly like
third-party ones, and loaded through the same path.  Nothing is loaded at import time.

Environment switches:

* ``FUSIONKIT_DISABLE_PLUGIN_AUTOLOAD=1``: load only fusionkit's built-in plugins, no third-party
  entry points (plugins may still be passed explicitly).
* ``FUSIONKIT_BLOCK_PLUGINS=name1,name2``: never load the entry points with these names.
"""

from __future__ import annotations

import difflib
import importlib
import logging
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from types import ModuleType
from typing import Any

import pluggy

from fusionkit import hookspecs
from fusionkit.core.node import NODE_KINDS
from fusionkit.core.types import STREAM_TYPES, Record
from fusionkit.errors import PluginError

__all__ = [
    "BUILTIN_PLUGINS",
    "ENV_BLOCK",
    "ENV_DISABLE_AUTOLOAD",
    "PluginInfo",
    "Registry",
    "make_plugin_manager",
    "make_registry",
]

log = logging.getLogger(__name__)

ENV_DISABLE_AUTOLOAD = "FUSIONKIT_DISABLE_PLUGIN_AUTOLOAD"
ENV_BLOCK = "FUSIONKIT_BLOCK_PLUGINS"

#: Entry-point name -> module of every built-in plugin.  ``pyproject.toml`` publishes the same list
#: (a test checks they agree); this copy is used only when fusionkit runs from a source tree that
#: was never installed.
BUILTIN_PLUGINS: Mapping[str, str] = {
    "synthetic": "fusionkit.plugins.synthetic",
    "imu_deadreckoning": "fusionkit.plugins.imu_deadreckoning",
    "carmen": "fusionkit.plugins.carmen",
    "hector_lidar": "fusionkit.plugins.hector_lidar",
    "euroc": "fusionkit.plugins.euroc",
    "rosbag": "fusionkit.plugins.rosbag",
    "kitti": "fusionkit.plugins.kitti",
    "csv_imu": "fusionkit.plugins.csv_imu",
    "fusion": "fusionkit.plugins.fusion",
    "octomap_export": "fusionkit.plugins.octomap_export",
    "hud_overlay": "fusionkit.plugins.hud_overlay",
    "pedometer": "fusionkit.plugins.pedometer",
    "gps": "fusionkit.plugins.gps",
    "orb_tracker": "fusionkit.plugins.orb_tracker",
}

_DIST = "fusionkit"


@dataclass(frozen=True)
class PluginInfo:
    """Where one registered class comes from."""

    name: str
    kind: str
    cls: Any
    plugin: str
    distribution: str
    version: str
    builtin: bool

    @property
    def origin(self) -> str:
        return "built-in" if self.builtin else f"{self.distribution} {self.version}"


def _blocked_from_env() -> set[str]:
    raw = os.environ.get(ENV_BLOCK, "")
    return {name.strip() for name in raw.split(",") if name.strip()}


def _autoload_from_env() -> bool:
    return os.environ.get(ENV_DISABLE_AUTOLOAD, "").strip().lower() not in {"1", "true", "yes", "on"}


def _entry_points() -> list[metadata.EntryPoint]:
    return sorted(metadata.entry_points(group=hookspecs.PROJECT_NAME), key=lambda ep: ep.name)


def make_plugin_manager(
    *,
    autoload: bool | None = None,
    blocked: Iterable[str] | None = None,
    plugins: Iterable[tuple[str, Any]] = (),
) -> pluggy.PluginManager:
    """A plugin manager with fusionkit's hooks, the built-ins and (unless disabled) entry points.

    :param autoload: load third-party entry points; default from ``FUSIONKIT_DISABLE_PLUGIN_AUTOLOAD``.
    :param blocked: entry-point names never to load; default from ``FUSIONKIT_BLOCK_PLUGINS``.
    :param plugins: extra ``(name, module_or_object)`` pairs to register (tests, embedding apps).
    """
    autoload = _autoload_from_env() if autoload is None else autoload
    blocked_set = _blocked_from_env() if blocked is None else set(blocked)
    pm = pluggy.PluginManager(hookspecs.PROJECT_NAME)
    pm.add_hookspecs(hookspecs)
    pm.fusionkit_dists = {}  # type: ignore[attr-defined]
    seen_builtin = False
    for ep in _entry_points():
        dist_name = ep.dist.name if ep.dist is not None else "?"
        is_builtin = dist_name == _DIST
        seen_builtin |= is_builtin
        if ep.name in blocked_set or (not is_builtin and not autoload):
            continue
        if pm.get_plugin(ep.name) is not None:
            continue
        try:
            module = ep.load()
        except Exception as exc:  # a broken third-party plugin must not look like our bug
            raise PluginError(f"plugin {ep.name!r} from {dist_name}: cannot import {ep.value!r}: {exc}") from exc
        pm.register(module, name=ep.name)
        version = ep.dist.version if ep.dist is not None else "?"
        pm.fusionkit_dists[ep.name] = (dist_name, version, is_builtin)  # type: ignore[attr-defined]
    if not seen_builtin:  # running from an uninstalled source tree
        from fusionkit import __version__

        for name, modname in BUILTIN_PLUGINS.items():
            if name in blocked_set or pm.get_plugin(name) is not None:
                continue
            pm.register(importlib.import_module(modname), name=name)
            pm.fusionkit_dists[name] = (_DIST, __version__, True)  # type: ignore[attr-defined]
    for name, obj in plugins:
        pm.register(obj, name=name)
        pm.fusionkit_dists[name] = (getattr(obj, "__name__", name), "local", False)  # type: ignore[attr-defined]
    return pm


@dataclass
class Registry:
    """Everything the loaded plugins provide, by name, with provenance."""

    nodes: dict[str, PluginInfo] = field(default_factory=dict)
    readers: dict[str, PluginInfo] = field(default_factory=dict)
    record_types: dict[str, type[Record]] = field(default_factory=lambda: dict(STREAM_TYPES))
    plugin_manager: pluggy.PluginManager | None = None

    def node(self, name: str) -> PluginInfo:
        """The node class registered as ``name``, or a PluginError with a near miss."""
        try:
            return self.nodes[name]
        except KeyError:
            raise PluginError(f"unknown plugin {name!r}{_did_you_mean(name, self.nodes)}") from None

    def reader(self, name: str) -> PluginInfo:
        try:
            return self.readers[name]
        except KeyError:
            raise PluginError(f"unknown reader {name!r}{_did_you_mean(name, self.readers)}") from None

    def all(self) -> list[PluginInfo]:
        return sorted([*self.nodes.values(), *self.readers.values()], key=lambda i: (i.kind, i.name))


def _did_you_mean(name: str, choices: Iterable[str]) -> str:
    choices = list(choices)
    close = difflib.get_close_matches(name, choices, n=1, cutoff=0.6)
    if close:
        return f" (did you mean {close[0]!r}?)"
    return f"; known: {', '.join(sorted(choices))}" if choices else ""


def _plugin_of(pm: pluggy.PluginManager, impl: pluggy.HookImpl) -> tuple[str, str, str, bool]:
    name = pm.get_name(impl.plugin) or "?"
    dist, version, builtin = pm.fusionkit_dists.get(name, (name, "?", False))  # type: ignore[attr-defined]
    return name, dist, version, builtin


def make_registry(pm: pluggy.PluginManager | None = None) -> Registry:
    """Call the registration hooks once and index what they return."""
    pm = pm if pm is not None else make_plugin_manager()
    reg = Registry(plugin_manager=pm)
    for impl in pm.hook.fusionkit_register_record_types.get_hookimpls():
        plugin = _plugin_of(pm, impl)[0]
        types_: Mapping[str, Any] = impl.function() or {}  # type: ignore[assignment]
        for tname, cls in types_.items():
            if tname in reg.record_types and reg.record_types[tname] is not cls:
                raise PluginError(f"plugin {plugin!r}: record type {tname!r} is already registered")
            if not (isinstance(cls, type) and issubclass(cls, Record)):
                raise PluginError(f"plugin {plugin!r}: record type {tname!r} must derive from Record")
            reg.record_types[tname] = cls
    kinds = {"source": "fusionkit_register_sources", "estimator": "fusionkit_register_estimators",
             "sink": "fusionkit_register_sinks"}
    for kind, hookname in kinds.items():
        for impl in getattr(pm.hook, hookname).get_hookimpls():
            plugin, dist, version, builtin = _plugin_of(pm, impl)
            classes: Iterable[Any] = impl.function() or ()
            for cls in classes:
                _check_node_class(cls, kind, plugin, reg)
                name = cls.plugin_name
                if name in reg.nodes:
                    raise PluginError(f"plugin {plugin!r}: node {name!r} is already registered by "
                                      f"{reg.nodes[name].plugin!r}")
                reg.nodes[name] = PluginInfo(name, kind, cls, plugin, dist, version, builtin)
    for impl in pm.hook.fusionkit_register_readers.get_hookimpls():
        plugin, dist, version, builtin = _plugin_of(pm, impl)
        readers: Iterable[Any] = impl.function() or ()  # type: ignore[assignment]
        for cls in readers:
            for attr in ("reader_name", "Config", "probe", "streams", "iter_stream"):
                if not hasattr(cls, attr):
                    raise PluginError(f"plugin {plugin!r}: reader {cls.__name__} lacks {attr!r}")
            if cls.reader_name in reg.readers:
                raise PluginError(f"plugin {plugin!r}: reader {cls.reader_name!r} is already registered")
            reg.readers[cls.reader_name] = PluginInfo(cls.reader_name, "reader", cls, plugin, dist, version, builtin)
    return reg


def _check_node_class(cls: Any, kind: str, plugin: str, reg: Registry) -> None:
    where = f"plugin {plugin!r}: {getattr(cls, '__name__', cls)!r}"
    for attr in ("plugin_name", "kind", "Config", "inputs", "outputs", "process", "close"):
        if not hasattr(cls, attr):
            raise PluginError(f"{where} lacks {attr!r} (see fusionkit.core.node.Node)")
    if cls.kind not in NODE_KINDS or cls.kind != kind:
        raise PluginError(f"{where} declares kind {cls.kind!r} but was registered as a {kind}")
    for port, tname in {**cls.inputs, **cls.outputs}.items():
        if tname not in reg.record_types:
            raise PluginError(f"{where} port {port!r} has unknown stream type {tname!r}")
    config = cls.Config.model_config
    if config.get("extra") != "forbid":
        raise PluginError(f"{where}: Config must forbid unknown keys (model_config extra='forbid')")


def loaded_modules(pm: pluggy.PluginManager) -> dict[str, ModuleType]:
    """The plugin modules registered in ``pm`` by name."""
    return {name: mod for name, mod in pm.list_name_plugin() if isinstance(mod, ModuleType)}
