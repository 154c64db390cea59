"""A site opened for queries: `Site` keeps the site pack, its build and the stages' loaded
detectors in memory; `Site.locate` answers one sweep with a `Location`.

What the CLI, `eval`'s workers and the server run queries through; `sweeploc_cli.api` is the
public face of it (docs/python-api.md).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sweeploc_cli.core.context import Prior, Resources, StageContext
from sweeploc_cli.core.files import ensure_writable_dir, remove_empty_folders, write_json_atomic
from sweeploc_cli.core.pipeline import RunResult, check_stage_inputs, run_pipeline
from sweeploc_cli.core.registry import StageRegistry, stage_registry
from sweeploc_cli.core.selection import Selection, check_forced_kinds, resolve_selection
from sweeploc_cli.core.stage import KINDS, Artifact
from sweeploc_cli.core.workspace import Workspace
from sweeploc_cli.errors import InputError
from sweeploc_cli.models import site as site_model
from sweeploc_cli.models.recording import is_recording
from sweeploc_cli.models.site_build import SiteBuild
from sweeploc_cli.query import Query, check_prior, open_context
from sweeploc_cli.sitebuild.tables import load_site_build

PathLike = str | Path
Stages = Mapping[str, str]  # kind -> implementation name, e.g. {"filter": "argmax"}
Settings = Mapping[str, Mapping[str, Any]]  # kind -> {key: value}, e.g. {"detect": {"delta": .4}}
Progress = Callable[[str, str], None]  # progress(kind, status) as each stage starts and ends

# location.json's keys that every locator writes (stagekit/location_record.py); a locator may
# add its own (locate=movips: distance_m), which `Location.extra` keeps.
_LOCATION_KEYS = (
    "success",
    "reason",
    "xy_m",
    "uncertainty_m",
    "covariance_m2",
    "regions",
    "crb_m",
    "compass_bias_deg",
    "compass_errors_deg",
    "compass_model",
    "landmarks",
    "intersections",
    "method",
    "low_confidence",
    "low_confidence_reason",
)


@dataclass(frozen=True)
class Location:
    """The answer to one query: the fields of `sweeploc locate --json` (docs/commands.md)."""

    success: bool
    reason: str | None
    xy_m: list[float] | None
    uncertainty_m: float | None
    covariance_m2: list[list[float]] | None
    crb_m: float | None
    compass_bias_deg: float | None
    compass_errors_deg: dict[str, float] | None
    landmarks: list[dict[str, Any]]
    intersections: list[dict[str, Any]]
    method: str | None
    timings_s: dict[str, float]
    stages: dict[str, dict[str, Any]]
    extra: dict[str, Any] = field(default_factory=dict)
    level: dict[str, Any] | None = None  # a site with levels: which one, how sure (level_choice)
    regions: dict[str, Any] | None = None  # the d2 bounds of the covariance's 68% and 95% regions
    low_confidence: bool | None = None  # a fix to take with care, and why (location_record.py)
    low_confidence_reason: str | None = None
    compass_model: dict[str, Any] | None = None  # robust, joint: the fitted compass error terms
    # What the stages produced, for plots and for looking inside; not part of the JSON.
    artifacts: dict[str, Artifact] = field(default_factory=dict, repr=False, compare=False)
    video: Path | None = field(default=None, repr=False, compare=False)
    query_folder: Path | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_run(
        cls,
        result: RunResult,
        video: Path | None = None,
        recording: dict | None = None,
        query_folder: Path | None = None,
    ) -> Location:
        """recording: how a phone app's export was read (app, video, heading log, alignment);
        query_folder: where the query's own files lie (the plot looks for truth.json there)."""
        data = dict(result.artifacts["locate"].data)
        if recording is not None:
            data["recording"] = recording
        known = {key: data.pop(key, None) for key in _LOCATION_KEYS}
        stages = {
            kind: {"impl": r.impl, "key": r.key[:8], "cached": r.cached}
            for kind, r in result.records.items()
        }
        return cls(
            success=bool(known["success"]),
            reason=known["reason"],
            xy_m=known["xy_m"],
            uncertainty_m=known["uncertainty_m"],
            covariance_m2=known["covariance_m2"],
            regions=known["regions"],
            low_confidence=known["low_confidence"],
            low_confidence_reason=known["low_confidence_reason"],
            crb_m=known["crb_m"],
            compass_bias_deg=known["compass_bias_deg"],
            compass_errors_deg=known["compass_errors_deg"],
            compass_model=known["compass_model"],
            landmarks=list(known["landmarks"] or []),
            intersections=list(known["intersections"] or []),
            method=known["method"],
            timings_s=result.timings(),
            stages=stages,
            extra=data,
            artifacts=dict(result.artifacts),
            video=video,
            query_folder=query_folder,
        )

    def as_dict(self) -> dict[str, Any]:
        """location.json, exactly as `sweeploc locate --json` prints it."""
        known = {key: getattr(self, key) for key in _LOCATION_KEYS}
        level = {} if self.level is None else {"level": self.level}
        return {**known, **level, **self.extra, "timings_s": self.timings_s, "stages": self.stages}


