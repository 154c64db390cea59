"""The web page's heading log (docs/serve.md, "The page's heading log") turned into a
compass CSV that `locate` reads like any other.

The page stamps each heading on the recording's clock already (seconds from the video's
first frame, from the orientation events' own time stamps and the recorder's start; see the
page's timing.js); this module only checks the samples and writes them out, so the server
and `sweeploc locate` read the same log the same way.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from sweeploc_cli.errors import InputError
from sweeploc_cli.json_reader import parse_json

SCHEMA = "sweeploc.browser_headings"
SCHEMA_VERSION = 1
MAX_SAMPLES = 20_000  # 100 Hz for over three minutes; a sweep sends about 500
MAX_LOG_BYTES = 4 * 2**20


def is_heading_log(data: bytes) -> bool:
    """A JSON upload (the page's log) rather than a CSV compass log."""
    return data.lstrip()[:1] == b"{"


def write_compass_csv(data: bytes, out: Path, name: str = "compass") -> dict:
    """Check the page's JSON log and write its samples as `t_s,heading_deg` to `out`;
    the log's other fields (its source and timing notes), for the answer."""
    where = f"heading log {name}"
    if len(data) > MAX_LOG_BYTES:
        raise InputError(f"{where} is over {MAX_LOG_BYTES // 2**20} MB")
    try:
        log = parse_json(data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{where} is not valid JSON ({exc})") from None
    if not isinstance(log, dict) or log.get("schema") != SCHEMA:
        raise InputError(f'{where} is not a "{SCHEMA}" object')
    if log.get("schema_version") != SCHEMA_VERSION:
        raise InputError(
            f"{where} has schema_version {log.get('schema_version')!r}; this server reads "
            f"{SCHEMA_VERSION}"
        )
    samples = log.get("samples")
    if not isinstance(samples, list) or not samples:
        raise InputError(f"{where} has no samples: the page logged no compass heading")
    if len(samples) > MAX_SAMPLES:
        raise InputError(f"{where} has {len(samples):,} samples; at most {MAX_SAMPLES:,}")
    rows = [_sample(s, i, where) for i, s in enumerate(samples)]
    rows.sort()
    kept = [rows[0]] + [b for a, b in zip(rows, rows[1:], strict=False) if b[0] > a[0]]
    lines = ["t_s,heading_deg"] + [f"{t:.6f},{h:.4f}" for t, h in kept]
    out.write_text("\n".join(lines) + "\n")
    return {
        "source": str(log.get("source", "unknown"))[:64],
        "samples": len(kept),
        "timing": _timing(log.get("timing")),
    }


def _sample(sample: Any, index: int, where: str) -> tuple[float, float]:
    if not isinstance(sample, list) or len(sample) != 2:
        raise InputError(f"{where} samples[{index}]: expected [t_s, heading_deg]")
    t, heading = sample
    numbers = all(isinstance(v, int | float) and not isinstance(v, bool) for v in sample)
    if not numbers or not (math.isfinite(t) and math.isfinite(heading)):
        raise InputError(f"{where} samples[{index}]: {sample!r} is not two finite numbers")
    if abs(t) > 3600:
        raise InputError(f"{where} samples[{index}]: time {t} s is more than an hour away")
    return float(t), float(heading) % 360.0


def _timing(timing: Any) -> dict[str, float | str]:
    """The page's notes on how it timed the log: short numbers and names only."""
    if not isinstance(timing, dict):
        return {}
    kept: dict[str, float | str] = {}
    for key, value in list(timing.items())[:16]:
        if isinstance(key, str) and len(key) <= 40:
            if isinstance(value, int | float) and not isinstance(value, bool):
                if math.isfinite(value):
                    kept[key] = value
            elif isinstance(value, str):
                kept[key] = value[:64]
    return kept
