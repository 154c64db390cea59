"""Chain detect -> track -> identify -> filter -> locate, caching each stage by content.

A stage is skipped only when its key matches: a hash of (kind, impl, version, conf, the keys
of the stages before it, and the digests of the query inputs it declares in `uses`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

from sweeploc_cli.core.context import Prior, StageContext
from sweeploc_cli.core.registry import StageRegistry, stage_registry
from sweeploc_cli.core.stage import KINDS, Artifact, Stage
from sweeploc_cli.errors import InputError

log = logging.getLogger(__name__)

# Frames larger than this (long side) are shrunk as they are read: the detectors work at
# about 800x600 (the paper's resolution), and a 4K clip would only cost time and memory.
WORKING_MAX_SIDE_PX = 1024
MIN_SWEEP_S = 1.0  # shorter clips cannot turn past two landmarks

# The preferred implementation per kind, best first; the first one installed is the default.
# The oracle is never a default: it reads ground truth.
PREFERRED = {
    "detect": ("cnn", "sift"),
    "track": ("kcf", "iou"),
    "identify": ("tenengrad",),
    "filter": ("hmm",),
    "locate": ("robust",),
}


@dataclass
class Query:
    """What one localization is about (saved as run.json, so a run can be resumed)."""

    site: Path
    video: Path | None = None
    compass: Path | None = None
    compass_offset_s: float = 0.0
    prior: Prior | None = None
    hfov_deg: float | None = None

    def as_dict(self) -> dict:
        return {
            "site": str(Path(self.site).resolve()),
            "video": str(Path(self.video).resolve()) if self.video else None,
            "compass": str(Path(self.compass).resolve()) if self.compass else None,
            "compass_offset_s": self.compass_offset_s,
            "prior": None if self.prior is None else vars(self.prior),
            "hfov_deg": self.hfov_deg,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Query:
        prior = d.get("prior")
        hfov = d.get("hfov_deg")
        if hfov is not None and not 5 <= float(hfov) <= 170:
            raise ValueError(f"hfov_deg {hfov} is outside 5-170")
        return cls(
            site=Path(d["site"]),
            video=Path(d["video"]) if d.get("video") else None,
            compass=Path(d["compass"]) if d.get("compass") else None,
            compass_offset_s=float(d.get("compass_offset_s") or 0.0),
            prior=Prior(*(float(prior[k]) for k in ("x", "y", "radius_m"))) if prior else None,
            hfov_deg=None if hfov is None else float(hfov),
        )


@dataclass
class Selection:
    """Which implementation runs for each kind, and its user conf (merged over defaults)."""

    names: dict[str, str]
    confs: dict[str, dict] = field(default_factory=dict)

    def stage(self, registry: StageRegistry, kind: str) -> Stage:
        cls = registry.get(kind, self.names[kind])
        return cls(self.confs.get(kind, {}))


def resolve_selection(
    registry: StageRegistry,
    choices: dict[str, str] | None = None,
    settings: dict[str, dict] | None = None,
    base: Selection | None = None,
    kinds=KINDS,
    build=None,
) -> Selection:
    """Defaults (or `base`) overridden by --stage choices and --set values, all validated."""
    names = dict(base.names) if base else {}
    confs = {k: dict(v) for k, v in (base.confs if base else {}).items()}
    for kind, conf in confs.items():  # a saved run.json may be hand-edited
        if not isinstance(conf, dict):
            raise InputError(f"saved settings of {kind} are not an object; rerun `sweeploc locate`")
        if kind in names:
            cls = registry.get(kind, names[kind])
            confs[kind] = {key: checked_setting(cls, key, value) for key, value in conf.items()}
    for kind, name in (choices or {}).items():
        registry.get(kind, name)  # unknown kind or name: a usage error listing the choices
        if kind not in kinds:
            raise InputError(f"--stage {kind}={name}: this command does not run a {kind} stage")
        if names.get(kind) != name:
            confs.pop(kind, None)  # another implementation: the old conf does not apply
        names[kind] = name
    for kind in kinds:
        if kind not in names:
            names[kind] = default_stage(registry, kind, build)
    for kind, conf in (settings or {}).items():
        if kind not in KINDS:
            raise InputError(f"--set {kind}.*: unknown stage kind; choose from {', '.join(KINDS)}")
        if kind not in kinds:
            raise InputError(f"--set {kind}.*: this command does not run a {kind} stage")
        cls = registry.get(kind, names[kind])
        checked = {key: checked_setting(cls, key, value) for key, value in conf.items()}
        confs.setdefault(kind, {}).update(checked)
    return Selection(names, confs)


MAX_SETTING_MAGNITUDE = 1e9  # beyond this a number is a typo, and numpy would overflow on it


def checked_setting(cls: type[Stage], key: str, value):
    """The value of a --set, checked against its setting's default type and declared range.

    Returns it normalised: a whole number for an integer setting, -0.0 as 0.0.
    """
    where = f"--set {cls.kind}.{key}"
    if key not in cls.default_conf:
        known = ", ".join(sorted(cls.default_conf)) or "none"
        raise InputError(f"{where}: {cls.kind}={cls.name} has no such setting (it has: {known})")
    default = cls.default_conf[key]
    if isinstance(default, bool):
        ok, expected = isinstance(value, bool), "true or false"
    elif isinstance(default, int | float):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        ok = ok and abs(value) <= MAX_SETTING_MAGNITUDE  # also false for NaN
        expected = f"a number within +-{MAX_SETTING_MAGNITUDE:g}"
        if ok and isinstance(default, int):
            ok, expected = float(value).is_integer(), "a whole number"
            value = int(value) if ok else value
        elif ok:
            value = float(value) + 0.0  # -0.0 would pass ">=0" and then upset numpy
    elif isinstance(default, str):
        ok, expected = isinstance(value, str), "text"
    else:
        return value  # None or a structure: the stage checks it
    if not ok:
        raise InputError(f"{where}: expected {expected}, got {value!r}")
    allowed = cls.conf_ranges.get(key)
    if allowed is not None and not in_range(value, allowed):
        raise InputError(f"{where}: must be {allowed}, got {value!r}")
    return value


def in_range(value: float, allowed: str) -> bool:
    """Whether value satisfies a range written as ">0", ">=2" or "0..1" (inclusive)."""
    if ".." in allowed:
        low, high = (float(v) for v in allowed.split(".."))
        return low <= value <= high
    if allowed.startswith(">="):
        return value >= float(allowed[2:])
    if allowed.startswith(">"):
        return value > float(allowed[1:])
    raise ValueError(f"bad conf range {allowed!r}")


def default_stage(registry: StageRegistry, kind: str, build=None) -> str:
    """The preferred installed implementation; for detect, preferably one the site has built."""
    installed = registry.names(kind)
    if kind == "detect" and build is not None and build.detectors:
        for name in PREFERRED["detect"]:
            family = (
                getattr(registry.get(kind, name), "family", None) if name in installed else None
            )
            if family in build.detectors:
                return name
    for name in PREFERRED.get(kind, ()):
        if name in installed:
            return name
    usable = [n for n in installed if registry.get(kind, n).default_allowed]
    if usable:
        return usable[0]
    if kind == "detect":
        raise InputError(
            "no landmark detector is installed; choose one explicitly, e.g. --stage "
            "detect=oracle to read a simulated clip's truth.json"
        )
    raise InputError(f"no {kind} stage is installed")


# -- opening the inputs ----------------------------------------------------------------------


def open_context(query: Query, need_video: bool = True) -> StageContext:
    """Load the site, its build, the video and the compass log, each checked with one clear line."""
    from sweeploc_cli.core.registry import compass_formats
    from sweeploc_cli.geometry.camera import Intrinsics
    from sweeploc_cli.models.compass import read_compass
    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.models.video_source import VideoSource
    from sweeploc_cli.sitebuild.tables import load_site_build

    site = load_site(query.site)
    build = load_site_build(site)
    video = camera = compass = None
    if query.video is not None and need_video:
        video = VideoSource(query.video, max_side_px=WORKING_MAX_SIDE_PX)
        video.frame_times()  # a truncated file is refused here, before any stage runs
        if video.last_frame_s < MIN_SWEEP_S:
            raise InputError(
                f"video {query.video} is {video.last_frame_s:.2f} s long; a sweep needs at "
                f"least {MIN_SWEEP_S:.0f} s (6-8 s is best)"
            )
        hfov = query.hfov_deg or site.camera.hfov_deg
        camera = Intrinsics(video.info.width, video.info.height, hfov)
    if query.compass is not None:
        compass = read_compass(query.compass, compass_formats(), query.compass_offset_s)
        if video is not None:
            compass.check_covers(float(video.frame_time(0)), video.last_frame_s)
    if query.prior is not None:
        check_prior(site, query.prior)
    return StageContext(
        site=site,
        build=build,
        video=video,
        compass=compass,
        camera=camera,
        prior=query.prior,
        video_path=Path(query.video) if query.video else None,
    )


def check_prior(site, prior: Prior) -> None:
    """A prior must be finite, have a positive radius and reach the accessible floor."""
    import math

    import shapely

    values = (prior.x, prior.y, prior.radius_m)
    if not all(math.isfinite(v) for v in values) or prior.radius_m <= 0:
        raise InputError(f"--prior {prior.x},{prior.y},{prior.radius_m}: need finite X,Y and R > 0")
    gap = shapely.distance(site.accessible_area, shapely.Point(prior.x, prior.y))
    if gap > prior.radius_m:
        raise InputError(
            f"--prior {prior.x},{prior.y},{prior.radius_m}: the disk is {gap:.1f} m from the "
            f"accessible floor of {site.name}"
        )


def input_digests(ctx: StageContext, stage: Stage) -> dict[str, str]:
    digests = {}
    for name in stage.uses:
        if name == "video":
            digests[name] = ctx.video.digest() if ctx.video else None
        elif name == "compass":
            digests[name] = ctx.compass.digest() if ctx.compass else None
        elif name == "site":
            digests[name] = ctx.build.digest()
        elif name == "prior":
            digests[name] = None if ctx.prior is None else json.dumps(vars(ctx.prior))
        elif name == "camera":
            digests[name] = None if ctx.camera is None else json.dumps(ctx.camera.as_dict())
    extra = getattr(stage, "input_digests", None)
    if callable(extra):
        digests.update(extra(ctx))
    return digests


def check_stage_inputs(ctx: StageContext, selection: Selection, registry, kinds=KINDS) -> None:
    """Let each stage refuse its extra inputs (a missing detector, weights file, truth.json)
    before anything is written."""
    for kind in kinds:
        stage = selection.stage(registry, kind)
        extra = getattr(stage, "input_digests", None)
        if callable(extra):
            extra(ctx)


def content_key(stage: Stage, upstream_keys: dict[str, str], digests: dict[str, str]) -> str:
    blob = json.dumps(
        {
            "kind": stage.kind,
            "impl": stage.name,
            "version": stage.version,
            "conf": stage.conf,
            "upstream": upstream_keys,
            "inputs": digests,
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


# -- running ---------------------------------------------------------------------------------


@dataclass
class StageRecord:
    kind: str
    impl: str
    key: str
    elapsed_s: float
    cached: bool


@dataclass
class RunResult:
    artifacts: dict[str, Artifact]
    records: dict[str, StageRecord]

    def timings(self) -> dict[str, float]:
        t = {kind: round(r.elapsed_s, 4) for kind, r in self.records.items()}
        t["total"] = round(sum(t.values()), 4)
        return t


def run_pipeline(
    ctx: StageContext,
    selection: Selection,
    workspace=None,
    registry: StageRegistry | None = None,
    kinds=KINDS,
    force=(),
    require_cached=(),
    upstream: dict[str, Artifact] | None = None,
    progress=None,
) -> RunResult:
    """Run `kinds` in order; reuse an artifact when its key matches (unless forced).

    require_cached: kinds that must already be in the workspace (run-stage's upstream).
    upstream: artifacts given directly (e.g. `triangulate`), keyed by kind.
    progress(kind, status) is told when each stage starts and how it ended.
    """
    registry = registry or stage_registry()
    artifacts = dict(upstream or {})
    keys = {kind: _given_key(a) for kind, a in artifacts.items()}
    records: dict[str, StageRecord] = {}
    for kind in kinds:
        stage = selection.stage(registry, kind)
        digests = input_digests(ctx, stage)  # hashes files: once per stage
        key = content_key(stage, dict(keys), digests)
        manifest = None
        if workspace is not None and kind not in force:
            manifest = workspace.read_manifest(kind, stage.name, key)
        if manifest is not None:
            artifacts[kind] = workspace.load_artifact(kind, stage.name, key)
            records[kind] = StageRecord(kind, stage.name, key, manifest["elapsed_s"], True)
            _tell(progress, kind, "cached")
        elif kind in require_cached:
            raise InputError(
                f"{workspace.root} has no {kind}={stage.name} artifact for these settings; "
                f"run `sweeploc locate` with them first"
            )
        else:
            _tell(progress, kind, "running")
            started = time.perf_counter()
            artifact = stage.run(ctx, {k: artifacts[k] for k in artifacts})
            elapsed = time.perf_counter() - started
            if not isinstance(artifact, Artifact):
                raise TypeError(f"{kind}={stage.name} returned {type(artifact).__name__}")
            if workspace is not None:
                manifest = {
                    "kind": kind,
                    "impl": stage.name,
                    "version": stage.version,
                    "conf": stage.conf,
                    "key": key,
                    "upstream": dict(keys),
                    "inputs": digests,
                    "elapsed_s": round(elapsed, 4),
                    "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                }
                workspace.save_artifact(
                    kind, stage.name, key, artifact, manifest, replace=kind in force
                )
            artifacts[kind] = artifact
            records[kind] = StageRecord(kind, stage.name, key, elapsed, False)
            _tell(progress, kind, f"{elapsed:.2f} s")
        keys[kind] = key
    return RunResult(artifacts, records)


def _given_key(artifact: Artifact) -> str:
    blob = json.dumps(artifact.data, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _tell(progress, kind: str, status: str) -> None:
    if progress is not None:
        progress(kind, status)
