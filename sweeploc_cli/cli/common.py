"""What every command shares: the consoles, argument types, progress bars and output helpers."""

from __future__ import annotations

import json
import math

import click
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from sweeploc_cli.errors import SiteError
from sweeploc_cli.json_reader import parse_json

# Messages on stderr are never wrapped: a problem stays on one line, whatever the terminal.
stderr = Console(stderr=True, soft_wrap=True)
stdout = Console()


# -- argument types -------------------------------------------------------------------------


class NotFinite(ValueError):
    pass


def finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise NotFinite(f"{text!r} is not a finite number")
    return value


class PairType(click.ParamType):
    """`count` numbers joined by `sep`, e.g. --at 12.5,3 or --size 800x600."""

    def __init__(self, sep: str, cast, label: str, count: int = 2):
        self.sep, self.cast, self.name, self.count = sep, cast, label, count

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        parts = str(value).lower().split(self.sep)
        try:
            if len(parts) != self.count:
                raise ValueError
            return tuple(self.cast(p) for p in parts)
        except ValueError as exc:
            why = f" ({exc})" if isinstance(exc, NotFinite) else ""
            self.fail(f"expected {self.name}, got {value!r}{why}", param, ctx)


class FiniteFloat(click.FloatRange):
    """A number option that refuses nan and inf: click's FloatRange lets NaN through (every
    comparison with it is false), and a NaN reaches the arithmetic as a traceback."""

    def convert(self, value, param, ctx):
        number = super().convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return number

    def get_metavar(self, param, ctx=None):
        return "FLOAT" if self.min is None and self.max is None else None

    def _describe_range(self) -> str:  # click's hook for the help text: no "x<=None"
        return "" if self.min is None and self.max is None else super()._describe_range()


AT = PairType(",", finite, "X,Y in metres")
SIZE = PairType("x", int, "WIDTHxHEIGHT in pixels")
PRIOR = PairType(",", finite, "X,Y,RADIUS in metres", count=3)
FINITE = FiniteFloat()


class StageChoice(click.ParamType):
    """--stage KIND=NAME."""

    name = "KIND=NAME"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        kind, sep, impl = str(value).partition("=")
        if not sep or not kind or not impl:
            self.fail(f"expected KIND=NAME (e.g. filter=argmax), got {value!r}", param, ctx)
        return kind.strip(), impl.strip()


class StageSetting(click.ParamType):
    """--set KIND.KEY=VALUE; VALUE is read as JSON when it parses (numbers, true, null)."""

    name = "KIND.KEY=VALUE"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        target, sep, raw = str(value).partition("=")
        kind, dot, key = target.partition(".")
        if not sep or not dot or not kind or not key:
            self.fail(
                f"expected KIND.KEY=VALUE (e.g. detect.confusion=0.15), got {value!r}", param, ctx
            )
        try:
            parsed = parse_json(raw)
        except ValueError:
            parsed = raw
        return kind.strip(), key.strip(), parsed


def group_settings(settings) -> dict[str, dict]:
    grouped: dict[str, dict] = {}
    for kind, key, value in settings:
        grouped.setdefault(kind, {})[key] = value
    return grouped


class ProgressBar(Progress):
    """A rich Progress that erases itself when the work inside fails, so a failed command
    leaves only its one error line on stderr; a finished bar stays."""

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.erase_on_stop()
        super().__exit__(exc_type, exc, tb)

    def erase_on_stop(self) -> None:
        self.live.transient = True


def progress_bar() -> ProgressBar:
    return ProgressBar(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=stderr,
        transient=False,
    )


def level_option(help_text: str):
    """`--level ID`: which level of a site with several levels a command works on."""
    return click.option("--level", "level", metavar="ID", default=None, help=help_text)


def load_site_or_fail(path, level: str | None = None):
    """The site pack at `path` (its level `level`, for a site with several levels)."""
    from sweeploc_cli.models.levels import level_folder
    from sweeploc_cli.models.site import load_site

    try:
        return load_site(level_folder(path, level))
    except SiteError as exc:
        if len(exc.problems) > 1:
            raise SiteError(
                exc.path,
                [
                    f"{exc.problems[0]} (and {len(exc.problems) - 1} more; "
                    f"run `sweeploc validate-site {path}`)"
                ],
            ) from None
        raise


def open_site_or_fail(path, registry=None, level: str | None = None, any_level: bool = False):
    """The api.Site of `path` (site pack and build loaded), or one clear line why not.

    A site with several levels gives its level `level`; without one, a `MultiLevelSite` when
    the command can choose the level itself (`any_level`), else the line asking for --level.
    """
    from sweeploc_cli.level_choice import MultiLevelSite
    from sweeploc_cli.models.levels import read_levels
    from sweeploc_cli.site_runtime import Site
    from sweeploc_cli.sitebuild.tables import load_site_build

    def open_one(folder):
        model = load_site_or_fail(folder)
        return Site(model, load_site_build(model), registry)

    levels = read_levels(path)
    if levels is not None and any_level:
        return MultiLevelSite(levels, opener=open_one)
    return open_one(load_site_or_fail(path, level).folder)


def emit_json(obj) -> None:
    click.echo(json.dumps(obj, indent=1, allow_nan=False, ensure_ascii=False))
