"""Reading a simulated clip's truth.json for the stages that may (the oracle, Sextant's stand-in
for user confirmation): one clear line when it is unreadable or belongs to another clip."""

from __future__ import annotations

from pathlib import Path

from sweeploc_cli.errors import InputError
from sweeploc_cli.json_reader import read_json_file


def read_clip_truth(path: Path, frame_count: int | None, who: str) -> dict:
    """truth.json with per-frame boxes; `who` names the stage in the error, e.g. detect=oracle."""
    try:
        truth = read_json_file(path)
    except (OSError, ValueError) as exc:
        raise InputError(f"{who}: cannot read {path}: {exc}") from None
    if (
        not isinstance(truth, dict)
        or truth.get("schema") != "sweeploc.truth"
        or "frames" not in truth
    ):
        raise InputError(f"{who}: {path} is not a simulator truth.json with frames")
    if frame_count is not None and truth.get("frame_count") != frame_count:
        raise InputError(
            f"{who}: {path} describes {truth.get('frame_count')} frames but the video has "
            f"{frame_count}: it belongs to another clip"
        )
    return truth
