"""Commands of the localization pipeline: stages, build-site, locate, run-stage, triangulate."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import click
from rich.table import Table

from sweeploc_cli.cli.common import (
    PRIOR,
    StageChoice,
    StageSetting,
    emit_json,
    group_settings,
    load_site_or_fail,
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
    cli.add_command(build_site_cmd)
    cli.add_command(locate_cmd)
    cli.add_command(run_stage_cmd)
    cli.add_command(triangulate_cmd)


# -- stages ----------------------------------------------------------------------------------


@click.command("stages")
@click.option("--json", "as_json", is_flag=True)
def stages_cmd(as_json: bool) -> None:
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
    table = Table(title="stage implementations (* = default)")
    for col in ("kind", "name", "v", "description", "settings"):
        table.add_column(col)
    for r in rows:
        name = f"{r['name']} *" if r["default"] else r["name"]
        table.add_row(r["kind"], name, str(r["version"]), r["description"], ", ".join(r["conf"]))
    stdout.print(table)


# -- build-site ------------------------------------------------------------------------------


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
    type=click.FloatRange(min=0.1, max=5),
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
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--force", is_flag=True, help="Rebuild even if a current build exists.")
@click.option("--json", "as_json", is_flag=True)
def build_site_cmd(
    site, sweeps, grid_step_m, detector, survey_per_landmark, seed, force, as_json
) -> None:
    """Build a site: HMM transitions, visibility tables, survey and detectors (all cached)."""
    from sweeploc_cli.sitebuild.tables import build_site, build_vision
    from sweeploc_cli.vision.detector import FAMILIES

    loaded = load_site_or_fail(site)
    families = {"all": list(FAMILIES), "none": []}.get(detector, [detector])
    with progress_bar() as bar:
        report = _step_reporter(bar)
        folder, reused = build_site(loaded, None, sweeps, grid_step_m, seed, force, report)
        survey_advance = _survey_reporter(bar, survey_per_landmark * len(loaded.landmarks))
        detectors = build_vision(
            loaded, folder, families, survey_per_landmark, seed, force,
            _RichBuildProgress(bar), survey_advance,
        )  # fmt: skip
    summary = {
        "site": loaded.name,
        "build": str(folder),
        "reused": reused,
        "sweeps": sweeps,
        "detectors": detectors,
    }
    if as_json:
        emit_json(summary)
        return
    verb = "up to date" if reused else "built"
    stdout.print(f"site {loaded.name} {verb}: {folder}")
    for d in detectors:
        how = "up to date" if d["reused"] else f"built in {d['elapsed_s']:.0f} s"
        stdout.print(f"detector {d['detector']} {how}: {d['folder']}")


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


# -- locate ----------------------------------------------------------------------------------


@click.command("locate")
@click.argument("video", type=click.Path(path_type=Path))
@click.argument("compass", type=click.Path(path_type=Path))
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
    type=click.FloatRange(-86400, 86400),
    default=0.0,
    show_default=True,
    help="Added to compass times to put them on the video's clock.",
)
@click.option("--prior", type=PRIOR, help="Rough position X,Y,RADIUS (m), e.g. from Wi-Fi.")
@click.option(
    "--hfov-deg",
    type=click.FloatRange(min=5, max=170),
    help="Camera field of view (default the site's camera).",
)
@click.option(
    "--build",
    is_flag=True,
    help="Build the site first if its build or the chosen detector is missing or stale.",
)
@output_options
def locate_cmd(
    video,
    compass,
    site,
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
    """Localize one sweep: VIDEO plus its COMPASS log on the floor plan of SITE."""
    from sweeploc_cli.core.context import Prior
    from sweeploc_cli.core.pipeline import check_stage_inputs
    from sweeploc_cli.core.registry import stage_registry
    from sweeploc_cli.core.selection import resolve_selection
    from sweeploc_cli.core.stage import KINDS
    from sweeploc_cli.core.workspace import Workspace
    from sweeploc_cli.query import Query, open_context

    for kind in force:
        if kind not in KINDS:
            raise InputError(f"--force {kind}: unknown stage kind; choose from {', '.join(KINDS)}")
    registry = stage_registry()
    resolve_selection(registry, dict(choices), group_settings(settings))  # fail fast
    query = Query(
        site, video, compass, compass_offset_s, Prior(*prior) if prior else None, hfov_deg
    )
    if build:
        build_if_needed(site, choices, registry)
    ctx = open_context(query)
    selection = resolve_selection(
        registry, dict(choices), group_settings(settings), build=ctx.build
    )
    check_stage_inputs(ctx, selection, registry)
    _check_plot_path(plot)
    workspace = Workspace(work or Path(video).with_suffix(".sweeploc"))
    ensure_writable_dir(workspace.root)
    _check_workspace(workspace, query)
    run = {"query": query.as_dict(), "selection": vars(selection)}
    _run_and_report(
        ctx, selection, workspace, registry, KINDS, set(force), (), as_json, plot, save_run=run
    )


def build_if_needed(site: Path, choices, registry) -> None:
    """`locate --build`: what `build-site` would do for the detector the query will use."""
    from sweeploc_cli.core.selection import default_stage
    from sweeploc_cli.sitebuild.detectors import DEFAULT_SURVEY_PER_LANDMARK
    from sweeploc_cli.sitebuild.tables import build_site, build_vision, find_site_build

    loaded = load_site_or_fail(site)
    # Without a build, the default is the most preferred detector: the one to build.
    name = dict(choices).get("detect") or default_stage(registry, "detect")
    family = registry.get("detect", name).family
    with progress_bar() as bar:
        report = _step_reporter(bar)
        folder, _ = find_site_build(loaded)  # a current build is kept, whatever its --sweeps
        if folder is None:
            folder, _ = build_site(loaded, progress=report)
        if family:
            total = DEFAULT_SURVEY_PER_LANDMARK * len(loaded.landmarks)
            build_vision(
                loaded, folder, [family], DEFAULT_SURVEY_PER_LANDMARK,
                progress=_RichBuildProgress(bar),
                survey_progress=_survey_reporter(bar, total),
            )  # fmt: skip


def _check_plot_path(plot: Path | None) -> None:
    """Refuse an unusable --plot path before the run, not after it."""
    if plot is None:
        return
    if plot.is_dir():
        raise InputError(f"--plot {plot} is a folder; give a file name such as plan.png")
    ensure_writable_dir(plot.parent)


def _check_workspace(workspace, query) -> None:
    """A run folder belongs to one query; refuse to mix another's artifacts into it."""
    from sweeploc_cli.query import Query

    if not workspace.run_json.exists():
        return
    try:
        previous = Query.from_dict(workspace.read_run()["query"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(
            f"{workspace.run_json} is damaged ({type(exc).__name__}: {exc}); delete the run "
            "folder or choose another --work"
        ) from None
    if previous.video and query.video and Path(previous.video) != Path(query.video).resolve():
        raise InputError(
            f"run folder {workspace.root} belongs to {previous.video}; choose another --work"
        )


def _run_and_report(
    ctx,
    selection,
    workspace,
    registry,
    kinds,
    force,
    require_cached,
    as_json,
    plot,
    upstream=None,
    save_run=None,
) -> None:
    """Run the stages, save run.json only once they succeeded, and report the location."""
    from sweeploc_cli.core.files import write_json_atomic
    from sweeploc_cli.core.pipeline import run_pipeline

    with progress_bar() as bar:
        task = bar.add_task("localizing", total=len(kinds))

        def tell(kind, status):
            bar.update(task, description=f"{kind}: {status}")
            if status != "running":
                bar.advance(task)

        result = run_pipeline(
            ctx, selection, workspace, registry, kinds, force, require_cached, upstream, tell
        )
    if save_run is not None:
        workspace.write_run(save_run)
    location = dict(result.artifacts["locate"].data)
    location["timings_s"] = result.timings()
    location["stages"] = {
        k: {"impl": r.impl, "key": r.key[:8], "cached": r.cached} for k, r in result.records.items()
    }
    if workspace is not None:
        write_json_atomic(workspace.location_json, location)
    if plot is not None:
        from sweeploc_cli.plot import plot_location

        plot_location(ctx, result.artifacts, location, plot)
    if as_json:
        emit_json(location)
    else:
        _print_location(ctx, location)
    if not location.get("success"):
        stderr.print(
            f"[bold red]Error:[/] not localized: {location.get('reason')}",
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


def _print_location(ctx, loc: dict) -> None:
    if loc.get("landmarks"):
        stdout.print(landmarks_table(ctx.site, loc))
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
    from sweeploc_cli.core.registry import stage_registry
    from sweeploc_cli.core.selection import Selection, resolve_selection
    from sweeploc_cli.core.stage import KINDS
    from sweeploc_cli.core.workspace import Workspace
    from sweeploc_cli.query import Query, open_context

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
    registry = stage_registry()
    selection = resolve_selection(registry, dict(choices), group_settings(settings), base)
    start = KINDS.index(kind)
    kinds = KINDS if not only else KINDS[: start + 1]
    ctx = open_context(query)
    _check_plot_path(plot)
    if only and kind != "locate":
        from sweeploc_cli.core.pipeline import run_pipeline

        result = run_pipeline(
            ctx, selection, workspace, registry, kinds, {kind}, set(KINDS[:start])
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
    # The new choice becomes the run's own once it has run: a failed rerun leaves run.json as is.
    save_run = None if only else {"query": saved["query"], "selection": vars(selection)}
    _run_and_report(
        ctx,
        selection,
        workspace,
        registry,
        kinds,
        {kind},
        set(KINDS[:start]),
        as_json,
        plot,
        save_run=save_run,
    )


# -- triangulate -----------------------------------------------------------------------------


@click.command("triangulate")
@click.argument("observations", type=click.Path(path_type=Path))
@click.option("--site", type=click.Path(path_type=Path), required=True)
@stage_options
@click.option("--prior", type=PRIOR, help="Rough position X,Y,RADIUS (m).")
@output_options
def triangulate_cmd(observations, site, choices, settings, prior, as_json, plot) -> None:
    """Run filter and locate alone on landmark observations from your own recogniser."""
    from sweeploc_cli.core.context import Prior, StageContext
    from sweeploc_cli.core.registry import stage_registry
    from sweeploc_cli.core.selection import resolve_selection
    from sweeploc_cli.models.observations import read_observations
    from sweeploc_cli.query import check_prior
    from sweeploc_cli.sitebuild.tables import load_site_build

    loaded = load_site_or_fail(site)
    build = load_site_build(loaded)
    identify = read_observations(observations, build.landmark_ids)
    registry = stage_registry()
    kinds = ("filter", "locate")
    selection = resolve_selection(registry, dict(choices), group_settings(settings), kinds=kinds)
    ctx = StageContext(site=loaded, build=build, prior=Prior(*prior) if prior else None)
    if ctx.prior is not None:
        check_prior(loaded, ctx.prior)
    _check_plot_path(plot)
    _run_and_report(
        ctx,
        selection,
        None,
        registry,
        kinds,
        set(),
        (),
        as_json,
        plot,
        upstream={"identify": identify},
    )
