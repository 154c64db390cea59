"""Commands of the localization pipeline: stages, locate, run-stage, triangulate."""

from __future__ import annotations

import logging
import sys
from contextlib import contextmanager
from pathlib import Path

import click
from rich.markup import escape
from rich.table import Table

from sweeploc_cli.cli.common import (
    PRIOR,
    FiniteFloat,
    StageChoice,
    StageSetting,
    emit_json,
    group_settings,
    level_option,
    open_site_or_fail,
    progress_bar,
    stderr,
    stdout,
)
from sweeploc_cli.core.files import ensure_writable_dir
from sweeploc_cli.errors import InputError

log = logging.getLogger(__name__)


def stage_options(func):
    """--stage, --set: shared by locate, run-stage and triangulate."""
    func = click.option(
        "--set",
        "settings",
        type=StageSetting(),
        multiple=True,
        help="Stage setting KIND.KEY=VALUE (repeatable), e.g. detect.confusion=0.15.",
    )(func)
    return click.option(
        "--stage",
        "choices",
        type=StageChoice(),
        multiple=True,
        help="Stage implementation KIND=NAME (repeatable), e.g. filter=argmax.",
    )(func)


def output_options(func):
    func = click.option("--plot", type=click.Path(path_type=Path), help="Write a floor-plan PNG.")(
        func
    )
    return click.option("--json", "as_json", is_flag=True, help="Print location.json.")(func)


def register(cli: click.Group) -> None:
    cli.add_command(stages_cmd)
    cli.add_command(locate_cmd)
    cli.add_command(run_stage_cmd)
    cli.add_command(triangulate_cmd)


# -- stages ----------------------------------------------------------------------------------


@click.command("stages")
@click.option("--json", "as_json", is_flag=True, help="Print every stage and setting as JSON.")
@click.option(
    "--markdown",
    is_flag=True,
    help="Print the settings reference as Markdown (what docs/settings.md holds).",
)
def stages_cmd(as_json: bool, markdown: bool) -> None:
    """List every registered stage implementation, per kind."""
    from sweeploc_cli.core.registry import stage_registry
    from sweeploc_cli.core.selection import default_stage
    from sweeploc_cli.core.stage import KINDS

    registry = stage_registry()
    rows = []
    for kind in KINDS:
        try:
            default = default_stage(registry, kind)
        except InputError:
            default = None
        for name in registry.names(kind):
            cls = registry.get(kind, name)
            rows.append(
                {
                    "kind": kind,
                    "name": name,
                    "version": cls.version,
                    "default": name == default,
                    "description": cls.description,
                    "module": cls.__module__,
                    "preference": cls.preference,
                    "family": cls.family,
                    "uses": list(cls.uses),
                    "conf": cls.default_conf,
                    "settings": [s.as_dict() for s in cls.settings],
                }
            )
    if as_json:
        emit_json({"stages": rows})
        return
    if markdown:
        from sweeploc_cli.cli.settings_reference import settings_markdown

        click.echo(settings_markdown(rows), nl=False)
        return
    table = Table(title="stage implementations (* = default)")
    for col in ("kind", "name", "v", "description", "settings"):
        table.add_column(col)
    for r in rows:
        name = f"{r['name']} *" if r["default"] else r["name"]
        table.add_row(r["kind"], name, str(r["version"]), r["description"], ", ".join(r["conf"]))
    stdout.print(table)


# -- locate ----------------------------------------------------------------------------------


