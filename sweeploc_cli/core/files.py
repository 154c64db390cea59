"""Writing files safely: JSON (no NaN), NPZ (no objects), atomic replaces, staged output folders.

The one JSON and the one NPZ writer of the project; products go through core/store.py.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

from sweeploc_cli.errors import InputError


def dumps(obj: Any) -> str:
    return json.dumps(obj, indent=1, allow_nan=False, ensure_ascii=False)


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON to a temp file beside `path`, then rename over it."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(dumps(obj) + "\n")
        os.chmod(tmp, 0o644)  # mkstemp makes files private; results are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_npz_atomic(path: Path, arrays: dict, compressed: bool = True) -> None:
    """Write arrays to an NPZ beside `path`, then rename over it (no object arrays)."""
    import numpy as np

    arrays = {name: np.asarray(value) for name, value in arrays.items()}
    for name, value in arrays.items():
        if value.dtype == object:
            raise TypeError(f"array {name!r} has dtype object; artifacts hold numbers only")
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".npz", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            (np.savez_compressed if compressed else np.savez)(fh, **arrays)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def ensure_writable_dir(path: Path, shown: Path | None = None) -> Path:
    """Create `path` if needed and prove we can write in it, or raise a one-line InputError.

    shown: the folder the message names (the output folder whose parent `path` is).
    """
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path, prefix=".write-test-", delete=True)
        probe.close()
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise InputError(f"cannot write to output folder {shown or path}: {reason}") from None
    return path


def remove_empty_folders(root: Path) -> None:
    """Remove `root` and the folders under it that hold no file, deepest first."""
    if not root.is_dir():
        return
    for folder in sorted((p for p in root.rglob("*") if p.is_dir()), reverse=True):
        with suppress(OSError):
            folder.rmdir()  # only succeeds when empty
    with suppress(OSError):
        root.rmdir()


@contextmanager
def staged_output(
    final_dir: Path, last: str | None = None, check: Callable[[], None] | None = None
) -> Iterator[Path]:
    """Yield a hidden staging folder; on success put what it holds into `final_dir`.

    A `final_dir` that does not exist yet is the staging folder renamed, so it appears whole
    or not at all. Into an existing folder the new files are moved one by one: first every
    file they replace is removed (`last`, the one that marks the output complete, first of
    all), then they are moved in, `last` at the end, so an interrupted move leaves a visibly
    incomplete output, never old files beside new ones. Other files there are left alone.
    check(), if given, runs just before anything is moved and may raise to keep what is there
    (e.g. another run's output that appeared meanwhile). On error the staging folder is removed.
    """
    final_dir = Path(final_dir)
    fresh = not os.path.lexists(final_dir)
    if fresh:  # staged beside it, renamed into place
        where = ensure_writable_dir(final_dir.parent, shown=final_dir)
        prefix = f".partial-{final_dir.name[:100]}-"
    else:
        where, prefix = ensure_writable_dir(final_dir), ".partial-"
    stage = Path(tempfile.mkdtemp(prefix=prefix, dir=where))
    os.chmod(stage, 0o755)  # mkdtemp makes it private; outputs are meant to be shared
    try:
        yield stage
        if check is not None:
            check()
        if fresh:
            try:
                os.rename(stage, final_dir)  # onto nothing, or an empty folder made meanwhile
                return
            except OSError:
                if not final_dir.is_dir():
                    raise
                if check is not None:  # another run filled it meanwhile
                    check()
        _move_into(stage, final_dir, last)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _move_into(stage: Path, final_dir: Path, last: str | None) -> None:
    items = sorted(stage.iterdir(), key=lambda p: (p.name == last, p.name))
    for item in sorted(items, key=lambda p: p.name != last):  # the completion marker first
        target = final_dir / item.name
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target)
        elif target.exists() or target.is_symlink():
            target.unlink()
    for item in items:
        os.replace(item, final_dir / item.name)
