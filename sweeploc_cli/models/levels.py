"""Sites with several levels (floors): a site.json that lists `levels`, each a complete
single-level site pack in a folder of its own (docs/site-pack.md#several-levels).

Every stage works on one level as it works on one site, so a level is a site pack; this module
only reads the list and says which folder a command should open.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sweeploc_cli.errors import InputError, SiteError
from sweeploc_cli.json_reader import JsonFileError, read_json_file
from sweeploc_cli.models.site import READABLE_VERSIONS, SCHEMA, site_json_path
from sweeploc_cli.paths import file_name_problem, inside, safe_file_name

MAX_LEVELS = 200  # the tallest buildings have about 160 floors


@dataclass(frozen=True)
class Level:
    id: str
    name: str
    ordinal: int  # 0 the ground floor, 1 the one above, -1 the one below (IMDF's convention)
    folder: Path

    @property
    def label(self) -> str:
        return f"{self.id} ({self.name})" if self.name and self.name != self.id else self.id


@dataclass(frozen=True)
class Levels:
    """A multi-level site: its name, folder and levels, lowest first."""

    name: str
    folder: Path
    levels: tuple[Level, ...]
    description: str = ""

    @property
    def ids(self) -> list[str]:
        return [level.id for level in self.levels]

    def level(self, level_id: str) -> Level:
        for level in self.levels:
            if level.id == str(level_id):
                return level
        raise InputError(
            f"site {self.name} has no level {level_id!r}; its levels are {', '.join(self.ids)}"
        )


def read_levels(path: str | Path) -> Levels | None:
    """The levels of the site at `path`, or None for a single-level site pack (or a site.json
    that does not read: the site parser names its problem); a SiteError lists every problem
    of a bad level list."""
    json_path = site_json_path(path)
    raw = _read_raw(json_path)
    if not isinstance(raw, dict) or "levels" not in raw:
        return None
    folder = json_path.parent
    problems: list[str] = []
    if raw.get("schema") != SCHEMA:
        problems.append(f"schema: must be {SCHEMA!r}, got {raw.get('schema')!r}")
    if raw.get("schema_version") not in READABLE_VERSIONS[1:]:
        problems.append("schema_version: a site with levels needs version 2")
    entries = raw["levels"]
    if not isinstance(entries, list) or not entries:
        raise SiteError(json_path, problems + ["levels: must be a non-empty list"])
    if len(entries) > MAX_LEVELS:
        raise SiteError(json_path, problems + [f"levels: at most {MAX_LEVELS}"])
    levels = [_level(entry, i, folder, problems) for i, entry in enumerate(entries)]
    found = [level for level in levels if level is not None]
    for key in ("id", "ordinal"):
        values = [getattr(level, key) for level in found]
        for value in sorted({v for v in values if values.count(v) > 1}, key=str):
            problems.append(f"levels: {key} {value!r} is given to more than one level")
    if problems:
        raise SiteError(json_path, problems)
    return Levels(
        name=str(raw.get("name") or folder.name),
        folder=folder,
        levels=tuple(sorted(found, key=lambda level: level.ordinal)),
        description=str(raw.get("description", "")),
    )


def level_folder(path: str | Path, level: str | None) -> Path:
    """The folder of the one site pack a command works on: the site itself, or its level
    `level`. A multi-level site without `level` is an InputError that names its levels."""
    levels = read_levels(path)
    if levels is None:
        if level is not None:
            raise InputError(f"site {path} has one level; --level {level} does not apply")
        return Path(path)  # as given: the site parser names a missing one
    if level is None:
        raise InputError(
            f"site {levels.name} has levels {', '.join(levels.ids)}; choose one with --level"
        )
    return levels.level(level).folder


def level_folders(path: str | Path, level: str | None = None) -> list[tuple[Level | None, Path]]:
    """(level, folder) of every level a command should visit: all of a multi-level site's
    (or the one named), or (None, the folder) for a single-level site."""
    levels = read_levels(path)
    if levels is None:
        return [(None, level_folder(path, level))]
    chosen = levels.levels if level is None else (levels.level(level),)
    return [(lv, lv.folder) for lv in chosen]


def _read_raw(json_path: Path):
    """site.json's content, or None when it does not read."""
    if not json_path.is_file():
        return None
    try:
        return read_json_file(json_path)
    except (OSError, UnicodeDecodeError, JsonFileError, ValueError):
        return None


def _level(entry, i: int, folder: Path, problems: list[str]) -> Level | None:
    where = f"levels[{i}]"
    if not isinstance(entry, dict):
        problems.append(f"{where}: must be an object with id, ordinal and path")
        return None
    level_id, ordinal, rel = entry.get("id"), entry.get("ordinal"), entry.get("path")
    ok = True
    if not isinstance(level_id, str) or not level_id or safe_file_name(level_id) != level_id:
        problems.append(
            f"{where}.id: must be a plain name (letters, digits, . _ -), not {level_id!r}"
        )
        ok = False
    if isinstance(ordinal, bool) or not isinstance(ordinal, int) or abs(ordinal) > MAX_LEVELS:
        problems.append(f"{where}.ordinal: must be a whole number (0 the ground floor)")
        ok = False
    if not isinstance(rel, str) or not rel or file_name_problem(rel):
        problems.append(f"{where}.path: must be the level's folder, relative to the site")
        return None
    if Path(rel).is_absolute() or not inside(folder, folder / rel) or (folder / rel) == folder:
        problems.append(f"{where}.path: {rel!r} is not a folder inside the site")
        return None
    level_json = folder / rel / "site.json"
    if not level_json.is_file():
        problems.append(f"{where}.path: {rel}/site.json does not exist")
        return None
    raw = _read_raw(level_json)
    if isinstance(raw, dict) and "levels" in raw:
        problems.append(f"{where}.path: {rel} lists levels itself; a level is one floor")
        return None
    name = entry.get("name", level_id)
    if not ok:
        return None
    return Level(str(level_id), str(name), int(ordinal), (folder / rel).resolve())
