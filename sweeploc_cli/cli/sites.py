"""Commands of a site pack: validate-site, build-site (and `locate --build`)."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import click
from rich.table import Table

from sweeploc_cli.cli.common import (
    FiniteFloat,
    emit_json,
    level_option,
    load_site_or_fail,
    progress_bar,
    stdout,
)

log = logging.getLogger(__name__)


def register(cli: click.Group) -> None:
    cli.add_command(sites_cmd)
    cli.add_command(validate_site)
    cli.add_command(build_site_cmd)
    cli.add_command(plan_cmd)
    cli.add_command(check_survey_cmd)


def each_level(site: Path, level: str | None):
    """(level, site pack) for every level a command visits: all of a site with several levels
    (or the one named by --level), or the one site pack."""
    from sweeploc_cli.models.levels import level_folders

    return [(lv, load_site_or_fail(folder)) for lv, folder in level_folders(site, level)]


@click.command("check-survey")
@click.argument("site", type=click.Path(path_type=Path))
@level_option("Check this level's survey only (default: every level's).")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def check_survey_cmd(site: Path, level: str | None, as_json: bool) -> None:
    """Check the survey photos in SITE/survey/; exit 1 if the detectors would refuse them."""
    from sweeploc_cli.errors import InputError
    from sweeploc_cli.sitebuild.detectors import own_survey
    from sweeploc_cli.vision.survey_check import check_survey

    reports = []
    for lv, loaded in each_level(site, level):
        folder = own_survey(loaded)
        if folder is None:
            raise InputError(f"{loaded.folder} has no survey/annotations.json (docs/site-pack.md)")
        reports.append((lv, folder, check_survey(folder, [lm.id for lm in loaded.landmarks])))
    if as_json:
        if len(reports) == 1:  # one site pack, or the level asked for
            emit_json(reports[0][2].as_dict())
        else:
            emit_json({"levels": {lv.id: r.as_dict() for lv, _, r in reports}})
    else:
        for _, folder, report in reports:
            _print_survey_report(folder, report)
    if any(report.errors for _, _, report in reports):
        sys.exit(1)


def _print_survey_report(folder: Path, report) -> None:
    counts = sorted(report.photos_per_landmark.values())
    fewest = f", fewest per landmark {counts[0]}" if counts else ""
    click.echo(f"{folder}: {report.photos} photos, {report.boxes} boxes{fewest}")
    for kind, lines in (("error", report.errors), ("warning", report.warnings)):
        for line in lines:
            click.echo(f"  {kind}: {line}")
    click.echo("refused by build-site" if report.errors else "usable")


@click.command("plan")
@click.argument("site", type=click.Path(path_type=Path))
@level_option("Draw this level (default: every level, one image each, OUT-level-ID.png).")
@click.option("--out", type=click.Path(path_type=Path), required=True,
              help="The image to write (.png, .svg or .pdf).")  # fmt: skip
def plan_cmd(site: Path, level: str | None, out: Path) -> None:
    """Draw a site's floor plan, landmarks and magnetic zones, to check it at a glance."""
    from sweeploc_cli.plan_plot import plot_site_plan

    levels = each_level(site, level)
    for lv, loaded in levels:
        path = out if len(levels) == 1 else out.with_stem(f"{out.stem}-level-{lv.id}")
        plot_site_plan(loaded, path, level=lv)
        click.echo(str(path))


