"""An exclusive lock between the processes that write one product (a site build).

fcntl.flock on a lock file, rather than the `filelock` package: filelock's Unix lock is this
same flock, but it does not tell a waiter who holds the lock, and naming the other run is the
point of the message ("waiting for another build-site of tiny (pid 4242)"); here the holder
writes its pid into the locked file itself. The kernel drops a flock when its holder dies,
even by SIGKILL, so a crashed build never leaves a stale lock to clean up by hand. The lock
file stays in place (deleting it would let two processes lock two different files).
Where fcntl is missing (Windows) nothing is locked and writers rely on the product store's
atomic renames alone.
"""

from __future__ import annotations

import errno
import logging
import os
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sweeploc_cli.errors import SweepLocError

log = logging.getLogger(__name__)
POLL_S = 0.2
_BUSY = {errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES}
_held = threading.local()  # {lock path: depth} of this thread: the lock is reentrant


class LockTimeout(SweepLocError):
    """Another process held the lock for longer than we were willing to wait."""

    exit_code = 1


@contextmanager
def exclusive_lock(path: Path, what: str, wait_s: float) -> Iterator[None]:
    """Hold the lock file `path` for the block (reentrant within one thread).

    what: the work it guards, for the messages ("build-site of tiny"). When another process
    holds the lock, one warning says so and names it, and the lock is polled for up to
    `wait_s` seconds (0: not at all); then LockTimeout.
    """
    path = Path(path)
    key = str(path.absolute())
    depth: dict[str, int] = _held.__dict__.setdefault("depth", {})
    if depth.get(key):
        depth[key] += 1
        try:
            yield
        finally:
            depth[key] -= 1
        return
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)  # no O_TRUNC: the holder's pid is in it
    try:
        deadline = time.monotonic() + wait_s
        waiting = False
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError as exc:
                if exc.errno not in _BUSY:
                    raise
            holder = _holder(fd)
            if time.monotonic() >= deadline:
                raise LockTimeout(_busy_message(what, holder, path, wait_s))
            if not waiting:
                log.warning("waiting for another %s (%s) to finish", what, holder)
                waiting = True
            time.sleep(POLL_S)
        if waiting:
            log.info("%s: the other run has finished", what)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        depth[key] = 1
        try:
            yield
        finally:
            del depth[key]
            os.ftruncate(fd, 0)  # a waiter that locks next writes its own pid
    finally:
        os.close(fd)  # releases the flock


def _holder(fd: int) -> str:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        text = ""
    return f"pid {text}" if text.isdigit() else "pid unknown"


def _busy_message(what: str, holder: str, path: Path, wait_s: float) -> str:
    waited = f" after {wait_s / 60:.0f} min" if wait_s >= 60 else f" after {wait_s:g} s"
    return (
        f"another {what} ({holder}) is still running{waited if wait_s > 0 else ''}; "
        f"try again when it has finished (lock {path})"
    )
