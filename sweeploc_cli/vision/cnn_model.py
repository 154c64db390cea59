"""The two networks of the cnn detector family and the input/output geometry they share.

A two-stage detector in the spirit of Faster R-CNN (paper 4.1), sized for a laptop CPU:

- BoardLocator: a small class-agnostic fully convolutional network on the frame scaled to a
  working width; per cell of a stride-4 grid it predicts a board-centre heatmap (CenterNet)
  and the distances from the cell to the board's four edges (FCOS/TTFNet), which give tight
  boxes without anchors.
- CropClassifier: a small VGG-like network on each box cropped with some context and resized
  to a fixed size; K landmarks + background softmax. Tracked ROIs are scored with it alone
  (paper 4.3), so it is the part that has to be fast.

The crop geometry (`crop_regions`, `extract_crops`) is used by training and inference alike.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from sweeploc_cli.vision.cnn_crops import crop_regions, extract_crops, nms  # noqa: F401  (torch-free: cnn_runtime)

LOCATOR_STRIDE = 4
HEAT, LEFT, TOP, RIGHT, BOTTOM = range(5)


def _conv(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class BoardLocator(nn.Module):
    """Frame (B, 3, H, W) in [0, 1] -> (B, 5, H/4, W/4): heat logit and log edge distances.

    A stride-32 trunk gives the context that tells a board from a ceiling light; a top-down
    path (FPN-like, added lateral 1x1 convs) brings it back to stride 4, where boards as small
    as 8 px still cover a couple of cells.
    """

    def __init__(self, width: int = 24):
        super().__init__()
        w = int(width)
        self.hparams = {"width": w}
        self.s4 = nn.Sequential(_conv(3, 16, 2), _conv(16, w, 2), _conv(w, w))
        self.s8 = nn.Sequential(_conv(w, 2 * w, 2), _conv(2 * w, 2 * w))
        self.s16 = nn.Sequential(_conv(2 * w, 3 * w, 2), _conv(3 * w, 3 * w))
        self.s32 = nn.Sequential(_conv(3 * w, 4 * w, 2), _conv(4 * w, 4 * w))
        self.lat16 = nn.Conv2d(4 * w, 3 * w, 1)
        self.lat8 = nn.Conv2d(3 * w, 2 * w, 1)
        self.lat4 = nn.Conv2d(2 * w, w, 1)
        self.head = nn.Sequential(_conv(w, w), nn.Conv2d(w, 5, 1))
        # Start with a low board prior so the focal loss is stable (CenterNet's -2.19).
        nn.init.constant_(self.head[-1].bias, 0.0)
        with torch.no_grad():
            self.head[-1].bias[HEAT] = -2.19

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = self.s4(x)
        b = self.s8(a)
        c = self.s16(b)
        d = self.s32(c)
        c = c + F.interpolate(self.lat16(d), size=c.shape[-2:], mode="nearest")
        b = b + F.interpolate(self.lat8(c), size=b.shape[-2:], mode="nearest")
        a = a + F.interpolate(self.lat4(b), size=a.shape[-2:], mode="nearest")
        return self.head(a)


class CropClassifier(nn.Module):
    """Crops (B, 3, h, w) in [0, 1] -> logits (B, K + 1), the last being background.

    VGG-like: stages of 3x3 convs (`blocks` per stage, widths w, 2w, 4w, 8w) with 2x2 max
    pooling between them.
    """

    def __init__(
        self, num_classes: int, width: int = 16, blocks=(1, 1, 1, 1), dropout: float = 0.2
    ):
        super().__init__()
        w = int(width)
        blocks = [int(b) for b in blocks]
        self.hparams = {
            "num_classes": int(num_classes),
            "width": w,
            "blocks": blocks,
            "dropout": float(dropout),
        }
        layers, c_in = [], 3
        for stage, count in enumerate(blocks):
            if stage:
                layers.append(nn.MaxPool2d(2))
            c_out = w * 2**stage
            for _ in range(count):
                layers.append(_conv(c_in, c_out))
                c_in = c_out
        self.features = nn.Sequential(*layers)
        # Average and max pooling together: the mean keeps the colour layout's overall tone,
        # the max keeps small bright details (letters) that averaging washes out.
        self.classifier = nn.Sequential(nn.Dropout(dropout), nn.Linear(2 * c_in, num_classes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = self.features(x)
        pooled = torch.cat([f.mean((2, 3)), f.amax((2, 3))], 1)
        return self.classifier(pooled)


def to_tensor(images_bgr: np.ndarray) -> torch.Tensor:
    """uint8 (B, H, W, 3) or (H, W, 3) BGR -> float (B, 3, H, W) RGB in [0, 1]."""
    array = np.asarray(images_bgr)
    if array.ndim == 3:
        array = array[None]
    tensor = torch.from_numpy(np.ascontiguousarray(array[..., ::-1]))
    # permute keeps the pixel-major memory: channels_last, the layout oneDNN convolves fastest.
    return tensor.permute(0, 3, 1, 2).float().div_(255.0)


def decode_boxes(
    output: torch.Tensor, max_boxes: int, min_score: float
) -> tuple[np.ndarray, np.ndarray]:
    """Locator output (5, h, w) -> boxes (D, 4) xywh in input pixels and scores (D,).

    Peaks are local maxima of the heatmap (3x3, CenterNet's max-pool NMS); each box is its
    peak cell's predicted edge distances.
    """
    heat = torch.sigmoid(output[HEAT])
    peaks = heat == F.max_pool2d(heat[None, None], 3, 1, 1)[0, 0]
    scores = torch.where(peaks & (heat >= min_score), heat, torch.zeros_like(heat)).flatten()
    count = int(min(max_boxes, int((scores > 0).sum())))
    if count == 0:
        return np.zeros((0, 4), np.float32), np.zeros(0, np.float32)
    top = torch.topk(scores, count).indices
    width = heat.shape[1]
    cy, cx = (top // width).float(), (top % width).float()
    dist = torch.exp(output[LEFT:].flatten(1)[:, top]) * LOCATOR_STRIDE
    centre_x, centre_y = (cx + 0.5) * LOCATOR_STRIDE, (cy + 0.5) * LOCATOR_STRIDE
    x0, y0 = centre_x - dist[0], centre_y - dist[1]
    boxes = torch.stack([x0, y0, centre_x + dist[2] - x0, centre_y + dist[3] - y0], 1)
    return boxes.numpy().astype(np.float32), scores[top].numpy().astype(np.float32)
