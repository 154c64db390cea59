"""The bundled venues, installed with sweeploc as the package `sweeploc_sites`.

Each subfolder holding a site.json is a site pack; `sweeploc sites` lists them and every
command's SITE argument accepts their names (`--site food_plaza`).
"""

from pathlib import Path

FOLDER = Path(__file__).resolve().parent


def names() -> list[str]:
    """The bundled site packs, by folder name."""
    return sorted(p.parent.name for p in FOLDER.glob("*/site.json"))


def folder(name: str) -> Path | None:
    """The folder of bundled site pack `name`, or None."""
    path = FOLDER / name
    return path if name in names() else None
