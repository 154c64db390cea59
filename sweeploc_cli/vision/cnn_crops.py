"""The crops the cnn classifier sees (training and inference alike); no torch, so that
`locate` can score ROIs without importing it (cnn_runtime.py)."""

from __future__ import annotations

import cv2
import numpy as np


def crop_regions(boxes_xywh: np.ndarray, margin: float) -> np.ndarray:
    """The image regions (x0, y0, x1, y1) a classifier sees: each box grown by margin per side."""
    boxes = np.asarray(boxes_xywh, np.float64).reshape(-1, 4)
    x, y = boxes[:, 0], boxes[:, 1]
    w, h = np.maximum(boxes[:, 2], 1.0), np.maximum(boxes[:, 3], 1.0)
    return np.stack([x - margin * w, y - margin * h, x + (1 + margin) * w, y + (1 + margin) * h], 1)


def extract_crops(
    image: np.ndarray, boxes_xywh: np.ndarray, size_hw: tuple[int, int], margin: float
) -> np.ndarray:
    """(B, h, w, 3) uint8 crops of `image` for the boxes (context margin, edges replicated).

    One affine warp per box maps its region onto the crop; shrinking regions are first
    area-averaged (cv2.resize INTER_AREA) so that big boards are not aliased.
    """
    out_h, out_w = int(size_hw[0]), int(size_hw[1])
    regions = crop_regions(boxes_xywh, margin)
    crops = np.empty((len(regions), out_h, out_w, 3), np.uint8)
    height, width = image.shape[:2]
    for i, (x0, y0, x1, y1) in enumerate(regions):
        sx, sy = out_w / (x1 - x0), out_h / (y1 - y0)
        source, ox, oy = image, 0.0, 0.0
        if sx < 0.5 or sy < 0.5:
            # Area-average the region (plus one output pixel of border) down to about twice
            # the crop size first; the warp below then only interpolates.
            bx0 = int(np.clip(np.floor(x0 - 1 / sx), 0, width - 1))
            by0 = int(np.clip(np.floor(y0 - 1 / sy), 0, height - 1))
            bx1 = int(np.clip(np.ceil(x1 + 1 / sx), bx0 + 1, width))
            by1 = int(np.clip(np.ceil(y1 + 1 / sy), by0 + 1, height))
            fx, fy = min(1.0, 2 * sx), min(1.0, 2 * sy)
            patch = image[by0:by1, bx0:bx1]
            size = (max(1, round(patch.shape[1] * fx)), max(1, round(patch.shape[0] * fy)))
            source = cv2.resize(patch, size, interpolation=cv2.INTER_AREA)
            fx, fy = size[0] / patch.shape[1], size[1] / patch.shape[0]
            ox, oy = bx0, by0
            x0, x1 = (x0 - ox) * fx, (x1 - ox) * fx
            y0, y1 = (y0 - oy) * fy, (y1 - oy) * fy
            sx, sy = out_w / (x1 - x0), out_h / (y1 - y0)
        matrix = np.array([[sx, 0, -x0 * sx], [0, sy, -y0 * sy]], np.float64)
        crops[i] = cv2.warpAffine(
            source, matrix, (out_w, out_h), flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )  # fmt: skip
    return crops


def nms(boxes_xywh: np.ndarray, scores: np.ndarray, iou: float) -> np.ndarray:
    """Indices kept by greedy non-maximum suppression (OpenCV's NMSBoxes), best first."""
    if len(boxes_xywh) == 0:
        return np.zeros(0, np.int64)
    keep = cv2.dnn.NMSBoxes(
        [list(map(float, b)) for b in boxes_xywh], [float(s) for s in scores], 0.0, float(iou)
    )
    keep = np.asarray(keep, np.int64).reshape(-1)
    return keep[np.argsort(-scores[keep], kind="stable")]
