"""Where the server's queries run: a bounded pool of worker processes, each with every served
site (its tables and detectors) loaded once, so one slow query never holds up another or the
event loop that answers the health check.

At most `workers + queue` queries are admitted at once; the next one is told to come back
later (429). A slot is freed when its worker finishes, not when the client gives up, so the
bound holds even for a query whose answer came too late to send.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import signal
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from sweeploc_cli import api
from sweeploc_cli.core.executors import init_worker
from sweeploc_cli.errors import InputError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LocateJob:
    """One query for a worker: files in the request's private folder, options checked."""

    site: str
    video: str
    compass: str
    max_clip_s: float
    compass_offset_s: float = 0.0
    prior: tuple[float, float, float] | None = None
    hfov_deg: float | None = None
    level: str | None = None  # a site with several levels: the sweep's (None: the best)


@dataclass
class Reply:
    """A worker's answer: the location JSON (200), or an error status, code and message."""

    status: int
    body: dict[str, Any] = field(default_factory=dict)
    code: str = ""
    message: str = ""


# -- inside a worker process ---------------------------------------------------------------

_sites: dict[str, api.Site | api.MultiLevelSite] = {}
_unusable: dict[str, str] = {}


def _start_worker(folders: dict[str, str], threads: int, server_pid: int) -> None:
    """Open every site and load its detectors, once for the worker's life."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the server's to handle
    threading.Thread(target=_end_with_server, args=(server_pid,), daemon=True).start()
    init_worker(threads)
    for name, folder in folders.items():
        try:
            site = api.open_site(folder)
            site.load_stages()
            _sites[name] = site
        except InputError as exc:  # not built, or a damaged build: listed, never served
            _unusable[name] = str(exc)


def _end_with_server(server_pid: int) -> None:
    """A worker whose server was killed outright (SIGKILL, or a signal before the server's
    handlers were set) would wait for work forever: end it once its parent is gone."""
    while os.getppid() == server_pid:
        time.sleep(1.0)
    os._exit(0)


def _ready() -> tuple[int, dict[str, str]]:
    """This worker's pid and the sites it could not open (with why)."""
    return os.getpid(), dict(_unusable)


def _locate(job: LocateJob) -> Reply:
    site = _sites.get(job.site)
    if site is None:
        return Reply(503, code="site_unusable", message=f"site {job.site} is not built")
    try:
        duration = api.clip_duration_s(job.video)
        if duration > job.max_clip_s:
            return Reply(
                422,
                code="clip_too_long",
                message=f"the clip is {duration:.1f} s long; this server takes up to "
                f"{job.max_clip_s:g} s (a sweep takes 6-8 s)",
            )
        options: dict[str, Any] = {
            "compass_offset_s": job.compass_offset_s,
            "prior": job.prior,
            "hfov_deg": job.hfov_deg,
        }
        if isinstance(site, api.MultiLevelSite):
            options["level"] = job.level  # None: each level is tried, the best kept
        where = site.locate(job.video, job.compass, **options)
    except InputError as exc:
        return Reply(422, code="bad_input", message=str(exc))
    except Exception:  # a bug, not the visitor's fault: logged here, never sent
        log.exception("locate failed on site %s", job.site)
        return Reply(500, code="internal", message="the server failed on this query")
    return Reply(200, body=where.as_dict())


# -- in the server process -----------------------------------------------------------------


class Busy(Exception):
    """Every worker is busy and the queue is full; `retry_after_s` is a fair guess."""

    def __init__(self, retry_after_s: int):
        super().__init__(f"the server is busy; try again in {retry_after_s} s")
        self.retry_after_s = retry_after_s


class WorkerPool:
    """`workers` processes and a queue of `queue` more queries; see the module docstring."""

    def __init__(self, sites: dict[str, Path], workers: int, queue: int, threads: int):
        self.sites = {name: str(Path(folder).resolve()) for name, folder in sites.items()}
        self.workers, self.capacity, self.threads = workers, workers + queue, threads
        self.admitted = 0
        self.unusable: dict[str, str] = {}
        self.pids: set[int] = set()
        self._seconds_per_query = 1.0  # a running mean, for Retry-After
        self._executor: ProcessPoolExecutor | None = None

    # -- life --------------------------------------------------------------------------

    def start(self) -> None:
        """Start every worker and wait until each has loaded the sites."""
        self._executor = ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=get_context("spawn"),  # a fork would copy the event loop's threads
            initializer=_start_worker,
            initargs=(self.sites, self.threads, os.getpid()),
        )
        # One call per worker: the pool starts a process for each call while none is idle.
        for ready in [self._executor.submit(_ready) for _ in range(self.workers)]:
            pid, unusable = ready.result()
            self.pids.add(pid)
            self.unusable.update(unusable)

    def stop(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    # -- queries -----------------------------------------------------------------------

    @property
    def queued(self) -> int:
        return max(0, self.admitted - self.workers)

    def admit(self) -> None:
        """Take a slot for one query, or raise Busy (the caller answers 429)."""
        if self.admitted >= self.capacity:
            waiting = self.queued + 1
            raise Busy(max(1, math.ceil(self._seconds_per_query * waiting / self.workers)))
        self.admitted += 1

    def release(self) -> None:
        self.admitted -= 1

    async def locate(self, job: LocateJob, timeout_s: float) -> Reply:
        """Run an admitted job; its slot is released when the worker is done with it."""
        loop = asyncio.get_running_loop()
        started = time.perf_counter()
        executor = self._executor
        try:
            if executor is None:
                raise BrokenProcessPool("the pool is being replaced")
            future: Future = executor.submit(_locate, job)
        except BrokenProcessPool:
            self.release()
            self._replace(executor)
            return RESTARTING

        def finished(_: Future) -> None:
            loop.call_soon_threadsafe(self._finished, time.perf_counter() - started)

        future.add_done_callback(finished)
        try:
            return await asyncio.wait_for(asyncio.shield(asyncio.wrap_future(future)), timeout_s)
        except TimeoutError:
            return Reply(504, code="timeout", message=f"no answer within {timeout_s:g} s")
        except BrokenProcessPool:  # a worker died (out of memory, a crash in a library)
            self._replace(executor)
            return RESTARTING

    def _finished(self, seconds: float) -> None:
        self.release()
        self._seconds_per_query += 0.2 * (seconds - self._seconds_per_query)

    def _replace(self, broken: ProcessPoolExecutor | None) -> None:
        """Start a new pool in place of a broken one, once however many queries saw it
        break, in a thread, so that the event loop answers (503, /healthz) meanwhile."""
        if broken is None or broken is not self._executor:
            return  # stopped, or being replaced already
        log.error("a worker process died; starting a new pool")
        self._executor = None
        broken.shutdown(wait=False, cancel_futures=True)
        self.pids.clear()
        asyncio.get_running_loop().run_in_executor(None, self.start)


RESTARTING = Reply(503, code="restarting", message="the server's workers are restarting")
