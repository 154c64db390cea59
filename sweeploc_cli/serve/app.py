"""The web app of `sweeploc serve` (docs/serve.md): the phone page, the sites and their plans,
and `POST /v1/sites/{site}/locate`, which runs a query in the worker pool.

FastAPI for the OpenAPI description it derives from the routes (at /openapi.json and
/docs); the answers are plain JSON. Every error, including the framework's own (404, 405,
a malformed request), is `{"error": {"status", "code", "message"}}`, and no answer holds a
stack trace or a file path.
"""

from __future__ import annotations

import logging
import re
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Mapping
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException

from sweeploc_cli.errors import InputError
from sweeploc_cli.serve.heading_log import is_heading_log, write_compass_csv
from sweeploc_cli.serve.plan_svg import plan_svg, view_box
from sweeploc_cli.serve.uploads import (
    Upload,
    UploadError,
    keep_upload,
    receive_upload,
    upload_folder,
)
from sweeploc_cli.serve.workers import Busy, LocateJob, Reply, WorkerPool

if TYPE_CHECKING:
    from sweeploc_cli.models.site import Site

log = logging.getLogger(__name__)

API_VERSION = "v1"
PAGE = resources.files("sweeploc_cli.serve") / "page"
# The page loads nothing from elsewhere; camera and sensors are its own origin's to ask for.
SECURITY_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'self'; img-src 'self' data: blob:; media-src 'self' blob:; "
        "style-src 'self'; script-src 'self'; connect-src 'self'; frame-ancestors 'none'"
    ),
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Permissions-Policy": "camera=(self), accelerometer=(self), gyroscope=(self), "
    "magnetometer=(self)",
}


@dataclass
class ServedSite:
    """A served site's floor plans: one site pack, or a site's levels (workers load builds)."""

    title: str
    folder: Path
    plans: dict[str, Site]  # level id -> its pack, lowest first; {"": pack} for one level
    level_names: dict[str, str] = field(default_factory=dict)

    @classmethod
    def single(cls, pack: Site) -> ServedSite:
        return cls(pack.name, Path(pack.folder), {"": pack})

    @property
    def has_levels(self) -> bool:
        return "" not in self.plans

    def plan(self, level: str | None) -> Site:
        """The plan of `level` (None: the lowest level), or a 404 naming the levels."""
        if level is None or (level == "" and not self.has_levels):
            return next(iter(self.plans.values()))
        if not self.has_levels:
            raise ApiError(404, "unknown_level", f"site {self.title} has one level")
        if level not in self.plans:
            raise ApiError(
                404, "unknown_level",
                f"site {self.title} has no level {level[:20]!r}; its levels are "
                f"{', '.join(self.plans)}",
            )  # fmt: skip
        return self.plans[level]


@dataclass
class ServeConfig:
    """What `sweeploc serve` was told (docs/serve.md has every default)."""

    sites: dict[str, Any]  # name -> ServedSite (or a models.site.Site, taken as one level)
    workers: int = 2
    queue: int = 2
    threads: int = 1
    max_upload_bytes: int = 60_000_000
    max_clip_s: float = 20.0
    upload_timeout_s: float = 60.0
    timeout_s: float = 30.0
    cors: list[str] = field(default_factory=list)
    upload_dir: Path | None = None  # where the private upload folders go (default: TMPDIR)
    keep_uploads: Path | None = None  # a copy of every query's files and answer goes here

    def __post_init__(self) -> None:
        self.sites = {
            name: site if isinstance(site, ServedSite) else ServedSite.single(site)
            for name, site in self.sites.items()
        }


def worker_pool(config: ServeConfig) -> WorkerPool:
    """The (not yet started) pool of worker processes that `config` asks for."""
    sites = {name: site.folder for name, site in config.sites.items()}
    return WorkerPool(sites, config.workers, config.queue, config.threads)


def create_app(config: ServeConfig, pool: WorkerPool | None = None) -> FastAPI:
    """The app. Without a `pool` it makes one from `config`, which starts and stops with the
    app; a given (started) pool is the caller's to stop, so several apps may share one."""
    owned = pool is None
    pool = pool or worker_pool(config)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        if owned:
            pool.start()
        try:
            yield
        finally:
            if owned:
                pool.stop()

    app = FastAPI(
        title="SweepLoc",
        version=API_VERSION,
        summary="Where am I? From a camera sweep and the phone's compass.",
        lifespan=lifespan,
    )
    app.state.config, app.state.pool = config, pool
    if config.cors:
        app.add_middleware(CORSMiddleware, allow_origins=config.cors, allow_methods=["*"])
    _add_error_handlers(app)
    _add_routes(app, config, pool)

    @app.middleware("http")
    async def security_headers(
        request: Request, call_next: Callable[[Request], Awaitable[Response]]
    ) -> Response:
        response = await call_next(request)
        for name, value in SECURITY_HEADERS.items():
            response.headers.setdefault(name, value)
        return response

    app.mount("/static", StaticFiles(directory=str(PAGE)), name="static")
    return app


