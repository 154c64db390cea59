"""Reading JSON that comes from outside (site packs, data sets, truth, observations, settings).

`json.loads` raises RecursionError, not ValueError, on deeply nested input (10,000 `[`): a
traceback where every reader expects a ValueError. `parse_json` turns it into one, so each
reader's one-line error covers it.
"""

from __future__ import annotations

import json
from typing import Any


class JsonNestingError(ValueError):
    """JSON nested deeper than the parser can follow."""


def parse_json(text: str | bytes) -> Any:
    """json.loads, with too-deep nesting reported as a ValueError."""
    try:
        return json.loads(text)
    except RecursionError:
        raise JsonNestingError("nested too deeply (more than about 1,000 levels)") from None
