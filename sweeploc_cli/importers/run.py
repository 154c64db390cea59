"""`sweeploc import-site`: read a plan, convert one level (or every level), check the result
as validate-site does, and only then write SITE_DIR/site.json (nothing is written when any
step fails)."""

from __future__ import annotations

from pathlib import Path

import shapely

from sweeploc_cli.core.files import staged_output, write_json_atomic
from sweeploc_cli.errors import InputError
from sweeploc_cli.importers.plan_model import Plan
from sweeploc_cli.importers.to_site import level_list, plan_frame, plan_to_site
from sweeploc_cli.models.levels import read_levels
from sweeploc_cli.models.site import check_site, things_to_check

FORMATS = ("imdf", "geojson", "osm")


def detect_format(path: Path) -> str:
    """imdf for a zip, osm for .osm XML or Overpass JSON (an `elements` list), else geojson."""
    suffix = path.suffix.lower()
    if suffix == ".zip":
        return "imdf"
    if suffix in (".osm", ".xml"):
        return "osm"
    try:
        with path.open("rb") as fh:
            head = fh.read(4096)
    except OSError as exc:
        raise InputError(f"plan {path} cannot be read ({exc.strerror or exc})") from None
    return "osm" if b'"elements"' in head or head.lstrip().startswith(b"<") else "geojson"


def read_plan(path: Path, fmt: str | None = None) -> Plan:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"plan {path} does not exist")
    fmt = fmt or detect_format(path)
    if fmt == "imdf":
        from sweeploc_cli.importers.imdf import read_imdf

        return read_imdf(path)
    if fmt == "osm":
        from sweeploc_cli.importers.osm import read_osm

        return read_osm(path)
    if fmt == "geojson":
        from sweeploc_cli.importers.geojson_plan import read_geojson

        return read_geojson(path)
    raise InputError(f"--format {fmt}: choose from {', '.join(FORMATS)}")


def import_site(
    plan_path: Path,
    out: Path,
    level: str | None = None,
    name: str | None = None,
    fmt: str | None = None,
    force: bool = False,
    declination_deg: float | None = None,
) -> dict:
    """Write out/site.json from the plan (one level, or, for a plan with several and no
    `level`, every level as a site with levels); a summary (what --json prints)."""
    out = Path(out)
    if (out / "site.json").exists() and not force:
        raise InputError(f"{out} already holds a site.json; pass --force to replace it")
    plan = read_plan(plan_path, fmt)
    site_name = name or out.name
    if level is None and len(plan.levels) > 1:
        return _import_levels(plan, out, site_name, declination_deg)
    raw = _converted(plan, site_name, level, declination_deg)
    with staged_output(out, last="site.json") as stage:
        summary = _written(stage, raw)
    return {
        "site": str(out),
        "format": plan.format,
        "level": raw["imported"]["level"],
        "levels": {k: lv.name for k, lv in plan.levels.items()},
        **summary,
    }


def _import_levels(plan: Plan, out: Path, name: str, declination_deg: float | None) -> dict:
    """Every level of the plan in OUT/levels/ID/, listed by OUT/site.json (docs/site-pack.md,
    "Several levels"), all in one local plane; nothing is written unless every level imports."""
    frame = plan_frame(plan)
    ordered = sorted(plan.levels.values(), key=lambda lv: lv.ordinal)
    ids = {lv.key: level_id(lv.ordinal) for lv in ordered}
    if len(set(ids.values())) != len(ids):
        raise InputError(f"{plan.source}: two levels share an ordinal ({level_list(plan)})")
    converted = {
        lv.key: _converted(plan, f"{name}-{ids[lv.key]}", lv.key, declination_deg, frame)
        for lv in ordered
    }
    with staged_output(out, last="site.json") as stage:
        summaries = {
            ids[key]: _written(stage / "levels" / ids[key], raw) for key, raw in converted.items()
        }
        manifest = {
            "schema": "sweeploc.site",
            "schema_version": 2,
            "name": name,
            "description": f"Imported from {plan.format} plan {plan.source}",
            "levels": [
                {
                    "id": ids[lv.key],
                    "name": lv.name,
                    "ordinal": _int_or(lv.ordinal),
                    "path": f"levels/{ids[lv.key]}",
                }
                for lv in ordered
            ],  # fmt: skip
        }
        write_json_atomic(stage / "site.json", manifest)
        read_levels(stage)  # the list itself is checked as every command will read it
    return {
        "site": str(out),
        "format": plan.format,
        "levels": {
            ids[lv.key]: {"name": lv.name, "plan_level": lv.key, **summaries[ids[lv.key]]}
            for lv in ordered
        },  # fmt: skip
    }


def level_id(ordinal: float) -> str:
    """A level's folder and --level name from its ordinal: 0, 1, 2; b1, b2 below ground;
    a mezzanine's 0.5 as it is."""
    number = _int_or(ordinal)
    return f"{number:g}" if number >= 0 else f"b{-number:g}"


def _int_or(ordinal: float) -> float:
    return int(ordinal) if float(ordinal).is_integer() else float(ordinal)


def _converted(plan: Plan, name: str, level, declination_deg, frame=None) -> dict:
    try:
        return plan_to_site(plan, name, level, declination_deg, frame)
    except shapely.errors.GEOSException as exc:  # geometry every check let through
        raise InputError(f"{plan.source}: its geometry cannot be combined ({exc})") from None


def _written(folder: Path, raw: dict) -> dict:
    """Write folder/site.json and check it as validate-site does; its statistics."""
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / "site.json", raw)
    site, problems = check_site(folder)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        level = raw["imported"]["level"]
        where = f"level {level} of the imported site" if level else "the imported site"
        raise InputError(f"{where} is not valid: {problems[0]}{more}")
    assert site is not None
    stats = site.statistics()
    return {
        **{k: v for k, v in stats.items() if k != "name"},
        "geography": raw["geography"],
        "to_check": things_to_check(site),
    }
