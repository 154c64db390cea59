"""Axis-aligned image boxes (x, y, w, h in pixels, top-left corner): overlap."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def iou_matrix(a: ArrayLike, b: ArrayLike, margin: float = 0.0) -> np.ndarray:
    """(len(a), len(b)) intersection over union of xywh boxes, each grown by margin first.

    Computed in float64; a pair with no area scores 0.
    """
    a = np.asarray(a, float).reshape(-1, 4).copy()
    b = np.asarray(b, float).reshape(-1, 4).copy()
    for boxes in (a, b):
        boxes[:, :2] -= margin
        boxes[:, 2:] += 2 * margin
    ax0, ay0 = a[:, None, 0], a[:, None, 1]
    bx0, by0 = b[None, :, 0], b[None, :, 1]
    iw = np.clip(
        np.minimum(ax0 + a[:, None, 2], bx0 + b[None, :, 2]) - np.maximum(ax0, bx0), 0, None
    )
    ih = np.clip(
        np.minimum(ay0 + a[:, None, 3], by0 + b[None, :, 3]) - np.maximum(ay0, by0), 0, None
    )
    inter = iw * ih
    union = a[:, None, 2] * a[:, None, 3] + b[None, :, 2] * b[None, :, 3] - inter
    return inter / np.maximum(union, 1e-9)


def iou(a: ArrayLike, b: ArrayLike) -> float:
    """Intersection over union of two xywh boxes."""
    return float(iou_matrix(a, b)[0, 0])
