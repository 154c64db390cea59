"""Writing files safely: JSON (no NaN), NPZ (no objects), atomic replaces, staged output folders.

The one JSON and the one NPZ writer of the project; products go through core/store.py.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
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


_SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


def safe_file_name(text: str) -> str:
    """A file name for an id from input data: the id itself when it is plain (letters, digits,
    `.`, `_`, `-`, at most 100, not starting with a dot), else a cleaned copy plus a hash of the
    id, so that no id reaches outside its folder and two ids never share a name."""
    if _SAFE_NAME.fullmatch(text) and ".." not in text:
        return text
    cleaned = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._")[:60] or "id"
    return f"{cleaned}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"


def inside(folder: Path, path: Path) -> bool:
    """Whether `path`, written relative to `folder` or absolute, names a place inside it.

    Judged on the names (`..` and absolute paths leave), not by following symbolic links: a
    link inside a data set was put there by whoever made it (derived data sets link to the
    files they share with their source).
    """
    return Path(os.path.abspath(path)).is_relative_to(os.path.abspath(folder))


def ensure_writable_dir(path: Path) -> Path:
    """Create `path` if needed and prove we can write in it, or raise a one-line InputError."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path, prefix=".write-test-", delete=True)
        probe.close()
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise InputError(f"cannot write to output folder {path}: {reason}") from None
    return path


@contextmanager
def staged_output(final_dir: Path) -> Iterator[Path]:
    """Yield a hidden staging folder inside `final_dir`; on success move its files into place.

    Nothing half-written ever appears under its final name: on error the stage is removed.
    """
    final_dir = ensure_writable_dir(Path(final_dir))
    stage = Path(tempfile.mkdtemp(prefix=".partial-", dir=final_dir))
    try:
        yield stage
        for item in sorted(stage.iterdir()):
            target = final_dir / item.name
            if target.is_dir() and not item.is_dir():
                shutil.rmtree(target)
            elif item.is_dir() and target.exists():
                shutil.rmtree(target) if target.is_dir() else target.unlink()
            os.replace(item, target)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
