"""Pipeline variants for `eval`: `NAME:KIND=IMPL[,KIND=IMPL...]`, and the paper's comparison set.

A spec may also carry settings, `KIND.KEY=VALUE`, read like `--set` (JSON when it parses):
`strict:detect=cnn,detect.delta=0.7`. Kinds not named keep the pipeline's defaults (or the
command's `--stage`/`--set`, which every variant starts from).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field

from sweeploc_cli.core.stage import KINDS
from sweeploc_cli.errors import InputError
from sweeploc_cli.json_reader import parse_json

NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")  # also a folder and a JSON key


@dataclass(frozen=True)
class Variant:
    name: str
    choices: dict[str, str] = field(default_factory=dict)  # kind -> implementation
    settings: dict[str, dict] = field(default_factory=dict)  # kind -> {key: value}
    label: str = ""  # how the paper calls it, for tables and plots

    @property
    def title(self) -> str:
        return self.label or self.name

    def spec(self) -> str:
        parts = [f"{k}={v}" for k, v in self.choices.items()]
        parts += [
            f"{k}.{key}={json.dumps(value)}"
            for k, conf in self.settings.items()
            for key, value in conf.items()
        ]
        return f"{self.name}:{','.join(parts)}"


DEFAULT_VARIANT = Variant("default", label="default pipeline")

# Paper 7.1's comparison set, plus this project's best pipeline (the default locator).
PAPER_VARIANTS = (
    Variant("sweeploc", {"filter": "hmm", "locate": "ga"}, label="SweepLoc (hmm + ga)"),
    Variant("wo-seq-id", {"filter": "argmax", "locate": "ga"}, label="w/o Seq-Id (argmax + ga)"),
    Variant("wo-opt", {"filter": "hmm", "locate": "mean"}, label="w/o Opt (hmm + mean)"),
    Variant("sextant", {"filter": "sextant", "locate": "sextant"}, label="Sextant-like"),
    Variant("movips", {"filter": "movips", "locate": "movips"}, label="MoVIPS-like"),
    Variant("robust", {"filter": "hmm", "locate": "robust"}, label="robust (ours)"),
    Variant("joint", {"filter": "hmm", "locate": "joint"}, label="joint (ours)"),
)


def parse_variant(spec: str) -> Variant:
    """`NAME:KIND=IMPL[,KIND=IMPL|KIND.KEY=VALUE...]` -> Variant; InputError naming the flaw."""
    where = f"--variant {spec!r}"
    name, sep, body = str(spec).partition(":")
    name = name.strip()
    if not sep or not body.strip():
        raise InputError(
            f"{where}: expected NAME:KIND=IMPL[,KIND=IMPL...], e.g. w-argmax:filter=argmax"
        )
    if not NAME_PATTERN.match(name):
        raise InputError(f"{where}: the name must be letters, digits, '_', '.', '+' or '-'")
    choices: dict[str, str] = {}
    settings: dict[str, dict] = {}
    for part in body.split(","):
        target, eq, value = part.partition("=")
        target, value = target.strip(), value.strip()
        if not eq or not target or not value:
            raise InputError(f"{where}: {part.strip()!r} is not KIND=IMPL or KIND.KEY=VALUE")
        kind, dot, key = target.partition(".")
        if kind not in KINDS:
            raise InputError(
                f"{where}: unknown stage kind {kind!r}; choose from {', '.join(KINDS)}"
            )
        if dot:
            if not key:
                raise InputError(f"{where}: {part.strip()!r} names no setting")
            settings.setdefault(kind, {})[key] = _value(value)
        elif kind in choices and choices[kind] != value:
            raise InputError(f"{where}: {kind} is chosen twice ({choices[kind]}, {value})")
        else:
            choices[kind] = value
    return Variant(name, choices, settings)


def _value(raw: str):
    try:
        return parse_json(raw)
    except ValueError:
        return raw
