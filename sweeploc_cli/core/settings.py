"""A stage's settings, declared once: default, help and range per key.

`--set`, the range checks, `sweeploc stages --json` and the settings tables in the docs all
read these declarations.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from sweeploc_cli.errors import InputError

MAX_SETTING_MAGNITUDE = 1e9  # beyond this a number is a typo, and numpy would overflow on it


@dataclass(frozen=True)
class Setting:
    """One key of a stage's conf. `range` bounds a number: ">0", ">=2" or "0..1" (inclusive),
    or lists a text setting's choices: "log|linear"."""

    name: str
    default: Any
    help: str = ""
    range: str | None = None

    def __post_init__(self) -> None:
        if self.range is not None and not isinstance(self.default, str):
            in_range(0.0, self.range)  # a malformed range fails when the plugin is imported
        elif self.range is not None and self.default not in self.range.split("|"):
            raise ValueError(f"setting {self.name}: default {self.default!r} not in {self.range}")

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "default": self.default, "help": self.help, "range": self.range}


def settings_from_conf(conf: dict[str, Any], ranges: dict[str, str]) -> tuple[Setting, ...]:
    return tuple(Setting(key, value, range=ranges.get(key)) for key, value in conf.items())


def settings_from_dataclass(cls: type) -> tuple[Setting, ...]:
    """The Settings of a dataclass whose fields carry `help` and `range` in their metadata,
    for a stage that hands its conf to such a class (track=kcf and KcfSettings)."""
    return tuple(
        Setting(f.name, f.default, f.metadata.get("help", ""), f.metadata.get("range"))
        for f in dataclasses.fields(cls)
    )


def conf_for(cls: type, conf: dict[str, Any]) -> Any:
    """An instance of the dataclass `cls` from the keys of `conf` that are its fields."""
    return cls(**{f.name: conf[f.name] for f in dataclasses.fields(cls) if f.name in conf})


def in_range(value: float, allowed: str) -> bool:
    """Whether value satisfies a range written as ">0", ">=2" or "0..1" (inclusive)."""
    if ".." in allowed:
        low, high = (float(v) for v in allowed.split(".."))
        return low <= value <= high
    if allowed.startswith(">="):
        return value >= float(allowed[2:])
    if allowed.startswith(">"):
        return value > float(allowed[1:])
    raise ValueError(f"bad setting range {allowed!r}")


def checked_value(setting: Setting, value: Any, where: str) -> Any:
    """`value` checked against the setting's default type and range, normalised.

    A whole number for an integer setting, -0.0 as 0.0. Raises an InputError naming `where`.
    """
    default = setting.default
    expected = ""
    if isinstance(default, bool):
        ok, expected = isinstance(value, bool), "true or false"
    elif isinstance(default, int | float):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        ok = ok and math.isfinite(value) and abs(value) <= MAX_SETTING_MAGNITUDE
        expected = f"a number within +-{MAX_SETTING_MAGNITUDE:g}"
        if ok and isinstance(default, int):
            ok, expected = float(value).is_integer(), "a whole number"
            value = int(value) if ok else value
        elif ok:
            value = float(value) + 0.0  # -0.0 would pass ">=0" and then upset numpy
    elif isinstance(default, str):
        ok, expected = isinstance(value, str), "text"
    else:
        return value  # None or a structure: the stage checks it
    if not ok:
        raise InputError(f"{where}: expected {expected}, got {_shown(value)}")
    if setting.range is None:
        return value
    if isinstance(default, str):
        if value not in setting.range.split("|"):
            choices = ", ".join(repr(c) for c in setting.range.split("|"))
            raise InputError(f"{where}: must be one of {choices}, got {_shown(value)}")
    elif not in_range(value, setting.range):
        raise InputError(f"{where}: must be {setting.range}, got {_shown(value)}")
    return value


def _shown(value: Any, limit: int = 60) -> str:
    """repr(value), cut short: an error line must stay one readable line."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[: limit - 3]}..."
