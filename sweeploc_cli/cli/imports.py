"""`sweeploc import-site`: a venue's floor plan (IMDF, GeoJSON, OpenStreetMap) as a site pack."""

from __future__ import annotations

from pathlib import Path

import click

from sweeploc_cli.cli.common import FiniteFloat, emit_json


def register(cli: click.Group) -> None:
    cli.add_command(import_site_cmd)


@click.command("import-site")
@click.argument("plan", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True,
              help="The site pack folder to write (its site.json).")  # fmt: skip
@click.option("--level", help="The level to import (its ordinal, id or name); without it a "
              "plan with several levels is imported whole, a level per folder.")  # fmt: skip
@click.option("--name", help="The site's name (default: the --out folder's name).")
@click.option("--format", "fmt", type=click.Choice(["imdf", "geojson", "osm"]),
              help="The plan's format (default: from the file).")  # fmt: skip
@click.option("--declination-deg", type=FiniteFloat(-180, 180),
              help="The magnetic declination at the venue, east positive (default: the World "
              "Magnetic Model's there, today).")  # fmt: skip
@click.option("--force", is_flag=True, help="Replace a site.json already in --out.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def import_site_cmd(plan, out, level, name, fmt, declination_deg, force, as_json) -> None:
    """Turn a venue's floor plan into a site pack (docs/import.md)."""
    from sweeploc_cli.importers.run import import_site

    summary = import_site(
        plan, out, level=level, name=name, fmt=fmt, force=force, declination_deg=declination_deg
    )
    if as_json:
        emit_json(summary)
        return
    if "level" not in summary:  # every level of the plan, in SITE/levels/ID/
        click.echo(f"{summary['site']}/site.json: {summary['format']}, levels "
                   f"{', '.join(summary['levels'])}")  # fmt: skip
        for level_id, level in summary["levels"].items():
            _echo_level(f"  levels/{level_id}/site.json: {level['name']}", level)
        return
    _echo_level(
        f"{summary['site']}/site.json: {summary['format']} level {summary['level']}", summary
    )


def _echo_level(head: str, summary: dict) -> None:
    indent = " " * (len(head) - len(head.lstrip()))
    click.echo(
        f"{head}, {summary['landmarks']} landmarks, {summary['obstacles']} obstacles, floor "
        f"{summary['floor_area_m2']:.0f} m2 (accessible {summary['accessible_area_m2']:.0f} m2)"
    )
    if summary["to_check"]:
        click.echo(f"{indent}to check before build-site ({len(summary['to_check'])}):")
        for note in summary["to_check"]:
            click.echo(f"{indent}  {note}")
