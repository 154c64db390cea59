"""The hooks a SweepLoc plugin can implement (pluggy, marker name `sweeploc`).

A plugin module decorates functions with `sweeploc_cli.hookimpl` and is listed in the
`sweeploc` entry-point group of its package; built-in stages register the same way.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pluggy

hookspec = pluggy.HookspecMarker("sweeploc")
hookimpl = pluggy.HookimplMarker("sweeploc")


@hookspec
def sweeploc_register_stages(register: Callable[[Any], None]) -> None:
    """Call `register(StageClass)` for each stage implementation the plugin provides."""


@hookspec
def sweeploc_register_compass_formats(register: Callable[[Any], None]) -> None:
    """Call `register(CompassFormat)` for each compass-log format the plugin can read."""
