"""Reading a simulated clip's truth.json for the stages that may (the oracle, Sextant's stand-in
for user confirmation): one clear line when it is unreadable or belongs to another clip."""

from __future__ import annotations

import math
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
            f"{who}: {path} describes {truth.get('frame_count')!r} frames but the video has "
            f"{frame_count}: it belongs to another clip"
        )
    problem = (
        None if _whole(truth.get("frame_count")) else "frame_count must be a whole number"
    ) or _frames_problem(truth["frames"])
    if problem:
        raise InputError(f"{who}: {path} is malformed: {problem}")
    return truth


def _frames_problem(frames) -> str | None:
    """What the readers of truth frames (detect=oracle, Sextant's user) would trip on."""
    if not isinstance(frames, list):
        return "frames must be a list"
    for n, frame in enumerate(frames):
        if not isinstance(frame, dict) or not _whole(frame.get("index")):
            return f"frames[{n}] must be an object with a whole-number index"
        boards = frame.get("landmarks")
        if not isinstance(boards, list):
            return f"frames[{n}].landmarks must be a list"
        for k, board in enumerate(boards):
            box = board.get("box_xywh") if isinstance(board, dict) else None
            if (
                not isinstance(board, dict)
                or not isinstance(board.get("landmark"), str)
                or not _numbers(box, 4)
                or not _numbers([board.get("visible_fraction")], 1)
            ):
                return (
                    f"frames[{n}].landmarks[{k}] must have a landmark id, box_xywh [x, y, w, h] "
                    "and a visible_fraction"
                )
    return None


def _whole(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _numbers(values, count: int) -> bool:
    return (
        isinstance(values, list)
        and len(values) == count
        and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in values
        )
    )
