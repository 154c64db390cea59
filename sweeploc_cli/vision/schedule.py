"""When to run the detector: the compass-driven start-frame schedule (paper 4.2).

A board stays in view while the camera turns through about one horizontal field of view, so
detecting each time the camera has turned `turn_fraction` (< 1) of the view since the last
detection puts every board that crosses the view in at least one detected frame. While the
camera hardly turns (the hold at the start and end, or a pause), `max_gap_frames` still
forces a detection now and then, e.g. for a board that a passer-by uncovers.
"""

from __future__ import annotations

import numpy as np


class StartFrameSchedule:
    """Decides frame by frame, in time order (so it also serves a live stream)."""

    def __init__(self, hfov_deg: float, turn_fraction: float = 0.5, max_gap_frames: int = 30):
        if not 0 < turn_fraction:
            raise ValueError("turn_fraction must be positive")
        self.turn_deg = float(turn_fraction) * float(hfov_deg)
        self.max_gap_frames = int(max_gap_frames)
        self._last_index: int | None = None
        self._last_heading = 0.0
        self._unwrapped = 0.0
        self._previous: float | None = None

    def is_start(self, index: int, heading_deg: float) -> bool:
        """Whether frame `index` (seen at compass heading_deg) is a start frame."""
        if self._previous is not None:
            step = (heading_deg - self._previous + 180.0) % 360.0 - 180.0
            self._unwrapped += step
        self._previous = heading_deg
        due = (
            self._last_index is None
            or abs(self._unwrapped - self._last_heading) >= self.turn_deg
            or index - self._last_index >= self.max_gap_frames
        )
        if due:
            self._last_index = index
            self._last_heading = self._unwrapped
        return due


def start_frames(
    headings_deg: np.ndarray, hfov_deg: float, turn_fraction: float = 0.5, max_gap_frames: int = 30
) -> list[int]:
    """The start frames of a whole clip, given the compass heading at every frame."""
    schedule = StartFrameSchedule(hfov_deg, turn_fraction, max_gap_frames)
    return [i for i, h in enumerate(np.asarray(headings_deg, float)) if schedule.is_start(i, h)]
