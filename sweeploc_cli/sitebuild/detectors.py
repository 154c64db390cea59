"""build-site's vision products: the survey photos and the trained or indexed detectors.

Inside a site build folder (see sitebuild/tables.py):

    survey-<key8>/          the rendered survey (when the site pack has no SITE/survey/)
    detectors/<family>/     detector.json (written last) and the family's files

A detector is cached by its key: sha256 of the family, its DETECTOR_VERSION, its build
parameters, the site's content hash and the survey's digest (annotations and photos), so a
new survey or an edited site retrains it and an unchanged one is reused.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from sweeploc_cli import __version__
from sweeploc_cli.core.store import ProductKind, ProductStore, publish, staging_folder
from sweeploc_cli.errors import InputError
from sweeploc_cli.models.site import Site

DETECTOR_SCHEMA = "sweeploc.detector"
DETECTOR_SCHEMA_VERSION = 1
DETECTOR_MANIFEST = "detector.json"
DETECTORS = ProductStore(
    ProductKind(DETECTOR_SCHEMA, DETECTOR_SCHEMA_VERSION, DETECTOR_MANIFEST, "rebuild the site")
)
SITE_SURVEY_FOLDER = "survey"  # a venue's own survey photos: SITE/survey/annotations.json
DEFAULT_SURVEY_PER_LANDMARK = 15  # the paper took about 15 photos per landmark


@dataclass(frozen=True)
class DetectorInfo:
    """A built detector as the detect stages find it."""

    family: str
    folder: Path
    key: str
    manifest: dict


def own_survey(site: Site) -> Path | None:
    """The survey the site pack supplies, if any."""
    folder = Path(site.folder) / SITE_SURVEY_FOLDER
    return folder if (folder / "annotations.json").is_file() else None


def ensure_survey(
    site: Site, site_hash: str, build_folder: Path, per_landmark: int, seed: int, progress=None
) -> tuple[Path, bool]:
    """(survey folder, rendered now): the site's own survey, or one rendered into the build."""
    own = own_survey(site)
    if own is not None:
        from sweeploc_cli.vision.survey_check import check_survey

        report = check_survey(own, [lm.id for lm in site.landmarks])
        if report.errors:
            more = f" (and {len(report.errors) - 1} more)" if len(report.errors) > 1 else ""
            raise InputError(
                f"survey {own}: {report.errors[0]}{more}; run `sweeploc check-survey {site.folder}`"
            )
        return own, False
    from sweeploc_cli.sim.survey import SURVEY_RENDERER_VERSION, survey_site

    # The renderer's version is in the key: a survey it would now render otherwise is stale.
    spec = json.dumps([site_hash, int(per_landmark), int(seed), SURVEY_RENDERER_VERSION])
    folder = build_folder / f"survey-{hashlib.sha256(spec.encode()).hexdigest()[:8]}"
    if (folder / "annotations.json").is_file():
        return folder, False

    with staging_folder(folder) as staging:
        survey_site(site, staging / "out", per_landmark, seed, progress=progress)
        os.chmod(staging / "out", 0o755)
        publish(staging / "out", folder)
    for old in build_folder.glob("survey-*"):
        if old != folder:
            shutil.rmtree(old, ignore_errors=True)
    return folder, True


def detector_params(family_module, seed: int) -> dict:
    return {**family_module.DEFAULT_PARAMS, "seed": int(seed)}


def detector_key(family: str, version: int, params: dict, site_hash: str, survey_digest: str):
    spec = json.dumps([family, version, params, site_hash, survey_digest], sort_keys=True)
    return hashlib.sha256(spec.encode()).hexdigest()


def build_detector(
    site: Site,
    site_hash: str,
    family: str,
    survey,
    build_folder: Path,
    seed: int = 0,
    force: bool = False,
    progress=None,
) -> tuple[DetectorInfo, bool]:
    """Train or index detector `family` from `survey` (a SurveyData); (info, reused)."""
    from sweeploc_cli.vision.detector import NullProgress
    from sweeploc_cli.vision.detector import family as family_module

    module = family_module(family)
    params = detector_params(module, seed)
    key = detector_key(family, module.DETECTOR_VERSION, params, site_hash, survey.digest)
    target = build_folder / "detectors" / family
    current = read_detector(target)
    if current is not None and current.key == key and not force:
        return current, True
    # Training threads that spin while waiting collapse about 10x when another job shares
    # the cores; passive waiting costs nothing when idle. Only effective before torch loads.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    started = time.perf_counter()

    def fill(staging: Path) -> dict:
        metrics = module.build(site, survey, staging, params, progress or NullProgress())
        return {
            "generator": f"sweeploc {__version__} build-site",
            "family": family,
            "version": module.DETECTOR_VERSION,
            "key": key,
            "site_hash": site_hash,
            "survey": str(survey.folder),
            "survey_digest": survey.digest,
            "survey_photos": len(survey.images),
            "landmark_ids": list(survey.landmark_ids),
            "params": params,
            "metrics": metrics,
            "elapsed_s": round(time.perf_counter() - started, 2),
        }

    manifest = DETECTORS.write(target, fill)
    return DetectorInfo(family, target, key, manifest), False


def read_detector(folder: Path) -> DetectorInfo | None:
    """The detector built in `folder`, or None when there is no complete one."""
    manifest = DETECTORS.read_manifest(folder)
    if manifest is None:
        return None
    return DetectorInfo(str(manifest.get("family")), folder, str(manifest.get("key")), manifest)


def built_detectors(build_folder: Path, site_hash: str) -> dict[str, DetectorInfo]:
    """The detectors under build_folder/detectors that were built for this site content."""
    found = {}
    for folder in sorted((build_folder / "detectors").glob("*")):
        if folder.name.startswith("."):  # a staging folder (.partial-*), complete or not
            continue
        info = read_detector(folder)
        if info is not None and info.manifest.get("site_hash") == site_hash:
            found[info.family] = info
    return found


def current_detector(site: Site, build, family: str) -> DetectorInfo:
    """The built detector `family` of `build`, checked against the site's own survey.

    Raises an InputError saying which build-site command makes it when it is missing or stale.
    """
    from sweeploc_cli.vision.detector import family as family_module

    rebuild = f"sweeploc build-site {site.folder} --detector {family}"
    info = (build.detectors or {}).get(family)
    if info is None:
        raise InputError(f"site {site.name} has no {family} detector; run `{rebuild}`")
    module = family_module(family)
    if info.manifest.get("version") != module.DETECTOR_VERSION:
        raise InputError(
            f"the {family} detector of site {site.name} is from an older sweeploc; run `{rebuild}`"
        )
    if info.manifest.get("landmark_ids") != list(build.landmark_ids):
        raise InputError(
            f"the {family} detector of site {site.name} was built for other landmarks; "
            f"run `{rebuild}`"
        )
    own = own_survey(site)
    if own is not None:
        from sweeploc_cli.vision.survey_data import SurveyData

        if SurveyData.load(own, build.landmark_ids).digest != info.manifest.get("survey_digest"):
            raise InputError(
                f"the survey of site {site.name} changed since the {family} detector was "
                f"built; run `{rebuild}`"
            )
    return info
