"""`sweeploc serve`: the web server and the phone page (docs/serve.md)."""

from __future__ import annotations

import os
import re
import signal
from pathlib import Path

import click
from rich.markup import escape

from sweeploc_cli.cli.common import load_site_or_fail, stderr
from sweeploc_cli.errors import InputError

SITE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")


def register(cli: click.Group) -> None:
    cli.add_command(serve_cmd)


@click.command("serve")
@click.option(
    "--site",
    "sites",
    type=click.Path(path_type=Path),
    multiple=True,
    required=True,
    help="A site pack to serve (repeatable); its URL name is the folder's name.",
)
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to listen on.")
@click.option("--port", type=click.IntRange(0, 65535), default=8000, show_default=True)
@click.option(
    "--workers",
    type=click.IntRange(1, 64),
    default=None,
    help="Worker processes that run queries [default: the core count].",
)
@click.option(
    "--queue",
    type=click.IntRange(0, 1000),
    default=None,
    help="Queries that may wait for a worker before the answer is 429 [default: --workers].",
)
@click.option(
    "--threads",
    type=click.IntRange(1, 64),
    default=None,
    help="Threads per worker [default: cores / workers, at least 1].",
)
@click.option("--max-upload-mb", type=click.FloatRange(0.1, 2000), default=60, show_default=True)
@click.option("--max-clip-s", type=click.FloatRange(1, 120), default=20, show_default=True)
@click.option(
    "--timeout-s",
    type=click.FloatRange(1, 3600),
    default=30,
    show_default=True,
    help="How long a query may run in its worker.",
)
@click.option(
    "--upload-timeout-s",
    type=click.FloatRange(1, 3600),
    default=60,
    show_default=True,
    help="How long an upload may take to arrive.",
)
@click.option(
    "--cors", "cors", multiple=True, metavar="ORIGIN", help="Allow this origin (repeatable)."
)
@click.option(
    "--keep-uploads",
    type=click.Path(path_type=Path, file_okay=False),
    default=None,
    help="Keep a copy of every query's video, compass log and answer here (off by default).",
)
@click.option("--certfile", type=click.Path(path_type=Path, dir_okay=False), default=None)
@click.option("--keyfile", type=click.Path(path_type=Path, dir_okay=False), default=None)
def serve_cmd(
    sites,
    host,
    port,
    workers,
    queue,
    threads,
    max_upload_mb,
    max_clip_s,
    timeout_s,
    upload_timeout_s,
    cors,
    keep_uploads,
    certfile,
    keyfile,
) -> None:
    """Serve the phone page and the locate API for SITE(s) (docs/serve.md).

    Phones reach the camera and the compass only from a secure context: over the LAN that
    means HTTPS (--certfile/--keyfile); on this machine http://127.0.0.1 is enough.
    """
    if (certfile is None) != (keyfile is None):
        raise click.UsageError("--certfile and --keyfile go together")
    for path in (certfile, keyfile):
        if path is not None and not path.is_file():
            raise InputError(f"{path} does not exist")
    import uvicorn

    from sweeploc_cli.serve.app import ServeConfig, create_app, worker_pool

    cores = os.cpu_count() or 1
    workers = workers or cores
    config = ServeConfig(
        sites=_load_sites(sites),
        workers=workers,
        queue=workers if queue is None else queue,
        threads=threads or max(1, cores // workers),
        max_upload_bytes=int(max_upload_mb * 1e6),
        max_clip_s=max_clip_s,
        upload_timeout_s=upload_timeout_s,
        timeout_s=timeout_s,
        cors=list(cors),
        keep_uploads=_writable(keep_uploads),
    )
    pool = worker_pool(config)
    # SIGTERM before uvicorn sets its own handler (while the workers load) stops cleanly too
    signal.signal(signal.SIGTERM, _interrupted)
    try:
        pool.start()  # before listening: a site that cannot be served is said now, not per query
        _check_usable(config.sites, pool.unusable)
        scheme = "https" if certfile else "http"
        stderr.print(
            f"sweeploc serve: {', '.join(config.sites)} on {scheme}://{host}:{port}/ "
            f"({workers} worker{'s' if workers != 1 else ''}; Ctrl-C stops)",
            highlight=False,
        )
        uvicorn.run(
            create_app(config, pool),
            host=host,
            port=port,
            ssl_certfile=None if certfile is None else str(certfile),
            ssl_keyfile=None if keyfile is None else str(keyfile),
            log_level="info",
            log_config=_log_config(),
            timeout_graceful_shutdown=5,
        )
    finally:
        pool.stop()


def _interrupted(signum, frame) -> None:
    raise KeyboardInterrupt


def _check_usable(sites: dict, unusable: dict[str, str]) -> None:
    """Refuse to serve when no site is built; warn for each one that is not."""
    if len(unusable) == len(sites):
        first = next(iter(unusable.values()))
        raise InputError(f"no site can be served: {first}")
    for name, why in unusable.items():
        stderr.print(f"[yellow]Warning:[/] site {name} is listed but not served: {escape(why)}")


def _log_config() -> dict:
    """uvicorn's logging, with its access lines on stderr too (stdout is for results)."""
    import copy

    from uvicorn.config import LOGGING_CONFIG

    config = copy.deepcopy(LOGGING_CONFIG)
    config["handlers"]["access"]["stream"] = "ext://sys.stderr"
    return config


def _writable(folder: Path | None) -> Path | None:
    if folder is None:
        return None
    from sweeploc_cli.core.files import ensure_writable_dir

    return ensure_writable_dir(folder)


def _load_sites(paths) -> dict:
    """Each site by its URL name (the folder's name), checked: its pack, or its levels'."""
    from sweeploc_cli.models.levels import read_levels
    from sweeploc_cli.serve.app import ServedSite

    sites = {}
    for path in paths:
        levels = read_levels(path)
        if levels is None:
            site = ServedSite.single(load_site_or_fail(path))
        else:
            plans = {lv.id: load_site_or_fail(lv.folder) for lv in levels.levels}
            names = {lv.id: lv.name for lv in levels.levels}
            site = ServedSite(levels.name, levels.folder, plans, names)
        name = Path(path).resolve().name
        if not SITE_NAME.match(name):
            raise InputError(
                f"--site {path}: its folder name {name!r} is not usable in a URL (letters, "
                "digits, _ and -)"
            )
        if name in sites:
            raise InputError(f"--site {path}: another site is already served as {name!r}")
        sites[name] = site
    return sites
