"""Paths made from input data: file names for ids, and whether a path stays in its folder.

Under every layer (like errors.py), so the site parser, the data-set reader and the writers
all judge paths the same way (docs/reliability.md#confinement).
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

_SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


def safe_file_name(text: str) -> str:
    """A file name for an id from input data: the id itself when it is plain (letters, digits,
    `.`, `_`, `-`, at most 100, not starting with a dot), else a cleaned copy plus a hash of the
    id, so that no id reaches outside its folder and two ids never share a name."""
    if _SAFE_NAME.fullmatch(text) and ".." not in text:
        return text
    cleaned = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._")[:60] or "id"
    return f"{cleaned}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"


def file_name_problem(text: str) -> str | None:
    """Why `text` cannot be a path here, or None: a NUL character (the OS refuses it with a
    ValueError), or a name in it longer than 255 bytes (ENAMETOOLONG from every call)."""
    if "\x00" in text:
        return "contains a NUL character"
    if any(len(part.encode("utf-8", "surrogateescape")) > 255 for part in re.split(r"[/\\]", text)):
        return "has a name longer than 255 bytes"
    return None


def inside(folder: Path, path: Path) -> bool:
    """Whether `path`, written relative to `folder` or absolute, names a place inside it.

    Judged on the names (`..` and absolute paths leave), not by following symbolic links: a
    link inside a data set was put there by whoever made it (derived data sets link to the
    files they share with their source).
    """
    return Path(os.path.abspath(path)).is_relative_to(os.path.abspath(folder))
