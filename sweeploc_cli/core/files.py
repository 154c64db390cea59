"""Writing files safely: JSON (no NaN), NPZ (no objects), atomic replaces, staged output folders.

The one JSON and the one NPZ writer of the project; products go through core/store.py.
"""

from __future__ import annotations

import json
import os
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