@click.command("locate")
@click.argument("video", type=click.Path(path_type=Path))
@click.argument("compass", type=click.Path(path_type=Path), required=False)
@click.option("--site", type=click.Path(path_type=Path), required=True)
@stage_options
@click.option(
    "--work",
    type=click.Path(path_type=Path),
    help="Run folder for the stage artifacts (default VIDEO_STEM.sweeploc beside it).",
)
@click.option("--force", "force", multiple=True, help="Rerun this stage kind (repeatable).")
@click.option(
    "--compass-offset-s",
    type=FiniteFloat(-86400, 86400),
    default=0.0,
    show_default=True,
    help="Added to compass times to put them on the video's clock.",
)
@click.option("--prior", type=PRIOR, help="Rough position X,Y,RADIUS (m), e.g. from Wi-Fi.")
@click.option(
    "--hfov-deg",
    type=FiniteFloat(min=5, max=170),
    help="Camera field of view (default the site's camera).",
)
@click.option(
    "--build",
    is_flag=True,
    help="Build the site first if its build or the chosen detector is missing or stale.",
)
@level_option("The level the sweep was taken on (default: each level is tried, the best kept).")
@output_options
def locate_cmd(
    video,
    compass,
    site,
    level,
    choices,
    settings,
    work,
    force,
    compass_offset_s,
    prior,
    hfov_deg,
    build,
    as_json,
    plot,
) -> None:
    """Localize one sweep: VIDEO plus its COMPASS log on the floor plan of SITE.

    VIDEO may instead be a phone app's recording, which holds the video and the heading log,
    aligned by their clock: a Sensor Logger export (its zip, or the unpacked folder) or an
    OpenCamera Sensors data folder (docs/recordings.md).
    """
    from sweeploc_cli.core.registry import stage_registry
    from sweeploc_cli.core.selection import check_forced_kinds, resolve_selection
    from sweeploc_cli.core.stage import KINDS
    from sweeploc_cli.level_choice import MultiLevelSite
    from sweeploc_cli.models.recording import is_recording

    if compass is None and not is_recording(video):
        raise click.UsageError(
            "missing COMPASS: give the compass log after the video, or give a phone app's "
            "recording alone (a Sensor Logger export, an OpenCamera Sensors folder)"
        )
    if compass is not None and is_recording(video):
        raise click.UsageError(
            f"{video} is a phone app's recording, which holds its own heading log; drop COMPASS"
        )
    check_forced_kinds(force)
    registry = stage_registry()
    resolve_selection(registry, dict(choices), group_settings(settings))  # fail fast
    if build:
        from sweeploc_cli.cli.sites import build_if_needed

        build_if_needed(site, choices, registry, level)
    loaded = open_site_or_fail(site, registry, any_level=True)
    _check_plot_path(plot)
    work = work or Path(video).with_suffix(".sweeploc")
    on_levels = {}
    if isinstance(loaded, MultiLevelSite):
        if level is not None:
            loaded.levels.level(level)  # an unknown id fails before any stage runs
        on_levels = {"level": level}
    elif level is not None:
        raise InputError(f"site {site} has one level; --level {level} does not apply")
    runs = len(loaded.level_ids) if on_levels and level is None else 1
    with localizing_bar(len(KINDS) * runs) as tell:
        location = loaded.locate(
            video,
            compass,
            **on_levels,
            stages=dict(choices),
            settings=group_settings(settings),
            work=work,
            compass_offset_s=compass_offset_s,
            prior=prior,
            hfov_deg=hfov_deg,
            force=set(force),
            progress=tell,
        )
    report_location(loaded, location, as_json, plot)


def _check_plot_path(plot: Path | None) -> None:
    """Refuse an unusable --plot path before the run, not after it."""
    if plot is None:
        return
    if plot.is_dir():
        raise InputError(f"--plot {plot} is a folder; give a file name such as plan.png")
    ensure_writable_dir(plot.parent)


@contextmanager
def localizing_bar(stages: int):
    """tell(kind, status) for the pipeline, drawn as one progress bar over the stages.

    The bar appears with the first stage, so a query refused while it is being opened gives
    its one error line and no empty bar.
    """
    bar = progress_bar()
    task = None

    def tell(kind: str, status: str) -> None:
        nonlocal task
        if task is None:
            bar.start()
            task = bar.add_task("localizing", total=stages)
        bar.update(task, description=f"{kind}: {status}")
        if status != "running":
            bar.advance(task)

    try:
        yield tell
    except BaseException:
        bar.erase_on_stop()
        raise
    finally:
        if task is not None:
            bar.stop()


def report_location(site, location, as_json: bool, plot: Path | None) -> None:
    """Print the location (or its JSON), write the plot, and exit 1 when not localized."""
    if location.level is not None and hasattr(site, "levels"):  # a MultiLevelSite
        site = site.level(location.level["id"])
    if plot is not None:
        site.plot(location, plot)
    loc = location.as_dict()
    if as_json:
        emit_json(loc)
    else:
        _print_location(site.model, loc)
    if not location.success:
        stderr.print(
            f"[bold red]Error:[/] not localized: {escape(str(location.reason))}",
            highlight=False,
            soft_wrap=True,
        )
        sys.exit(1)


def landmarks_table(site, loc: dict, in_view: set[str] | None = None) -> Table:
    """location.json's landmarks as a table; `in_view`: the truth's landmarks, for a column."""
    names = {lm.id: lm.name for lm in site.landmarks}
    table = Table(title="landmarks used")
    columns = ["id", "name", "bearing (deg)", "residual (deg)", "inlier"]
    for col in columns + (["in view (truth)"] if in_view is not None else []):
        table.add_column(col)
    for lm in loc.get("landmarks", []):
        residual = lm.get("residual_deg")
        row = [
            lm["id"],
            names.get(lm["id"], ""),
            f"{lm['bearing_deg']:.1f}",
            "" if residual is None else f"{residual:+.1f}",
            "yes" if lm.get("inlier", True) else "no",
        ]
        if in_view is not None:
            row.append("yes" if lm["id"] in in_view else "[red]no[/]")
        table.add_row(*row)
    return table


