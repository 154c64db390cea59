"""An evaluation data set: `DATASET/dataset.json` listing query folders, each with its truth.

`sweeploc make-dataset` writes one; a hand-recorded data set needs only a video, a compass log
and a truth.json with the surveyed position per query (docs/evaluation.md). A query whose files
are missing or broken is kept as a `problem`, so the evaluation can report it and go on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from sweeploc_cli.errors import InputError
from sweeploc_cli.json_reader import read_json_file
from sweeploc_cli.paths import file_name_problem, inside, safe_file_name

SCHEMA = "sweeploc.dataset"
SUPPORTED_VERSIONS = (1,)
DEFAULT_FILES = {"video": "video.mp4", "compass": "compass.csv", "truth": "truth.json"}


@dataclass
class Truth:
    """What is known about a query: always the position; the rest only for simulated clips."""

    position_xy_m: tuple[float, float]
    landmark_sequence: list[str] | None = None  # true order of the landmarks met
    frames: list[dict] | None = None  # per frame: index, landmarks [{landmark, box_xywh, ...}]
    image_width_px: int | None = None  # the size the truth boxes refer to

    @classmethod
    def from_dict(cls, raw: dict) -> Truth:
        if not isinstance(raw, dict):
            raise ValueError("is not a JSON object")
        xy = raw.get("position_xy_m")
        if (
            not isinstance(xy, list | tuple)
            or len(xy) != 2
            or not all(isinstance(v, int | float) and math.isfinite(v) for v in xy)
        ):
            raise ValueError("has no position_xy_m [x, y] in metres")
        sequence = raw.get("landmark_sequence")
        if sequence is not None:  # a list of ids, or of {"landmark": id, ...} as simulate writes
            sequence = [e["landmark"] if isinstance(e, dict) else e for e in sequence]
            if not all(isinstance(e, str) for e in sequence):
                raise ValueError("landmark_sequence must list landmark ids")
        frames = raw.get("frames")
        if frames is not None and not isinstance(frames, list):
            raise ValueError("frames must be a list")
        camera = raw.get("camera") or {}
        if not isinstance(camera, dict):
            raise ValueError("camera must be an object")
        size = camera.get("size_px")
        width = size[0] if isinstance(size, list) and len(size) == 2 else None
        if width is not None and not (isinstance(width, int) and width > 0):
            raise ValueError("camera.size_px must be [width, height] in pixels")
        return cls((float(xy[0]), float(xy[1])), sequence, frames, width)


@dataclass
class DatasetQuery:
    """One query of the data set; `problem` says why it cannot be evaluated (None if it can)."""

    id: str
    folder: Path
    video: Path  # or a phone app's export (a Sensor Logger zip or folder), then compass None
    compass: Path | None
    truth_path: Path
    truth: Truth | None = None
    problem: str | None = None
    level: str | None = None  # the level it was taken on, for a site with several

    @property
    def is_recording(self) -> bool:
        return self.compass is None

    def has_clip_truth(self) -> bool:
        """Whether a simulator truth.json with frames lies beside the video, where
        detect=oracle and Sextant's simulated user read it (the data set's `truth` entry may
        name another file, such as a position only)."""
        export_folder = self.is_recording and self.video.is_dir()
        beside = (self.video if export_folder else self.video.parent) / "truth.json"
        if beside == self.truth_path:
            return self.truth is not None and self.truth.frames is not None
        try:
            raw = read_json_file(beside)
        except (OSError, ValueError):
            return False
        return isinstance(raw, dict) and isinstance(raw.get("frames"), list)


@dataclass
class Dataset:
    name: str
    root: Path
    queries: list[DatasetQuery] = field(default_factory=list)
    site_name: str | None = None

    @property
    def usable(self) -> list[DatasetQuery]:
        return [q for q in self.queries if q.problem is None]


def load_dataset(root: Path, site=None, limit: int | None = None) -> Dataset:
    """Read DATASET/dataset.json; check each query's files and truth (against `site` if given:
    a site pack, or a site's levels as {level id: site pack}, each query checked on its own).

    A missing or malformed dataset.json is an InputError; a bad query only gets a `problem`.
    """
    root = Path(root)
    index = root / "dataset.json"
    if not root.is_dir():
        raise InputError(f"data set {root} is not a folder")
    if not index.is_file():
        raise InputError(
            f"{index} is missing: a data set lists its queries there (see `sweeploc make-dataset`)"
        )
    try:
        raw = read_json_file(index)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{index} is not readable JSON ({exc})") from None
    if not isinstance(raw, dict) or raw.get("schema") != SCHEMA:
        raise InputError(f"{index} is not a SweepLoc data set (schema must be {SCHEMA!r})")
    if raw.get("schema_version", 1) not in SUPPORTED_VERSIONS:
        raise InputError(
            f"{index} has schema_version {raw.get('schema_version')!r}; this sweeploc reads "
            f"{', '.join(map(str, SUPPORTED_VERSIONS))}"
        )
    entries = raw.get("queries")
    if not isinstance(entries, list) or not entries:
        raise InputError(f"{index} lists no queries")
    dataset = Dataset(str(raw.get("name") or root.name), root, site_name=raw.get("site"))
    seen = set()
    for n, entry in enumerate(entries[:limit] if limit else entries):
        query = _query(root, n, entry)
        if query.id in seen:
            query.problem = f"query id {query.id} is listed twice"
        seen.add(query.id)
        if query.problem is None:
            query.problem = _check_query(query, site)
        dataset.queries.append(query)
    return dataset


def _query(root: Path, n: int, entry) -> DatasetQuery:
    if not isinstance(entry, dict):
        entry = {}
    qid = str(entry.get("id") or f"#{n}")
    names = {k: str(entry.get(k) or "") for k in ("path", "recording", *DEFAULT_FILES)}
    bad_name = next(((k, p) for k, v in names.items() if (p := file_name_problem(v))), None)
    if bad_name:  # no such file can exist: every OS call on it would raise
        names = {}
    folder = root / (names.get("path") or safe_file_name(qid))
    files = {k: folder / (names.get(k) or default) for k, default in DEFAULT_FILES.items()}
    if names.get("recording"):  # a phone app's export holds the video and the compass log
        files["video"], files["compass"] = folder / names["recording"], None
    query = DatasetQuery(qid, folder, files["video"], files["compass"], files["truth"])
    level = entry.get("level")
    if level is not None:
        query.level = str(level)
    if bad_name:
        query.problem = f"query {qid}: its {bad_name[0]} {bad_name[1]}"
        return query
    if not entry.get("id"):
        query.problem = f"entry {n} of dataset.json has no id"
    for path in (folder, *files.values()):  # a data set reads only what lies inside it
        if path is not None and not inside(root, path):
            query.problem = f"query {qid}: {path} is outside the data set folder {root}"
            break
    return query


def _check_query(query: DatasetQuery, site) -> str | None:
    if query.is_recording:
        from sweeploc_cli.models.recording import is_recording

        if not query.video.exists():
            return f"recording {query.video.name} is missing"
        if not is_recording(query.video):
            return f"recording {query.video.name} is not a Sensor Logger export (zip or folder)"
    else:
        for label, path in (("video", query.video), ("compass log", query.compass)):
            if path is None or not path.is_file():
                return f"{label} {path.name if path else '(none)'} is missing"
    if not query.truth_path.is_file():
        return f"truth {query.truth_path.name} is missing"
    try:
        query.truth = Truth.from_dict(read_json_file(query.truth_path))
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, AttributeError) as exc:
        return f"truth {query.truth_path.name} is unusable: {exc}"
    if isinstance(site, dict):  # a site's levels; a query that does not say its level is
        # checked on the first (its level's choice is then not scored)
        site = site.get(query.level) if query.level is not None else next(iter(site.values()))
        if site is None:
            return f"query {query.id} is on level {query.level}, not one of the site's"
    if site is not None:
        import shapely

        x, y = query.truth.position_xy_m
        if not site.boundary.covers(shapely.Point(x, y)):
            return f"truth position ({x:g}, {y:g}) is outside the site {site.name}"
    return None
