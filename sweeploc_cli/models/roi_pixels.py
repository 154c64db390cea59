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
        # frame -> [(x0, y0, pixels), ...]: one region per group of overlapping boxes, so two
        # boards far apart keep two small regions, not the frame between them
        self._kept: dict[int, list[tuple[int, int, np.ndarray]]] = {}

    def __len__(self) -> int:
        return len(self._kept)

    def keep(self, index: int, image: np.ndarray, boxes_xywh) -> None:
        """Keep the regions of `image` (frame `index`) around its boxes, with a margin."""
        boxes = np.asarray(boxes_xywh, np.float64).reshape(-1, 4)
        height, width = image.shape[:2]
        regions = []
        for x, y, w, h in boxes:
            pad_x, pad_y = KEEP_MARGIN * w + KEEP_PADDING_PX, KEEP_MARGIN * h + KEEP_PADDING_PX
            x0, y0 = max(0, math.floor(x - pad_x)), max(0, math.floor(y - pad_y))
            x1, y1 = min(width, math.ceil(x + w + pad_x)), min(height, math.ceil(y + h + pad_y))
            if x1 > x0 and y1 > y0:
                regions.append([x0, y0, x1, y1])
        kept = [(x0, y0, image[y0:y1, x0:x1].copy()) for x0, y0, x1, y1 in _merged(regions)]
        if kept:
            self._kept[int(index)] = kept

    def region(
        self, index: int, regions_xyxy, frame_size: tuple[int, int]
    ) -> tuple[tuple[int, int], np.ndarray] | None:
        """((x0, y0), pixels) of a region kept for frame `index` that holds every one of
        `regions_xyxy` (each cut to the frame of `frame_size`), else None: then the frame
        must be decoded."""
        width, height = frame_size
        wanted = np.asarray(regions_xyxy, np.float64).reshape(-1, 4).copy()
        wanted[:, :2] = np.maximum(wanted[:, :2], 0.0)
        wanted[:, 2] = np.minimum(wanted[:, 2], float(width))
        wanted[:, 3] = np.minimum(wanted[:, 3], float(height))
        for x0, y0, pixels in self._kept.get(int(index), []):
            x1, y1 = x0 + pixels.shape[1], y0 + pixels.shape[0]
            if (
                (wanted[:, 0] >= x0).all()
                and (wanted[:, 1] >= y0).all()
                and (wanted[:, 2] <= x1).all()
                and (wanted[:, 3] <= y1).all()
            ):
                return (x0, y0), pixels
        return None


def _merged(regions: list[list[int]]) -> list[list[int]]:
    """Overlapping rectangles joined into their bounding rectangle, until none overlap."""
    merged = [list(r) for r in regions]
    changed = True
    while changed:
        changed = False
        for i in range(len(merged)):
            for j in range(i + 1, len(merged)):
                a, b = merged[i], merged[j]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    merged[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                    del merged[j]
                    changed = True
                    break
            if changed:
                break
    return merged