@click.command("sites")
@click.option("--json", "as_json", is_flag=True, help="Print the list as JSON.")
def sites_cmd(as_json: bool) -> None:
    """List the bundled site packs (SITE may be their name) and whether they are built."""
    from sweeploc_cli.models.site import bundled_site, bundled_site_names
    from sweeploc_cli.sitebuild.tables import find_site_build

    rows = []
    for name in bundled_site_names():
        for level, site in each_level(bundled_site(name), None):  # a row per level
            build, _ = find_site_build(site)
            stats = site.statistics()
            rows.append(
                {
                    "name": name,
                    "level": None if level is None else level.id,
                    "landmarks": stats["landmarks"],
                    "floor_area_m2": stats["floor_area_m2"],
                    "folder": str(site.folder),
                    "built": build is not None,
                    "build": None if build is None else str(build),
                    "detectors": [] if build is None else sorted(_built_families(build, site)),
                }
            )
    if as_json:
        emit_json({"sites": rows})
        return
    table = Table(title="bundled site packs")
    for col in ("name", "landmarks", "floor (m2)", "built", "folder"):
        table.add_column(col)
    for r in rows:
        built = ("yes: " + ", ".join(r["detectors"] or ["tables only"])) if r["built"] else "no"
        name = r["name"] if r["level"] is None else f"{r['name']} (level {r['level']})"
        table.add_row(name, str(r["landmarks"]), f"{r['floor_area_m2']:.0f}", built, r["folder"])
    stdout.print(table)


def _built_families(build: Path, site) -> list[str]:
    from sweeploc_cli.sitebuild.detectors import built_detectors
    from sweeploc_cli.sitebuild.tables import site_content_hash

    return list(built_detectors(build, site_content_hash(site)))


@click.command("validate-site")
@click.argument("site", type=click.Path(path_type=Path))
@level_option("Check this level only (default: every level of a site with several).")
@click.option("--json", "as_json", is_flag=True, help="Print statistics and problems as JSON.")
def validate_site(site: Path, level: str | None, as_json: bool) -> None:
    """Check a site pack; print its statistics or every problem found (exit 1 if any)."""
    from sweeploc_cli.models.levels import level_folders

    reports = [(lv, _validation(folder)) for lv, folder in level_folders(site, level)]
    if as_json:
        if len(reports) == 1:  # one site pack, or the level asked for
            emit_json(reports[0][1])
        else:
            emit_json({"levels": {lv.id: report for lv, report in reports}})
    else:
        for lv, report in reports:
            _print_validation(lv, report)
    if any(report["problems"] for _, report in reports):
        sys.exit(1)


def _validation(folder: Path) -> dict:
    """validate-site's JSON for one site pack: statistics, problems and what to check."""
    from sweeploc_cli.models.site import check_site, site_json_path, things_to_check

    loaded, problems = check_site(folder)
    stats = loaded.statistics() if loaded is not None else {}
    notes = things_to_check(loaded) if loaded is not None else []
    return {**stats, "landmarks": stats.get("landmarks"), "problems": problems,
            "to_check": notes, "site_json": str(site_json_path(folder))}  # fmt: skip


def _print_validation(level, report: dict) -> None:
    problems, notes = report["problems"], report["to_check"]
    if problems:
        click.echo(f"{report['site_json']}: {len(problems)} problem(s)")
        for problem in problems:
            click.echo(f"  {problem}")
        return
    title = f"site {report['name']}" + ("" if level is None else f", level {level.label}")
    table = Table(title=title, show_header=False)
    for key, value in report.items():
        if key not in ("problems", "to_check", "site_json"):
            table.add_row(key, str(value))
    stdout.print(table)
    stdout.print("valid")
    if notes:
        stdout.print(f"to check ({len(notes)}):")
        for note in notes:
            stdout.print(f"  {note}", markup=False, highlight=False)


