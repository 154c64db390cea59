"""The baselines' image databases, built once per site from its survey and cached as NPZ.

Both baselines use 9 training photos per landmark drawn at random (seeded) from the survey,
as paper 7.1 did "before augmentation". Sextant's database keeps SIFT features of the target
board's annotated box (grown by a margin) and marks 3 benchmark photos per landmark
(benchmark_selection.py); MoVIPS's keeps features of every whole training photo with its
geo-tagged viewpoint. training_set.py computes the contents; this module decides when to
build and where the result lives:

    BUILD/baselines/<name>-<key8>.npz   (allow_pickle=False, written atomically)

keyed by sha256 of (name, DATABASE_VERSION, params, the site's content hash, the survey's
annotations.json), so a new survey or an edited site rebuilds it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sweeploc_cli.baselines.features import Features
from sweeploc_cli.core.files import write_npz_atomic
from sweeploc_cli.errors import InputError

log = logging.getLogger(__name__)

DATABASE_VERSION = 1
SURVEY_PER_LANDMARK = 15  # the survey build-site renders (paper 7.1: about 15 per landmark)
SURVEY_SEED = 0

SEXTANT_PARAMS = {
    "per_landmark": 9,  # training photos per landmark (paper 7.1, after Sextant)
    "benchmarks": 3,  # benchmark photos per landmark kept for matching
    "seed": 0,
    "box_margin": 0.25,  # the board's box is grown by this share of its size per side
    "min_height_px": 64,  # small boards are upscaled to this height before SIFT
    "max_features": 300,
    "contrast": 0.04,  # SIFT's contrast threshold (OpenCV's default suits the sharp photos)
    "ratio": 0.8,
}
MOVIPS_PARAMS = {
    "per_landmark": 9,
    "seed": 0,
    "max_features": 500,  # per whole photo; the strongest by SIFT response
}
DEFAULT_PARAMS = {"sextant": SEXTANT_PARAMS, "movips": MOVIPS_PARAMS}


@dataclass
class ImageDatabase:
    """Training photos and their SIFT features; image arrays are indexed by photo."""

    name: str
    key: str
    landmark_ids: list[str]
    descriptors: np.ndarray  # (M, 128) uint8
    keypoints_xy: np.ndarray  # (M, 2) float32, px of the photo
    image_start: np.ndarray  # (I + 1,) int64: photo i owns descriptors [start[i], start[i+1])
    image_landmark: np.ndarray  # (I,) int32: the landmark the photo was aimed at (site order)
    image_id: np.ndarray  # (I,) int32: the COCO image id
    image_file: np.ndarray  # (I,) str: file name inside the survey folder
    focal_px: np.ndarray  # (I,) float32: the photo's focal length in pixels
    viewpoint_xy: np.ndarray  # (I, 2) float64: where it was taken (NaN when not recorded)
    benchmark: np.ndarray  # (I,) bool: used for matching (Sextant's 3 of 9; all for MoVIPS)
    box_image: np.ndarray  # (B,) int32: every annotated board of the training photos ...
    box_xywh: np.ndarray  # (B, 4) float32
    box_landmark: np.ndarray  # (B,) int32
    meta: dict = field(default_factory=dict)
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def image_count(self) -> int:
        return len(self.image_landmark)

    def features(self, i: int) -> Features:
        a, b = int(self.image_start[i]), int(self.image_start[i + 1])
        return Features(self.keypoints_xy[a:b], self.descriptors[a:b])

    def image_of_descriptor(self) -> np.ndarray:
        if "image_of" not in self._cache:
            counts = np.diff(self.image_start)
            self._cache["image_of"] = np.repeat(np.arange(self.image_count), counts)
        return self._cache["image_of"]

    def boxes_of(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        keep = self.box_image == i
        return self.box_xywh[keep], self.box_landmark[keep]

    def index(self):
        """The descriptor index over the benchmark photos (built once per process)."""
        if "index" not in self._cache:
            from sweeploc_cli.baselines.descriptor_index import DescriptorIndex

            rows = np.flatnonzero(self.benchmark[self.image_of_descriptor()])
            self._cache["index_rows"] = rows
            self._cache["index"] = DescriptorIndex(self.descriptors[rows])
        return self._cache["index"], self._cache["index_rows"]


# -- where the survey and the database are ------------------------------------------------------


def survey_source(site, build) -> tuple[Path, str]:
    """(survey folder, sha256 of annotations.json): the site's own survey or the rendered one."""
    from sweeploc_cli.sitebuild.detectors import ensure_survey

    folder, rendered = ensure_survey(
        site, build.site_hash, Path(build.folder), SURVEY_PER_LANDMARK, SURVEY_SEED
    )
    if rendered:
        log.info("rendered the survey of %s into %s", site.name, folder)
    try:
        raw = (Path(folder) / "annotations.json").read_bytes()
    except OSError as exc:
        raise InputError(f"survey {folder}: cannot read annotations.json ({exc})") from None
    return Path(folder), hashlib.sha256(raw).hexdigest()