class Site:
    """A site pack with its build, loaded once; `locate` answers queries on it.

    The site keeps what its stages load (the detectors) for its whole life, so every query
    after the first runs warm. One Site is not meant to be shared between threads.
    """

    def __init__(
        self,
        model: site_model.Site,
        build: SiteBuild,
        registry: StageRegistry | None = None,
    ):
        self.model = model
        self.build = build
        self.registry = registry or stage_registry()
        self.resources = Resources()

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def folder(self) -> Path:
        return Path(self.model.folder)

    @property
    def landmark_ids(self) -> list[str]:
        return list(self.build.landmark_ids)

    def __repr__(self) -> str:
        return f"<Site {self.name}: {len(self.landmark_ids)} landmarks, {self.folder}>"

    # -- choosing and opening ------------------------------------------------------------

    def selection(
        self,
        stages: Stages | None = None,
        settings: Settings | None = None,
        kinds: Iterable[str] = KINDS,
        base: Selection | None = None,
    ) -> Selection:
        """The stages that would run: defaults for this site, overridden by `stages` and
        `settings` (each checked: an unknown name or a bad value is an InputError)."""
        return resolve_selection(
            self.registry,
            dict(stages or {}),
            {kind: dict(conf) for kind, conf in (settings or {}).items()},
            base=base,
            kinds=kinds,
            build=self.build,
        )

    def open_query(
        self,
        video: PathLike | None,
        compass: PathLike | None,
        *,
        compass_offset_s: float = 0.0,
        prior: Prior | tuple[float, float, float] | None = None,
        hfov_deg: float | None = None,
    ) -> StageContext:
        """The stage context of one query on this site: video and compass opened and checked."""
        query = self.query(video, compass, compass_offset_s, prior, hfov_deg)
        return self.context_for(query)

    def query(
        self,
        video: PathLike | None,
        compass: PathLike | None,
        compass_offset_s: float = 0.0,
        prior: Prior | tuple[float, float, float] | None = None,
        hfov_deg: float | None = None,
    ) -> Query:
        """The query; `video` alone may be a phone app's recording (a Sensor Logger zip or
        folder, an OpenCamera Sensors folder), which holds the heading log too."""
        if compass is None and video is not None and is_recording(Path(video)):
            return Query(
                self.folder,
                compass_offset_s=float(compass_offset_s),
                prior=as_prior(prior),
                hfov_deg=hfov_deg,
                recording=Path(video),
            )
        return Query(
            self.folder,
            Path(video) if video is not None else None,
            Path(compass) if compass is not None else None,
            float(compass_offset_s),
            as_prior(prior),
            hfov_deg,
        )

    def context_for(self, query: Query) -> StageContext:
        ctx = open_context(query, site=self.model, build=self.build)
        ctx.resources = self.resources
        return ctx

    # -- running -------------------------------------------------------------------------

    def locate(
        self,
        video: PathLike,
        compass: PathLike | None = None,
        *,
        stages: Stages | None = None,
        settings: Settings | None = None,
        work: PathLike | None = None,
        compass_offset_s: float = 0.0,
        prior: Prior | tuple[float, float, float] | None = None,
        hfov_deg: float | None = None,
        force: Iterable[str] = (),
        progress: Progress | None = None,
    ) -> Location:
        """Localize one sweep: `video` and its `compass` log, or a phone app's recording (a
        Sensor Logger zip or folder, an OpenCamera Sensors folder) alone. `work`: a run
        folder that caches every stage's artifact (and gets run.json and location.json);
        None keeps everything in memory."""
        selection = self.selection(stages, settings)  # a bad choice fails before any reading
        query = self.query(video, compass, compass_offset_s, prior, hfov_deg)
        if query.recording is None and query.compass is None:
            raise InputError(
                f"video {video} needs its compass log; only a phone app's recording (a Sensor "
                "Logger export, an OpenCamera Sensors folder) brings its own"
            )
        ctx = self.context_for(query)
        self.check_inputs(ctx, selection)
        new_folder = work is not None and not Path(work).exists()
        workspace = None if work is None else Workspace(ensure_writable_dir(Path(work)))
        if workspace is not None:
            check_run_folder(workspace, query)
        try:
            location = self.run(ctx, selection, workspace, force=force, progress=progress)
        except BaseException:
            if new_folder and workspace is not None:  # a run that failed before any stage
                remove_empty_folders(workspace.root)  # finished leaves no folder behind
            raise
        if workspace is not None:
            workspace.write_run({"query": query.as_dict(), "selection": vars(selection)})
        return location

    def triangulate(
        self,
        identify: Artifact,
        *,
        stages: Stages | None = None,
        settings: Settings | None = None,
        prior: Prior | tuple[float, float, float] | None = None,
    ) -> Location:
        """filter and locate alone on given observations (`stagekit.observations`)."""
        kinds = ("filter", "locate")
        selection = self.selection(stages, settings, kinds=kinds)
        prior = as_prior(prior)
        ctx = StageContext(site=self.model, build=self.build, prior=prior)
        ctx.resources = self.resources
        if prior is not None:
            check_prior(self.model, prior)
        return self.run(ctx, selection, None, kinds=kinds, upstream={"identify": identify})

    def load_stages(self, stages: Stages | None = None, settings: Settings | None = None) -> None:
        """Load what the chosen stages read from the build (the detectors) now, so that the
        first `locate` is as warm as the later ones (a server does this as it starts)."""
        selection = self.selection(stages, settings)
        ctx = StageContext(site=self.model, build=self.build)
        ctx.resources = self.resources
        for kind in KINDS:
            selection.stage(self.registry, kind).load(ctx)

    def check_inputs(
        self, ctx: StageContext, selection: Selection, kinds: Iterable[str] = KINDS
    ) -> None:
        """Let each stage refuse a missing extra input (a detector build, a weights file, a
        truth.json) with one clear line, before anything is written."""
        check_stage_inputs(ctx, selection, self.registry, tuple(kinds))

    def run(
        self,
        ctx: StageContext,
        selection: Selection,
        workspace: Workspace | None = None,
        *,
        kinds: Iterable[str] = KINDS,
        force: Iterable[str] = (),
        require_cached: Iterable[str] = (),
        upstream: dict[str, Artifact] | None = None,
        progress: Progress | None = None,
    ) -> Location:
        """Run `kinds` of `selection` on an opened query; the lower level of `locate`.

        The caller checks the stages' inputs first (`check_inputs`), as `locate` does.
        """
        result = self.run_stages(
            ctx, selection, workspace, kinds=kinds, force=force, require_cached=require_cached,
            upstream=upstream, progress=progress,
        )  # fmt: skip
        recording = ctx.recording.note if ctx.recording is not None else None
        location = Location.from_run(result, ctx.video_path, recording, ctx.query_folder)
        if workspace is not None:
            write_json_atomic(workspace.location_json, location.as_dict())
        return location

    def run_stages(
        self,
        ctx: StageContext,
        selection: Selection,
        workspace: Workspace | None = None,
        *,
        kinds: Iterable[str] = KINDS,
        force: Iterable[str] = (),
        require_cached: Iterable[str] = (),
        upstream: dict[str, Artifact] | None = None,
        progress: Progress | None = None,
    ) -> RunResult:
        """The stages' artifacts and records (`run` without the location on top); `kinds`
        need not end with locate (`run-stage --only`)."""
        kinds = tuple(kinds)
        check_forced_kinds(force)
        return run_pipeline(
            ctx, selection, workspace, self.registry, kinds, force, require_cached, upstream,
            progress,
        )  # fmt: skip

    def plot(self, location: Location, path: PathLike) -> None:
        """The floor plan with the landmarks used, their bearings and the estimate, as a PNG
        (with the true position too when the video is a simulated clip with truth.json)."""
        from sweeploc_cli.plot import plot_location

        ctx = StageContext(
            site=self.model,
            build=self.build,
            video_path=location.video,
            query_folder=location.query_folder,
        )
        plot_location(ctx, location.artifacts, location.as_dict(), Path(path))


def as_prior(prior: Prior | tuple[float, float, float] | None) -> Prior | None:
    """A `Prior` from (x, y, radius_m), as the API accepts it."""
    if prior is None or isinstance(prior, Prior):
        return prior
    return Prior(*(float(v) for v in prior))


def open_site(path: PathLike, registry: StageRegistry | None = None) -> Site:
    """Load a site pack and its current build (an InputError says how to build one)."""
    model = site_model.load_site(path)
    return Site(model, load_site_build(model), registry)


def check_run_folder(workspace: Workspace, query: Query) -> None:
    """A run folder belongs to one query; refuse to mix another's artifacts into it."""
    if not workspace.run_json.exists():
        return
    try:
        previous = Query.from_dict(workspace.read_run()["query"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(
            f"{workspace.run_json} is damaged ({type(exc).__name__}: {exc}); delete the run "
            "folder or choose another --work"
        ) from None
    before, now = previous.video or previous.recording, query.video or query.recording
    if before and now and Path(before) != Path(now).resolve():
        raise InputError(f"run folder {workspace.root} belongs to {before}; choose another --work")
