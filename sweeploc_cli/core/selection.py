"""Which implementation runs for each kind, with which settings: defaults, choices, checks."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from sweeploc_cli.core.registry import StageRegistry
from sweeploc_cli.core.settings import checked_value
from sweeploc_cli.core.stage import KINDS, Stage
from sweeploc_cli.errors import InputError

if TYPE_CHECKING:
    from sweeploc_cli.models.site_build import SiteBuild


@dataclass
class Selection:
    """Which implementation runs for each kind, and its user conf (merged over defaults)."""

    names: dict[str, str]
    confs: dict[str, dict[str, Any]] = field(default_factory=dict)

    def stage(self, registry: StageRegistry, kind: str) -> Stage:
        cls = registry.get(kind, self.names[kind])
        return cls(self.confs.get(kind, {}))


def resolve_selection(
    registry: StageRegistry,
    choices: dict[str, str] | None = None,
    settings: dict[str, dict[str, Any]] | None = None,
    base: Selection | None = None,
    kinds: Iterable[str] = KINDS,
    build: SiteBuild | None = None,
) -> Selection:
    """Defaults (or `base`) overridden by --stage choices and --set values, all validated."""
    kinds = tuple(kinds)
    names = dict(base.names) if base else {}
    confs = {k: dict(v) for k, v in (base.confs if base else {}).items()}
    for kind, name in names.items():  # a saved run.json may be hand-edited
        try:
            registry.get(kind, name)
        except InputError as exc:
            raise InputError(f"saved selection: {exc}; rerun `sweeploc locate`") from None
    for kind, conf in confs.items():
        if not isinstance(conf, dict):
            raise InputError(f"saved settings of {kind} are not an object; rerun `sweeploc locate`")
        if kind in names:
            cls = registry.get(kind, names[kind])
            confs[kind] = {key: checked_setting(cls, key, value) for key, value in conf.items()}
    for kind, name in (choices or {}).items():
        registry.get(kind, name)  # unknown kind or name: a usage error listing the choices
        if kind not in kinds:
            raise InputError(f"--stage {kind}={name}: this command does not run a {kind} stage")
        if names.get(kind) != name:
            confs.pop(kind, None)  # another implementation: the old conf does not apply
        names[kind] = name
    for kind in kinds:
        if kind not in names:
            names[kind] = default_stage(registry, kind, build)
    for kind, conf in (settings or {}).items():
        if kind not in KINDS:
            raise InputError(
                f"--set {_shown(kind)}.*: unknown stage kind; choose from {', '.join(KINDS)}"
            )
        if kind not in kinds:
            raise InputError(f"--set {kind}.*: this command does not run a {kind} stage")
        cls = registry.get(kind, names[kind])
        checked = {key: checked_setting(cls, key, value) for key, value in conf.items()}
        confs.setdefault(kind, {}).update(checked)
    return Selection(names, confs)


def check_forced_kinds(kinds: Iterable[str]) -> None:
    """--force KIND names stage kinds; anything else is a usage error listing them."""
    for kind in kinds:
        if kind not in KINDS:
            raise InputError(
                f"--force {_shown(kind)}: unknown stage kind; choose from {', '.join(KINDS)}"
            )


def checked_setting(cls: type[Stage], key: str, value: Any) -> Any:
    """The value of a --set, checked against the stage's declared setting (type and range)."""
    where = f"--set {cls.kind}.{_shown(key)}"
    declared = {s.name: s for s in cls.settings}
    if key not in declared:
        known = ", ".join(sorted(declared)) or "none"
        raise InputError(f"{where}: {cls.kind}={cls.name} has no such setting (it has: {known})")
    return checked_value(declared[key], value, where)


def default_stage(registry: StageRegistry, kind: str, build: SiteBuild | None = None) -> str:
    """The installed implementation with the highest `preference` (ties: the first name).

    When the site build is known, a stage whose `family` it has built beats one whose family
    it lacks, so a site built with sift only runs detect=sift without being told.
    """
    candidates = [registry.get(kind, n) for n in registry.names(kind)]
    candidates = [c for c in candidates if c.preference >= 0]
    if not candidates:
        if kind == "detect":
            raise InputError(
                "no landmark detector is installed; choose one explicitly, e.g. --stage "
                "detect=oracle to read a simulated clip's truth.json"
            )
        raise InputError(f"no {kind} stage is installed")
    built = set(build.detectors) if build is not None and build.detectors else None

    def rank(cls: type[Stage]) -> tuple[bool, int]:
        has_product = built is not None and cls.family in built
        return (has_product, cls.preference)

    best = max(rank(c) for c in candidates)
    return next(c.name for c in candidates if rank(c) == best)


def _shown(text: str) -> str:
    """A name from the command line as an error line shows it: quoted if it holds a newline
    or another unprintable character, so the message stays one line."""
    return text if text.isprintable() else repr(text)