# -- routes --------------------------------------------------------------------------------


def _add_routes(app: FastAPI, config: ServeConfig, pool: WorkerPool) -> None:
    def site_or_404(name: str) -> ServedSite:
        site = config.sites.get(name)  # only a loaded site's name: no path from the URL
        if site is None:
            raise ApiError(404, "unknown_site", f"no site named {name[:60]!r} is served here")
        return site

    @app.get("/", include_in_schema=False)
    def page() -> FileResponse:
        return FileResponse(str(PAGE / "index.html"), headers={"Cache-Control": "no-cache"})

    @app.get("/healthz", summary="Is the server up; how busy it is")
    def healthz() -> dict:
        return {
            "status": "ok",
            "workers": pool.workers,
            "running": min(pool.admitted, pool.workers),
            "queued": pool.queued,
            "capacity": pool.capacity,
        }

    @app.get(f"/{API_VERSION}/sites", summary="The sites this server localizes in")
    def sites() -> dict:
        return {"sites": [_site_entry(name, site, pool) for name, site in config.sites.items()]}

    @app.get(
        f"/{API_VERSION}/sites/{{site}}", summary="One site (one level): landmarks, plan frame"
    )
    def site_detail(site: str, level: str | None = None) -> dict:
        served = site_or_404(site)
        model = served.plan(level)
        x0, y0, x1, y1 = view_box(model)
        query = "" if not served.has_levels else f"?level={_level_of(served, model)}"
        return {
            **_site_entry(site, served, pool),
            **({"level": _level_of(served, model)} if served.has_levels else {}),
            "plan": {
                "svg": f"/{API_VERSION}/sites/{site}/plan.svg{query}",
                "bounds_m": [x0, y0, x1, y1],
            },
            "landmarks": [
                {"id": lm.id, "name": lm.name, "xy_m": list(lm.xy_m), "facing_deg": lm.facing_deg}
                for lm in model.landmarks
            ],
        }

    @app.get(
        f"/{API_VERSION}/sites/{{site}}/plan.svg",
        summary="The floor plan with its landmarks (SVG, site metres, y flipped)",
        response_class=Response,
    )
    def plan(site: str, level: str | None = None) -> Response:
        svg = plan_svg(site_or_404(site).plan(level))
        return Response(svg, media_type="image/svg+xml", headers={"Cache-Control": "max-age=300"})

    @app.post(
        f"/{API_VERSION}/sites/{{site}}/locate",
        summary="Localize one sweep: multipart fields video and compass",
        description=(
            "Fields: `video` (file: MP4, MOV, WebM, ...), `compass` (file or text: the web "
            "page's JSON heading log, or any compass CSV that `sweeploc locate` reads), "
            "optional `compass_offset_s`, `prior` (X,Y,RADIUS m), `hfov_deg`. The answer is "
            "the JSON of `sweeploc locate --json`; a sweep that cannot be localized is a 200 "
            "with success false and a reason."
        ),
    )
    async def locate(site: str, request: Request) -> JSONResponse:
        served = site_or_404(site)
        if site in pool.unusable:
            raise ApiError(503, "site_not_built", f"site {site} is not built on this server")
        try:
            pool.admit()
        except Busy as busy:
            raise ApiError(
                429, "busy", str(busy), headers={"Retry-After": str(busy.retry_after_s)}
            ) from None
        admitted = True
        try:
            with upload_folder(config.upload_dir) as folder:
                upload = await receive_upload(
                    request.stream(),
                    dict(request.headers),
                    folder,
                    config.max_upload_bytes,
                    config.upload_timeout_s,
                )
                job, notes = _job(site, upload, config)
                if job.level is not None:
                    served.plan(job.level)  # an unknown level is a 404 before any work
                admitted = False  # from here the pool releases the slot when its worker is done
                received = time.perf_counter()
                reply = await pool.locate(job, config.timeout_s)
                answered = time.perf_counter()
                if config.keep_uploads is not None:
                    keep_upload(upload, reply, config.keep_uploads)
        except UploadError as exc:
            raise ApiError(exc.status, exc.code, str(exc)) from None
        except InputError as exc:
            raise ApiError(422, "bad_input", str(exc)) from None
        finally:
            if admitted:
                pool.release()
        response = _answer(reply, upload, notes)
        # the time from the end of the upload to the answer, for clients and benchmarks
        response.headers["Server-Timing"] = f"locate;dur={1000 * (answered - received):.1f}"
        return response


def _site_entry(name: str, site: ServedSite, pool: WorkerPool) -> dict:
    why = pool.unusable.get(name)
    lowest = site.plan(None)
    levels = [
        {"id": lv, "name": site.level_names.get(lv, lv), "landmarks": len(pack.landmarks)}
        for lv, pack in site.plans.items()
    ]
    return {
        "name": name,
        "title": site.title,
        "landmarks": sum(len(pack.landmarks) for pack in site.plans.values()),
        "floor_area_m2": round(lowest.boundary.area, 1),
        **({"levels": levels} if site.has_levels else {}),
        "built": why is None,
        **({"why_not": scrub(why, {})} if why else {}),
    }


