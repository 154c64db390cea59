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
    """json.loads, with too-deep nesting reported as a ValueError."""
    try:
        return json.loads(text)
    except RecursionError:
        raise JsonNestingError("nested too deeply (more than about 1,000 levels)") from None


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
