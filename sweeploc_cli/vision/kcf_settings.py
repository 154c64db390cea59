"""The settings of the KCF tracker, declared once: track=kcf's `--set` keys, their defaults,
ranges and help all come from these fields (core/settings.settings_from_dataclass).

Kept apart from kcf_tracking.py so that listing the stages does not import OpenCV and SciPy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


def _setting(default: Any, help: str, range: str) -> Any:
    return field(default=default, metadata={"help": help, "range": range})


@dataclass(frozen=True)
class KcfSettings:
    """How the tracker works; all pixel sizes are full-resolution unless the name says so."""

    scale: float = _setting(
        0.5, "KCF runs on frames downscaled by this (boxes are reported full-size)", "0.05..1"
    )
    min_patch_px: int = _setting(
        16, "KCF's patch is at least this big around a small board, in downscaled pixels", ">=4"
    )
    max_patch_px: int = _setting(
        32, "a bigger box is tracked on a coarser pyramid level, halved (KCF's cost ~ area)", ">=4"
    )
    # On the dev clips no backward track was still going after 45 frames (after 30: 2, after
    # 20: 18). The window holds this many downscaled BGR frames (360 kB each at 0.5 for
    # 800x600, so 16 MB).
    max_backtrack_frames: int = _setting(
        45,
        "how far back a new detection is tracked: past the previous start frame (the compass "
        "schedule detects at least every 30 frames) plus a margin for a board missed there",
        ">=0",
    )
    min_appearance: float = _setting(
        0.5, "normalised correlation of the patch with its template below which it is lost", "-1..1"
    )
    motion_tolerance_px: float = _setting(
        24.0,
        "residual motion per frame beyond the compass's prediction that ends a track: more "
        "than this many px (or motion_tolerance_patch of KCF's patch, if more) plus "
        "motion_tolerance_share of the predicted motion",
        ">=0",
    )
    motion_tolerance_patch: float = _setting(0.5, "see motion_tolerance_px", ">=0")
    motion_tolerance_share: float = _setting(0.3, "see motion_tolerance_px", ">=0")
    min_inside: float = _setting(
        0.5, "share of the ROI inside the frame for it to count as in view", "0..1"
    )
    max_misses: int = _setting(
        2, "consecutive frames KCF may report no peak before the track ends", ">=0"
    )
    match_iou: float = _setting(
        0.3, "a detection continues a track whose box overlaps it this much", "0..1"
    )
    match_margin_px: float = _setting(
        6.0, "boxes are grown by this before that IoU (small far boards)", ">=0"
    )
    reinit_gap_frames: int = _setting(
        5,
        "a detection restarts the track it continues, unless that track started fewer frames "
        "ago than this and still overlaps it well (detections on every frame: KCF fills gaps)",
        ">=0",
    )

    def __post_init__(self):
        if not 0 < self.scale <= 1:
            raise ValueError("scale must be in (0, 1]")
        if self.max_backtrack_frames < 0 or self.min_patch_px < 4:
            raise ValueError("max_backtrack_frames must be >= 0 and min_patch_px >= 4")