def _level_of(site: ServedSite, pack: Site) -> str:
    return next(lv for lv, plan in site.plans.items() if plan is pack)


def _job(site: str, upload: Upload, config: ServeConfig) -> tuple[LocateJob, dict]:
    """The worker's job from a received upload: both files present, fields parsed."""
    video, compass = upload.files.get("video"), upload.files.get("compass")
    if video is None or video.stat().st_size == 0:
        raise UploadError(400, "no_video", "the upload has no video (field `video`)")
    if compass is None or compass.stat().st_size == 0:
        raise UploadError(400, "no_compass", "the upload has no compass log (field `compass`)")
    notes: dict = {}
    with compass.open("rb") as log:
        head = log.read(64)
    if is_heading_log(head):
        csv = compass.with_name("headings.csv")
        notes = write_compass_csv(compass.read_bytes(), csv, upload.client_names["compass"])
        compass = csv
    fields = upload.fields
    return (
        LocateJob(
            site=site,
            video=str(video),
            compass=str(compass),
            max_clip_s=config.max_clip_s,
            compass_offset_s=_number(fields, "compass_offset_s", 0.0, -30, 30) or 0.0,
            prior=_prior(fields.get("prior")),
            hfov_deg=_number(fields, "hfov_deg", None, 5, 170),
            level=(fields.get("level") or "").strip() or None,
        ),
        notes,
    )


def _number(
    fields: dict[str, str], name: str, default: float | None, low: float, high: float
) -> float | None:
    text = fields.get(name)
    if text is None or text.strip() == "":
        return default
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not low <= value <= high:  # also false for NaN
        raise UploadError(422, "bad_field", f"{name} must be a number in {low:g}..{high:g}")
    return value


def _prior(text: str | None) -> tuple[float, float, float] | None:
    if text is None or text.strip() == "":
        return None
    try:
        x, y, radius = (float(v) for v in text.split(","))
    except ValueError:
        raise UploadError(422, "bad_field", "prior must be X,Y,RADIUS in metres") from None
    return x, y, radius


def _answer(reply: Reply, upload: Upload, notes: dict) -> JSONResponse:
    if reply.status != 200:
        message = scrub(reply.message, _names(upload))
        raise ApiError(reply.status, reply.code, message)
    body = dict(reply.body)
    if notes:
        body["compass_log"] = notes
    return JSONResponse(body)


def _names(upload: Upload) -> dict[str, str]:
    """Each saved file's path -> the name the client gave it, for messages."""
    names = {str(path): upload.client_names[name] for name, path in upload.files.items()}
    if "compass" in upload.files:
        names[str(upload.files["compass"].with_name("headings.csv"))] = upload.client_names[
            "compass"
        ]
    names[str(upload.folder)] = "upload"
    return names


ABSOLUTE_PATH = re.compile(r"(?<![\w.])/(?:[^\s/:'\"()]+/)+([^\s/:'\"()]*)")


def scrub(message: str, names: dict[str, str]) -> str:
    """A message without file paths: the upload's files by their client names, any other
    path by its last part."""
    for path, name in sorted(names.items(), key=lambda kv: -len(kv[0])):
        message = message.replace(path, name)
    return ABSOLUTE_PATH.sub(lambda m: m.group(1) or "(a folder)", message)


# -- errors --------------------------------------------------------------------------------


class ApiError(Exception):
    def __init__(self, status: int, code: str, message: str, headers: dict | None = None):
        super().__init__(message)
        self.status, self.code, self.headers = status, code, headers


def error_response(
    status: int, code: str, message: str, headers: Mapping[str, str] | None = None
) -> JSONResponse:
    body = {"error": {"status": status, "code": code, "message": message}}
    return JSONResponse(body, status_code=status, headers=headers)


HTTP_CODES = {404: "not_found", 405: "method_not_allowed", 413: "too_large"}


def _add_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def api_error(_: Request, exc: ApiError) -> JSONResponse:
        return error_response(exc.status, exc.code, str(exc), exc.headers)

    @app.exception_handler(HTTPException)
    async def http_error(_: Request, exc: HTTPException) -> JSONResponse:
        code = HTTP_CODES.get(exc.status_code, "http_error")
        return error_response(exc.status_code, code, str(exc.detail), exc.headers)

    @app.exception_handler(RequestValidationError)
    async def invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        return error_response(422, "invalid_request", "the request's parameters are invalid")

    @app.exception_handler(Exception)
    async def internal(_: Request, exc: Exception) -> JSONResponse:
        log.exception("unexpected error")  # the trace goes to the server's log only
        return error_response(500, "internal", "the server failed on this request")
