"""The plugin manager: loads every `sweeploc` entry point and collects what they register.

Built-in stages live in `plugins/` (the `sweeploc_plugins` package) and arrive through the same
entry-point group as a third-party package's, so nothing here knows their names.
"""

from __future__ import annotations

import logging
from functools import cache
from importlib.metadata import entry_points
from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from sweeploc_cli.models.compass import CompassFormat

from sweeploc_cli.core import hookspecs
from sweeploc_cli.core.stage import INPUTS, KINDS, Stage
from sweeploc_cli.errors import InputError, PluginError

log = logging.getLogger(__name__)
GROUP = "sweeploc"


class StageRegistry:
    """Stage classes by (kind, name)."""

    def __init__(self) -> None:
        self.stages: dict[str, dict[str, type[Stage]]] = {kind: {} for kind in KINDS}

    def register(self, stage_class: type[Stage]) -> None:
        where = f"{getattr(stage_class, '__module__', '?')}.{getattr(stage_class, '__name__', '?')}"
        if not (isinstance(stage_class, type) and issubclass(stage_class, Stage)):
            raise PluginError(f"{where}: a stage must subclass sweeploc_cli.core.Stage")
        kind, name = stage_class.kind, stage_class.name
        if kind not in self.stages:
            raise PluginError(f"{where}: kind must be one of {', '.join(KINDS)}, not {kind!r}")
        if not name or not isinstance(name, str):
            raise PluginError(f"{where} has no name")
        if not isinstance(stage_class.version, int) or isinstance(stage_class.version, bool):
            raise PluginError(f"{where}: version must be a whole number")
        if not isinstance(stage_class.preference, int):
            raise PluginError(f"{where}: preference must be a whole number")
        unknown = set(stage_class.uses) - set(INPUTS)
        if unknown:
            raise PluginError(
                f"{where}: uses {', '.join(sorted(unknown))}; choose from {', '.join(INPUTS)}"
            )
        existing = self.stages[kind].get(name)
        if existing is not None and existing is not stage_class:
            raise PluginError(f"two plugins register {kind}={name}")
        self.stages[kind][name] = stage_class

    def get(self, kind: str, name: str) -> type[Stage]:
        if kind not in self.stages:
            raise InputError(f"unknown stage kind {kind!r}; choose from {', '.join(KINDS)}")
        found = self.stages[kind].get(name)
        if found is None:
            choices = ", ".join(sorted(self.stages[kind])) or "none installed"
            raise InputError(f"unknown {kind} stage {name!r}; choose from {choices}")
        return found

    def names(self, kind: str) -> list[str]:
        return sorted(self.stages[kind])


def new_plugin_manager(load_entry_points: bool = True) -> pluggy.PluginManager:
    pm = pluggy.PluginManager(GROUP)
    pm.add_hookspecs(hookspecs)
    if load_entry_points:
        _load_entry_points(pm)
    return pm


def _load_entry_points(pm: pluggy.PluginManager) -> None:
    # One at a time, so a broken third-party plugin costs a warning, not the whole tool.
    for ep in entry_points(group=GROUP):
        if pm.get_plugin(ep.name) is not None:
            continue
        try:
            plugin = ep.load()
        except Exception as exc:  # noqa: BLE001 - any import failure of foreign code
            log.warning("skipping plugin %s (%s): %s", ep.name, ep.value, exc)
            continue
        pm.register(plugin, name=ep.name)
        check_hooks(pm, ep.name)


def check_hooks(pm: pluggy.PluginManager, name: str) -> None:
    """A hook the spec does not know (a misspelt name) is an error naming the plugin."""
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        pm.unregister(name=name)
        raise PluginError(f"plugin {name}: {exc}") from None


@cache
def plugin_manager() -> pluggy.PluginManager:
    """The process-wide plugin manager (tests may register extra plugins on it)."""
    return new_plugin_manager()


def stage_registry(pm: pluggy.PluginManager | None = None) -> StageRegistry:
    """Every stage implementation registered by the loaded plugins."""
    registry = StageRegistry()
    (pm or plugin_manager()).hook.sweeploc_register_stages(register=registry.register)
    return registry


def compass_formats(pm: pluggy.PluginManager | None = None) -> list[CompassFormat]:
    """Every compass-log format registered by the loaded plugins, built-in ones first."""
    formats: list[CompassFormat] = []
    (pm or plugin_manager()).hook.sweeploc_register_compass_formats(register=formats.append)
    formats.sort(key=lambda f: (not f.name.startswith(("simple", "sensorlogger")), f.name))
    return formats