def database_params(name: str, overrides: dict | None = None) -> dict:
    if name not in DEFAULT_PARAMS:
        raise ValueError(f"unknown baseline database {name!r}")
    params = dict(DEFAULT_PARAMS[name])
    for key, value in (overrides or {}).items():
        if key in params:
            params[key] = type(params[key])(value)
    return params


def database_key(name: str, params: dict, site_hash: str, annotations_digest: str) -> str:
    spec = json.dumps(
        [name, DATABASE_VERSION, params, site_hash, annotations_digest], sort_keys=True
    )
    return hashlib.sha256(spec.encode()).hexdigest()


def database_path(build, name: str, key: str) -> Path:
    return Path(build.folder) / "baselines" / f"{name}-{key[:8]}.npz"


# -- building ---------------------------------------------------------------------------------

_LOADED: dict[Path, ImageDatabase] = {}  # per process: eval's workers load each database once


@dataclass(frozen=True)
class DatabaseIdentity:
    """What a database is built from and where it lives (no photo is read to know this)."""

    name: str
    params: dict
    survey_folder: Path
    key: str
    path: Path


def database_identity(name: str, site, build, overrides: dict | None = None) -> DatabaseIdentity:
    if build is None:
        raise InputError("the baselines need the site build; run `sweeploc build-site SITE` first")
    params = database_params(name, overrides)
    folder, digest = survey_source(site, build)
    key = database_key(name, params, build.site_hash, digest)
    return DatabaseIdentity(name, params, folder, key, database_path(build, name, key))


def ensure_database(name: str, site, build, overrides: dict | None = None) -> ImageDatabase:
    """The database `name` for this site: from this process, from its NPZ, or built now."""
    identity = database_identity(name, site, build, overrides)
    params, folder, key, path = identity.params, identity.survey_folder, identity.key, identity.path
    if path in _LOADED:
        return _LOADED[path]
    if not path.is_file():
        build_database(name, site, build, params, folder, key, path)
    database = load_database(path)
    _LOADED[path] = database
    return database


def build_database(name, site, build, params, survey_folder, key, path) -> Path:
    """Compute the database and write it atomically to `path`; returns path."""
    from sweeploc_cli.baselines.training_set import (
        no_viewpoints_message,
        photo_features,
        sextant_benchmarks,
        stack_arrays,
        training_photos,
        viewpoint_xy,
    )
    from sweeploc_cli.vision.survey_data import SurveyData

    started = time.perf_counter()
    landmark_ids = list(build.landmark_ids)
    survey = SurveyData.load(survey_folder, landmark_ids)
    photos = training_photos(survey, int(params["per_landmark"]), int(params["seed"]))
    if not photos:
        raise InputError(f"survey {survey_folder} has no photo with an annotated target board")
    log.info(
        "building the %s image database from %d survey photos of %s (once per survey)",
        name,
        len(photos),
        survey_folder,
    )
    if name == "movips":
        missing = [p for _, p, _ in photos if not viewpoint_xy(p.viewpoint)]
        if missing:
            raise InputError(no_viewpoints_message(survey_folder))
    features = [photo_features(name, params, photo, box) for _, photo, box in photos]
    landmarks = np.array([k for k, _, _ in photos], np.int32)
    arrays = stack_arrays(photos, features, landmarks, site, Path(survey_folder))
    if name == "sextant":
        arrays["benchmark"] = sextant_benchmarks(arrays, landmarks, params)
    else:
        arrays["benchmark"] = np.ones(len(photos), bool)
    meta = {
        "schema": "sweeploc.baseline_database",
        "schema_version": DATABASE_VERSION,
        "name": name,
        "key": key,
        "params": params,
        "site_hash": build.site_hash,
        "survey": str(survey_folder),
        "landmark_ids": landmark_ids,
        "elapsed_s": round(time.perf_counter() - started, 3),
    }
    arrays["meta_json"] = np.array(json.dumps(meta))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_npz_atomic(path, arrays, compressed=False)  # read at every query: load fast
    _remove_outdated(path, name, params)
    log.debug("built the %s image database in %.1f s: %s", name, meta["elapsed_s"], path)
    return path


def _remove_outdated(path: Path, name: str, params: dict) -> None:
    """Delete this database's predecessors: same name and parameters, older site or survey.

    Databases with other parameters stay (another variant may be using them right now).
    """
    for old in path.parent.glob(f"{name}-*.npz"):
        if old == path:
            continue
        try:
            with np.load(old, allow_pickle=False) as npz:
                meta = json.loads(str(npz["meta_json"]))
        except (OSError, ValueError, KeyError):
            continue
        if meta.get("params") == params:
            old.unlink(missing_ok=True)


# -- reading ----------------------------------------------------------------------------------


def load_database(path: Path) -> ImageDatabase:
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        meta = json.loads(str(arrays.pop("meta_json")))
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"baseline image database {path} is damaged ({exc}); delete it") from None
    return ImageDatabase(
        name=meta["name"],
        key=meta["key"],
        landmark_ids=list(meta["landmark_ids"]),
        meta=meta,
        **arrays,
    )
