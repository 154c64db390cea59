"""The Python API: one way in for the CLI, `eval`, the server and users (docs/python-api.md).

    import sweeploc_cli.api as sweeploc

    site = sweeploc.open_site("site_packs/food_plaza")    # loads the site and its build once
    where = site.locate("sweep.mp4", "compass.csv")      # detectors stay loaded for the next
    print(where.xy_m, where.uncertainty_m)

`open_site` reads the site pack and its build; the `Site` keeps them, and the detectors its
stages load, in memory for every later query. `build_site` and `evaluate` are the offline
commands.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from sweeploc_cli import site_runtime
from sweeploc_cli.core.context import Prior
from sweeploc_cli.core.registry import StageRegistry
from sweeploc_cli.level_choice import MultiLevelSite, open_any_site
from sweeploc_cli.models import site as site_model
from sweeploc_cli.site_runtime import Location, PathLike, Settings, Site, Stages

__all__ = [
    "Location",
    "Site",
    "MultiLevelSite",
    "open_site",
    "load_site_pack",
    "clip_duration_s",
    "build_site",
    "evaluate",
    "Prior",
]


# -- looking before opening --------------------------------------------------------------------


def open_site(
    path: PathLike, registry: StageRegistry | None = None, *, level: str | None = None
) -> Site | MultiLevelSite:
    """A site opened for queries: its `Site` (pack and build loaded), or for a site with
    several levels its `MultiLevelSite`, whose `locate` tries each level and keeps the best
    (`level`: open that level's `Site` alone). registry: the stages to use (default: every
    installed plugin's)."""
    if level is not None:
        from sweeploc_cli.models.levels import level_folder

        return site_runtime.open_site(level_folder(path, level), registry)
    return open_any_site(path, registry)


def load_site_pack(path: PathLike) -> site_model.Site:
    """The site pack alone (site.json, checked), without its build: what a server lists."""
    return site_model.load_site(path)


def clip_duration_s(video: PathLike) -> float:
    """The time of a video's last frame, from its container (nothing is decoded but the
    first frame); an InputError for a file that is not a readable video."""
    from sweeploc_cli.models.video_source import VideoSource

    return VideoSource(video).last_frame_s


# -- offline ---------------------------------------------------------------------------------


def build_site(
    path: PathLike,
    *,
    sweeps: int | None = None,
    grid_step_m: float | None = None,
    detectors: Iterable[str] | None = None,
    survey_per_landmark: int | None = None,
    seed: int = 0,
    force: bool = False,
    progress: Any = None,
    level: str | None = None,
) -> dict[str, Any]:
    """Build (or find up to date) the site's tables, survey and detectors; a summary. A site
    with several levels builds each (or `level`), {"levels": {id: summary}}.

    detectors: the families to train or index (default all: cnn and sift; () for none).
    progress: a `sitebuild.progress.BuildReporter` (the CLI's draws rich bars), or None.
    """
    from sweeploc_cli.models.levels import level_folders
    from sweeploc_cli.sitebuild.run import build_everything

    summaries = {
        None if lv is None else lv.id: build_everything(
            site_model.load_site(folder),
            sweeps=sweeps,
            grid_step_m=grid_step_m,
            detectors=detectors,
            survey_per_landmark=survey_per_landmark,
            seed=seed,
            force=force,
            progress=progress,
        )
        for lv, folder in level_folders(path, level)
    }
    return summaries[None] if None in summaries else {"levels": summaries}


def evaluate(
    dataset: PathLike,
    site: PathLike,
    *,
    variants: Iterable[str] = (),
    paper: bool = False,
    stages: Stages | None = None,
    settings: Settings | None = None,
    jobs: int = 1,
    report_dir: PathLike | None = None,
    plots: str = "cdf",
    limit: int | None = None,
    progress: Callable[[str, dict], None] | None = None,
    scheduler: str | None = None,
    level: str | None = None,
) -> dict[str, Any]:
    """Run every query of a data set through each variant; report.json's dict (also written
    to `report_dir`, default eval-DATASET_NAME/). Variants are `NAME:KIND=IMPL,...` specs as
    for `sweeploc eval --variant`; a bad one is listed in `skipped_variants`. scheduler: a
    Dask scheduler's address, whose workers run the queries (docs/scale.md). level: run a
    site with several levels on this one only (default every level, the best kept)."""
    from sweeploc_cli.evaluate.session import run_evaluation

    return run_evaluation(
        Path(dataset),
        Path(site),
        variant_specs=list(variants),
        paper=paper,
        choices=dict(stages or {}),
        settings={kind: dict(conf) for kind, conf in (settings or {}).items()},
        jobs=jobs,
        report_dir=None if report_dir is None else Path(report_dir),
        plots=plots,
        limit=limit,
        progress=progress,
        scheduler=scheduler,
        level=level,
    )