def _print_location(site, loc: dict) -> None:
    if loc.get("landmarks"):
        stdout.print(landmarks_table(site, loc))
    if loc.get("success"):
        x, y = loc["xy_m"]
        extra = ""
        if loc.get("compass_bias_deg") is not None:
            extra += f", compass bias {loc['compass_bias_deg']:+.1f} deg"
        if loc.get("crb_m") is not None:
            extra += f", CRB {loc['crb_m']:.2f} m"
        spread = loc.get("uncertainty_m")
        spread = "" if spread is None else f" +- {spread:.2f} m"
        stdout.print(f"position ({x:.2f}, {y:.2f}) m{spread}{extra}")
        if loc.get("low_confidence"):
            stdout.print(f"low confidence: {loc['low_confidence_reason']}", highlight=False)
    if loc.get("level"):
        level = loc["level"]
        how = "given" if level["chosen_by"] == "given" else f"confidence {level['confidence']:.2f}"
        stdout.print(f"level {level['id']} ({level['name']}), {how}")
    t = loc["timings_s"]
    stdout.print("time: " + ", ".join(f"{k} {v:.3f} s" for k, v in t.items()))


# -- run-stage -------------------------------------------------------------------------------


@click.command("run-stage")
@click.argument("kind", type=click.Choice(["detect", "track", "identify", "filter", "locate"]))
@click.argument("run", type=click.Path(path_type=Path))
@stage_options
@click.option("--only", is_flag=True, help="Stop after KIND (do not rerun the later stages).")
@output_options
def run_stage_cmd(kind, run, choices, settings, only, as_json, plot) -> None:
    """Rerun stage KIND of the run folder RUN on its existing upstream artifacts."""
    from sweeploc_cli.core.selection import Selection
    from sweeploc_cli.core.stage import KINDS
    from sweeploc_cli.core.workspace import Workspace
    from sweeploc_cli.query import Query

    workspace = Workspace(run)
    saved = workspace.read_run()
    try:
        query = Query.from_dict(saved["query"])
        base = Selection(dict(saved["selection"]["names"]), dict(saved["selection"]["confs"]))
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(
            f"{workspace.run_json} is damaged ({type(exc).__name__}: {exc}); run `sweeploc "
            "locate` again"
        ) from None
    # every run folder `locate` writes has a video and a compass log, or a recording
    if query.recording is None and (query.video is None or query.compass is None):
        raise InputError(
            f"{workspace.run_json} is damaged (its query names no video or compass log); run "
            "`sweeploc locate` again"
        )
    site = open_site_or_fail(query.site)
    selection = site.selection(dict(choices), group_settings(settings), base=base)
    start = KINDS.index(kind)
    kinds = KINDS if not only else KINDS[: start + 1]
    ctx = site.context_for(query)
    _check_plot_path(plot)
    if only and kind != "locate":
        result = site.run_stages(
            ctx, selection, workspace, kinds=kinds, force={kind}, require_cached=KINDS[:start]
        )
        record = result.records[kind]
        summary = {
            "kind": kind,
            "impl": record.impl,
            "key": record.key[:8],
            "elapsed_s": round(record.elapsed_s, 4),
        }
        if as_json:
            emit_json(summary)
        else:
            stdout.print(f"reran {kind}={record.impl} ({record.elapsed_s:.3f} s) in {run}")
        return
    with localizing_bar(len(kinds)) as tell:
        location = site.run(
            ctx,
            selection,
            workspace,
            kinds=kinds,
            force={kind},
            require_cached=KINDS[:start],
            progress=tell,
        )
    # The new choice becomes the run's own once it has run: a failed rerun leaves run.json as is.
    if not only:
        workspace.write_run({"query": saved["query"], "selection": vars(selection)})
    report_location(site, location, as_json, plot)


# -- triangulate -----------------------------------------------------------------------------


@click.command("triangulate")
@click.argument("observations", type=click.Path(path_type=Path))
@click.option("--site", type=click.Path(path_type=Path), required=True)
@stage_options
@click.option("--prior", type=PRIOR, help="Rough position X,Y,RADIUS (m).")
@level_option("The level of a site with several levels the observations are on.")
@output_options
def triangulate_cmd(observations, site, choices, settings, prior, level, as_json, plot) -> None:
    """Run filter and locate alone on landmark observations from your own recogniser."""
    from sweeploc_cli.stagekit.observations import read_observations

    loaded = open_site_or_fail(site, level=level)
    identify = read_observations(observations, loaded.landmark_ids)
    selection_check = {"stages": dict(choices), "settings": group_settings(settings)}
    loaded.selection(**selection_check, kinds=("filter", "locate"))  # fail fast
    if prior is not None:
        from sweeploc_cli.core.context import Prior
        from sweeploc_cli.query import check_prior

        check_prior(loaded.model, Prior(*prior))
    _check_plot_path(plot)
    location = loaded.triangulate(identify, **selection_check, prior=prior)
    report_location(loaded, location, as_json, plot)
