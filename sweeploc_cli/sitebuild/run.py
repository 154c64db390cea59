"""build-site as one call: the tables, then the survey and the detectors, each cached.

What `sweeploc build-site`, `locate --build`, `demo` and `api.build_site` share.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sweeploc_cli.errors import InputError
from sweeploc_cli.models.site import Site
from sweeploc_cli.sitebuild.detectors import (
    DEFAULT_SURVEY_PER_LANDMARK,
    build_detector,
    ensure_survey,
)
from sweeploc_cli.sitebuild.tables import (
    DEFAULT_GRID_STEP_M,
    DEFAULT_SEED,
    DEFAULT_SWEEPS,
    build_lock,
    build_site,
    find_site_build,
    remove_build_leftovers,
    site_content_hash,
)

log = logging.getLogger(__name__)


@dataclass
class BuildReporter:
    """Where a build reports its progress; every part is optional.

    tables(step, done, total) for the visibility grid and the simulated sweeps; survey(k) as
    k more survey photos are rendered; detectors: a vision.detector.BuildProgress.
    """

    tables: Callable[[str, int, int], None] | None = None
    survey: Callable[[int], None] | None = None
    detectors: Any = None


def build_everything(
    site: Site,
    *,
    sweeps: int | None = None,
    grid_step_m: float | None = None,
    detectors: Iterable[str] | None = None,
    survey_per_landmark: int | None = None,
    seed: int = DEFAULT_SEED,
    force: bool = False,
    keep_current: bool = False,
    progress: BuildReporter | None = None,
    lock_wait_s: float | None = None,
) -> dict[str, Any]:
    """Build the site's products; a summary (what `build-site --json` prints).

    keep_current: a current build is kept whatever parameters it was made with (what
    `locate --build` wants: a build, not a particular one). The whole build holds the site's
    build lock (tables.build_lock): a concurrent build of the same site, from any command,
    waits for this one (up to lock_wait_s, default tables.BUILD_LOCK_WAIT_S) and then finds
    it up to date.
    """
    from sweeploc_cli.vision.detector import FAMILIES, build_unavailable

    progress = progress or BuildReporter()
    if detectors is None:  # all that this install can build: without torch, no cnn
        families = []
        for name in FAMILIES:
            why = build_unavailable(name)
            if why:
                log.warning("skipping the %s detector: %s", name, why)
            else:
                families.append(name)
    else:
        families = list(detectors)
        for name in families:
            why = build_unavailable(name)
            if why:
                raise InputError(why)
    sweeps = DEFAULT_SWEEPS if sweeps is None else sweeps
    grid_step_m = DEFAULT_GRID_STEP_M if grid_step_m is None else grid_step_m
    per_landmark = survey_per_landmark or DEFAULT_SURVEY_PER_LANDMARK
    with build_lock(site, wait_s=lock_wait_s):
        folder, reused = (find_site_build(site)[0], True) if keep_current else (None, False)
        if folder is None:
            folder, reused = build_site(
                site, None, sweeps, grid_step_m, seed, force, progress.tables
            )
        summaries = build_vision(
            site, folder, families, per_landmark, seed, force, progress.detectors, progress.survey
        )
    return {
        "site": site.name,
        "build": str(folder),
        "reused": reused,
        "sweeps": sweeps,
        "detectors": summaries,
    }


def build_vision(
    site: Site,
    folder: Path,
    detectors: list[str],
    survey_per_landmark: int,
    seed: int = DEFAULT_SEED,
    force: bool = False,
    progress=None,
    survey_progress=None,
) -> list[dict]:
    """Render the survey if the site has none, then train or index each detector (cached).

    progress: a vision.detector.BuildProgress; survey_progress(k) advances the photo count.
    Returns one summary per detector. Holds the build lock of `folder` (tables.build_lock).
    """
    if not detectors:
        return []
    with build_lock(site, folder):
        remove_build_leftovers(folder)
        return _build_vision_locked(
            site, folder, detectors, survey_per_landmark, seed, force, progress, survey_progress
        )


def _build_vision_locked(
    site: Site,
    folder: Path,
    detectors: list[str],
    survey_per_landmark: int,
    seed: int,
    force: bool,
    progress: Any,
    survey_progress: Callable[[int], None] | None,
) -> list[dict]:
    from sweeploc_cli.vision.survey_data import SurveyData

    site_hash = site_content_hash(site)
    survey_folder, rendered = ensure_survey(
        site, site_hash, folder, survey_per_landmark, seed, survey_progress
    )
    survey = SurveyData.load(survey_folder, [lm.id for lm in site.landmarks])
    summaries = []
    for name in detectors:
        info, reused = build_detector(site, site_hash, name, survey, folder, seed, force, progress)
        summaries.append(
            {
                "detector": name,
                "folder": str(info.folder),
                "reused": reused,
                "elapsed_s": info.manifest.get("elapsed_s"),
                "survey": str(survey_folder),
                "survey_rendered": rendered,
                "metrics": info.manifest.get("metrics", {}),
            }
        )
    return summaries
