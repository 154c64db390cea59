"""The pixels around each frame's tracked boxes, kept by the stage that decoded the clip.

track=kcf decodes every frame; identify needs only the pixels around the tracked boxes (their
sharpness, and the classifier's crops). Rather than decode the clip again, the track stage
keeps those regions here, in the query's context, and identify reads them back. In memory
only, for one query: a stage rerun alone from cached artifacts finds this empty and decodes
what it needs itself.
"""

from __future__ import annotations

import math

import numpy as np

# How much context the track stage keeps around a box, per side: half the box plus 8 px
# covers the cnn classifier's crop (a 15% margin, and a few pixels for its area averaging).
KEEP_MARGIN = 0.5
KEEP_PADDING_PX = 8


class RoiPixels:
    def __init__(self) -> None:
        self._kept: dict[int, tuple[int, int, np.ndarray]] = {}  # frame -> x0, y0, pixels

    def __len__(self) -> int:
        return len(self._kept)

    def keep(self, index: int, image: np.ndarray, boxes_xywh) -> None:
        """Keep the region of `image` (frame `index`) around all its boxes, with a margin."""
        boxes = np.asarray(boxes_xywh, np.float64).reshape(-1, 4)
        if not len(boxes):
            return
        pad = KEEP_MARGIN * boxes[:, 2:] + KEEP_PADDING_PX
        low = boxes[:, :2] - pad
        high = boxes[:, :2] + boxes[:, 2:] + pad
        height, width = image.shape[:2]
        x0, y0 = max(0, math.floor(low[:, 0].min())), max(0, math.floor(low[:, 1].min()))
        x1 = min(width, math.ceil(high[:, 0].max()))
        y1 = min(height, math.ceil(high[:, 1].max()))
        if x1 > x0 and y1 > y0:
            self._kept[int(index)] = (x0, y0, image[y0:y1, x0:x1].copy())

    def region(
        self, index: int, regions_xyxy, frame_size: tuple[int, int]
    ) -> tuple[tuple[int, int], np.ndarray] | None:
        """((x0, y0), pixels) kept for frame `index` if they hold every region (each cut to
        the frame of `frame_size`), else None: then the frame must be decoded."""
        kept = self._kept.get(int(index))
        if kept is None:
            return None
        x0, y0, pixels = kept
        x1, y1 = x0 + pixels.shape[1], y0 + pixels.shape[0]
        width, height = frame_size
        for rx0, ry0, rx1, ry1 in np.asarray(regions_xyxy, np.float64).reshape(-1, 4):
            rx0, ry0 = max(0.0, rx0), max(0.0, ry0)
            rx1, ry1 = min(float(width), rx1), min(float(height), ry1)
            if rx0 < x0 or ry0 < y0 or rx1 > x1 or ry1 > y1:
                return None
        return (x0, y0), pixels