@click.command("build-site")
@click.argument("site", type=click.Path(path_type=Path))
@click.option(
    "--sweeps",
    type=click.IntRange(min=100),
    default=16_000,
    show_default=True,
    help="Simulated sweeps for the HMM transitions (N_s).",
)
@click.option(
    "--grid-step-m",
    type=FiniteFloat(min=0.1, max=5),
    default=0.5,
    show_default=True,
    help="Cell size of the visibility grid.",
)
@click.option(
    "--detector",
    "detector",
    type=click.Choice(["all", "cnn", "sift", "none"]),
    default="all",
    show_default=True,
    help="Which landmark detector(s) to train or index.",
)
@click.option(
    "--survey-per-landmark",
    type=click.IntRange(min=1, max=200),
    default=15,
    show_default=True,
    help="Photos per landmark when the survey is rendered (a site without SITE/survey/).",
)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--force", is_flag=True, help="Rebuild even if a current build exists.")
@level_option("Build this level only (default: every level of a site with several).")
@click.option("--json", "as_json", is_flag=True)
def build_site_cmd(
    site, sweeps, grid_step_m, detector, survey_per_landmark, seed, force, level, as_json
) -> None:
    """Build a site: HMM transitions, visibility tables, survey and detectors (all cached)."""
    from sweeploc_cli.sitebuild.run import build_everything

    families = {"all": None, "none": []}.get(detector, [detector])  # all: what can be built
    summaries = []
    for lv, loaded in each_level(site, level):  # each level is a site pack with its own build
        with progress_bar() as bar:
            summary = build_everything(
                loaded,
                sweeps=sweeps,
                grid_step_m=grid_step_m,
                detectors=families,
                survey_per_landmark=survey_per_landmark,
                seed=seed,
                force=force,
                progress=rich_build_reporter(bar, survey_per_landmark * len(loaded.landmarks)),
            )
        summaries.append((lv, loaded, summary))
        if not as_json:
            _print_build(lv, loaded, summary)
    if as_json:
        if len(summaries) == 1:
            emit_json(summaries[0][2])
        else:
            emit_json({"levels": {lv.id: summary for lv, _, summary in summaries}})


def _print_build(level, loaded, summary: dict) -> None:
    verb = "up to date" if summary["reused"] else "built"
    where = "" if level is None else f" (level {level.label})"
    stdout.print(f"site {loaded.name}{where} {verb}: {summary['build']}")
    for d in summary["detectors"]:
        how = "up to date" if d["reused"] else f"built in {d['elapsed_s']:.0f} s"
        stdout.print(f"detector {d['detector']} {how}: {d['folder']}")


def rich_build_reporter(bar, survey_total: int):
    """A sitebuild.run.BuildReporter drawing on the command's rich progress bar."""
    from sweeploc_cli.sitebuild.run import BuildReporter

    return BuildReporter(
        tables=_step_reporter(bar),
        survey=_survey_reporter(bar, survey_total),
        detectors=_RichBuildProgress(bar),
    )


def _step_reporter(bar):
    """report(step, done, total) for build_site: one progress-bar task per step."""
    tasks = {}

    def report(step, done, total):
        if step not in tasks:
            tasks[step] = bar.add_task(step, total=total)
        bar.update(tasks[step], completed=done)

    return report


def _survey_reporter(bar, total: int):
    """advance(k) for the survey's photos; the bar appears only if a survey is rendered."""
    task = None

    def advance(k):
        nonlocal task
        if task is None:
            task = bar.add_task("survey photos", total=total)
        bar.advance(task, k)

    return advance


class _RichBuildProgress:
    """vision.detector.BuildProgress on the command's rich progress bar."""

    def __init__(self, bar):
        self.bar = bar

    def task(self, description: str, total: int):
        task = self.bar.add_task(description, total=total)

        def advance(n=1, info=""):
            shown = f"{description} {info}" if info else description
            self.bar.update(task, advance=n, description=shown)

        return advance


def build_if_needed(site: Path, choices, registry, level: str | None = None) -> None:
    """`locate --build`: what `build-site` would do for the detector the query will use, on
    every level the query runs on."""
    from sweeploc_cli.core.selection import default_stage
    from sweeploc_cli.sitebuild.detectors import DEFAULT_SURVEY_PER_LANDMARK
    from sweeploc_cli.sitebuild.run import build_everything

    levels = each_level(site, level)
    # Without a build, the default is the most preferred detector this install can build.
    from sweeploc_cli.vision.detector import build_unavailable

    name = dict(choices).get("detect") or default_stage(registry, "detect")
    family = registry.get("detect", name).family
    if family and "detect" not in dict(choices) and build_unavailable(family):
        log.warning("%s; building the sift detector instead", build_unavailable(family))
        family = "sift"
    for _, loaded in levels:
        with progress_bar() as bar:
            photos = DEFAULT_SURVEY_PER_LANDMARK * len(loaded.landmarks)
            build_everything(
                loaded,
                detectors=[family] if family else [],
                keep_current=True,  # a current build is kept, whatever its --sweeps
                progress=rich_build_reporter(bar, photos),
            )
