"""Reading JSON that comes from outside (site packs, data sets, truth, observations, settings).

`json.loads` raises RecursionError, not ValueError, on deeply nested input (10,000 `[`): a
traceback where every reader expects a ValueError. `parse_json` turns it into one, so each
reader's one-line error covers it. `read_json_file` also refuses a file over MAX_JSON_BYTES
before parsing it: parsed JSON takes up to ~20x its size in memory (`[[],[],...]`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

# The largest JSON input read: a simulated truth.json of 7,200 frames is about 6 MB, a site
# or data set far less; 32 MB of the worst shape (`[[],[],...]`) parses into 0.9 GB.
MAX_JSON_BYTES = 32 * 1024 * 1024


class JsonNestingError(ValueError):
    """JSON nested deeper than the parser can follow."""


class JsonFileError(ValueError):
    """A JSON file over MAX_JSON_BYTES, or not a regular file (a FIFO, a device)."""


def parse_json(text: str | bytes) -> Any:
    """json.loads, with too-deep nesting reported as a ValueError, integers beyond 18 digits
    read as floats (10**400 is valid JSON, and math.isfinite raises OverflowError on it; as a
    float it is inf, which every number check refuses), and text that is not Unicode (a lone
    surrogate such as "\\ud800", valid JSON, which no file name or output can encode) refused.
    """
    try:
        value = json.loads(text, parse_int=_integer)
    except RecursionError:
        raise JsonNestingError("nested too deeply (more than about 1,000 levels)") from None
    _check_unicode(value)
    return value


def _integer(digits: str) -> int | float:
    return int(digits) if len(digits.lstrip("-")) <= 18 else float(digits)


def _check_unicode(value: Any) -> None:
    """ValueError at the first string (or key) with a lone surrogate; iterative, so a deep
    (but parsable) structure cannot overflow the stack."""
    pending = [value]
    while pending:
        item = pending.pop()
        if isinstance(item, str):
            try:
                item.encode("utf-8")
            except UnicodeEncodeError:
                raise ValueError(f"text {item[:40]!r} is not valid Unicode") from None
        elif isinstance(item, dict):
            pending.extend(item.keys())
            pending.extend(item.values())
        elif isinstance(item, list):
            pending.extend(item)


def read_json_bytes(path: str | Path) -> bytes:
    """A JSON file's bytes; JsonFileError when over the limit (read no further than it) or
    not a regular file (opening a FIFO would wait for a writer forever)."""
    path = Path(path)
    if path.exists() and not path.is_file() and not path.is_dir():
        raise JsonFileError("is not a regular file")
    with open(path, "rb") as fh:
        data = fh.read(MAX_JSON_BYTES + 1)
    if len(data) > MAX_JSON_BYTES:
        raise JsonFileError(
            f"is over {MAX_JSON_BYTES // 2**20} MB, the limit of a JSON input (docs/reliability.md)"
        )
    return data


def read_json_file(path: str | Path, encoding: str = "utf-8") -> Any:
    """parse_json of a file's text: OSError, or a ValueError when it is too large, not text in
    `encoding` or not JSON."""
    return parse_json(read_json_bytes(path).decode(encoding))
