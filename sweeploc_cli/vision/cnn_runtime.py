"""Torch-free inference for the cnn detector: its two networks run from ONNX (onnxruntime).

Importing torch costs about 2.5 s here, most of the 3 s a whole `sweeploc locate` may take,
so `locate` uses ONNX copies of the networks (vision/onnx_net.py) when they sit beside the
weights: build-site writes them, and for weights a user supplies they are exported once, on
first use, next to the file (or in the user cache when that folder is read-only).
Outputs match the torch networks to about 1e-5 (tests/test_cnn.py).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from sweeploc_cli.vision.cnn_crops import crop_regions, extract_crops, nms
from sweeploc_cli.vision.detector import LandmarkDetector, empty_detections
from sweeploc_cli.vision.onnx_net import OnnxNet

HEAT, LEFT = 0, 1
LOCATOR_ONNX = "cnn_locator.onnx"
CLASSIFIER_ONNX = "cnn_classifier.onnx"
CLASSIFY_BATCH = 64  # crops per classifier call in classify_batch


def onnx_folder(weights: Path) -> Path:
    """Where the ONNX copies of `weights` live: beside it if writable, else in the cache."""
    folder = weights.parent
    if os.access(folder, os.W_OK):
        return folder
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    digest = hashlib.sha256(str(weights.resolve()).encode()).hexdigest()[:12]
    return cache / "sweeploc" / "onnx" / digest


def onnx_paths(weights: Path) -> tuple[Path, Path]:
    """The two ONNX files for `weights`, named by its content so a new file re-exports."""
    stem = hashlib.sha256(weights.read_bytes()).hexdigest()[:12]
    folder = onnx_folder(weights)
    return folder / f"{stem}-{LOCATOR_ONNX}", folder / f"{stem}-{CLASSIFIER_ONNX}"


def export_networks(locator, classifier, crop_size, locator_path: Path, classifier_path: Path):
    """Write both torch networks as ONNX (atomically: a half-written file is never used)."""
    import torch

    from sweeploc_cli.vision.onnx_net import export_onnx

    locator_path.parent.mkdir(parents=True, exist_ok=True)
    examples = [
        (locator, torch.zeros(1, 3, 256, 320), locator_path, True),
        (classifier, torch.zeros(2, 3, *crop_size), classifier_path, False),
    ]
    for module, example, path, spatial in examples:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        os.close(fd)
        try:
            export_onnx(module.float(), example, Path(tmp), spatial)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        finally:
            Path(tmp).unlink(missing_ok=True)


class OnnxNetworks:
    """The locator and classifier as callables on uint8 BGR images, without torch."""

    def __init__(self, locator_path: Path, classifier_path: Path, threads: int | None = None):
        threads = int(threads) if threads else None
        self.locator = OnnxNet(locator_path, threads)
        self.classifier = OnnxNet(classifier_path, threads)

    def locator_output(self, image_bgr: np.ndarray) -> np.ndarray:
        """(5, h, w) for one work-scale image whose sides are multiples of 32."""
        return self.locator(_to_nchw(image_bgr))[0]

    def classifier_probs(self, crops_bgr: np.ndarray) -> np.ndarray:
        logits = self.classifier(_to_nchw(crops_bgr)).astype(np.float64)
        logits -= logits.max(axis=1, keepdims=True)
        probs = np.exp(logits)
        return (probs / probs.sum(axis=1, keepdims=True)).astype(np.float32)


def _to_nchw(images_bgr: np.ndarray) -> np.ndarray:
    """uint8 (B, H, W, 3) or (H, W, 3) BGR -> float32 (B, 3, H, W) RGB in [0, 1], as
    cnn_model.to_tensor makes for torch."""
    array = np.asarray(images_bgr)
    if array.ndim == 3:
        array = array[None]
    return np.ascontiguousarray(array[..., ::-1].transpose(0, 3, 1, 2), np.float32) / 255.0


def decode_boxes_np(output: np.ndarray, max_boxes: int, min_score: float, stride: int):
    """cnn_model.decode_boxes in numpy: heatmap peaks (3x3 maxima) and their edge distances."""
    heat = 1.0 / (1.0 + np.exp(-output[HEAT].astype(np.float32)))
    # 3x3 dilation = max-pool with stride 1 and padding 1 (CenterNet's peak NMS)
    pooled = cv2.dilate(heat, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)
    scores = np.where((heat == pooled) & (heat >= min_score), heat, 0.0).ravel()
    count = int(min(max_boxes, int((scores > 0).sum())))
    if count == 0:
        return np.zeros((0, 4), np.float32), np.zeros(0, np.float32)
    top = np.argsort(-scores, kind="stable")[:count]
    width = heat.shape[1]
    cy, cx = (top // width).astype(np.float32), (top % width).astype(np.float32)
    dist = np.exp(output[LEFT:].reshape(4, -1)[:, top]) * stride
    centre_x, centre_y = (cx + 0.5) * stride, (cy + 0.5) * stride
    x0, y0 = centre_x - dist[0], centre_y - dist[1]
    boxes = np.stack([x0, y0, centre_x + dist[2] - x0, centre_y + dist[3] - y0], 1)
    return boxes.astype(np.float32), scores[top].astype(np.float32)


def meta_path(weights: Path) -> Path:
    locator_path, _ = onnx_paths(weights)
    return locator_path.with_name(locator_path.name.replace(LOCATOR_ONNX, "cnn_meta.json"))


def write_copies(weights: Path, locator, classifier, meta: dict) -> None:
    """The ONNX networks and their meta (as JSON) for `weights`; the meta is written last."""
    from sweeploc_cli.core.files import write_json_atomic

    locator_path, classifier_path = onnx_paths(weights)
    export_networks(locator, classifier, meta["crop_size"], locator_path, classifier_path)
    write_json_atomic(meta_path(weights), meta)


def read_copies(weights: Path) -> tuple[dict, Path, Path] | None:
    """(meta, locator, classifier) of the ONNX copies of `weights`, or None if not made yet."""
    import json

    locator_path, classifier_path = onnx_paths(weights)
    try:
        meta = json.loads(meta_path(weights).read_text())
    except (OSError, ValueError):
        return None
    if not (locator_path.is_file() and classifier_path.is_file()):
        return None
    return meta, locator_path, classifier_path


class TwoStageCnn(LandmarkDetector):
    """detect() and classify() of the cnn family over any runtime of its two networks.

    Subclasses give locator_output(image) -> (5, h, w) for a work-scale image whose sides are
    multiples of 32, and classifier_probs(crops) -> (B, K+1) softmax probabilities.
    """

    name = "cnn"

    def __init__(self, landmark_ids, meta: dict, options: dict):
        super().__init__(landmark_ids)
        self.meta = meta
        self.options = options
        self.work_width = int(meta["work_width"])
        self.crop_size = tuple(int(v) for v in meta["crop_size"])
        self.crop_margin = float(meta["crop_margin"])
        self.stride = int(meta.get("locator_stride", 4))

    def locator_output(self, image_bgr: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def classifier_probs(self, crops_bgr: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def detect(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        boxes = self.board_boxes(frame_bgr)
        if len(boxes) == 0:
            return empty_detections(self.num_classes)
        return boxes, self.classify(frame_bgr, boxes)

    def board_boxes(self, frame_bgr: np.ndarray) -> np.ndarray:
        """The locator's boxes (x, y, w, h) in the frame's pixels, before classification."""
        height, width = frame_bgr.shape[:2]
        scale = self.work_width / width
        size = (self.work_width, max(8, round(height * scale)))
        interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        small = cv2.resize(frame_bgr, size, interpolation=interpolation)
        pad_h, pad_w = -small.shape[0] % 32, -small.shape[1] % 32  # the trunk halves 5 times
        if pad_h or pad_w:
            small = cv2.copyMakeBorder(small, 0, pad_h, 0, pad_w, cv2.BORDER_REPLICATE)
        boxes, scores = decode_boxes_np(
            self.locator_output(small),
            int(self.options["max_boxes"]),
            float(self.options["min_objectness"]),
            self.stride,
        )
        keep = nms(boxes, scores, float(self.options["nms_iou"]))
        boxes = _clip(boxes[keep] / np.float32(scale), width, height)
        return boxes[(boxes[:, 2] >= 2) & (boxes[:, 3] >= 2)].astype(np.float32)

    def classify(self, frame_bgr: np.ndarray, boxes_xywh: np.ndarray) -> np.ndarray:
        boxes = np.asarray(boxes_xywh, np.float32).reshape(-1, 4)
        if len(boxes) == 0:
            return np.zeros((0, self.num_classes), np.float32)
        crops = extract_crops(frame_bgr, boxes, self.crop_size, self.crop_margin)
        return self.classifier_probs(crops)

    def pixels_needed(self, boxes_xywh: np.ndarray) -> np.ndarray:
        """Each crop's region, plus the border that extract_crops' area averaging reads
        (about one output pixel) and one pixel for the bilinear warp."""
        regions = crop_regions(boxes_xywh, self.crop_margin)
        out_h, out_w = self.crop_size
        border_x = (regions[:, 2] - regions[:, 0]) / out_w + 2
        border_y = (regions[:, 3] - regions[:, 1]) / out_h + 2
        return regions + np.stack([-border_x, -border_y, border_x, border_y], 1)

    def classify_batch(self, frames_and_boxes) -> list[np.ndarray]:
        """The crops of every frame, scored in batches of CLASSIFY_BATCH: per crop about 30%
        cheaper than one call per frame (1-3 boards each), measured with cv2.dnn on 2 cores."""
        counts, crops = [], []
        for frame, boxes in frames_and_boxes:
            boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
            counts.append(len(boxes))
            if len(boxes):
                crops.append(extract_crops(frame, boxes, self.crop_size, self.crop_margin))
        if not crops:
            return [np.zeros((0, self.num_classes), np.float32) for _ in counts]
        stacked = np.concatenate(crops)
        probs = np.concatenate(
            [
                self.classifier_probs(stacked[i : i + CLASSIFY_BATCH])
                for i in range(0, len(stacked), CLASSIFY_BATCH)
            ]
        )
        return np.split(probs, np.cumsum(counts)[:-1])


class OnnxCnnDetector(TwoStageCnn):
    """The cnn detector on the ONNX networks (same outputs as with torch, no torch import)."""

    def __init__(self, landmark_ids, networks: OnnxNetworks, meta: dict, options: dict):
        super().__init__(landmark_ids, meta, options)
        self.networks = networks

    def locator_output(self, image_bgr: np.ndarray) -> np.ndarray:
        return self.networks.locator_output(image_bgr)

    def classifier_probs(self, crops_bgr: np.ndarray) -> np.ndarray:
        return self.networks.classifier_probs(crops_bgr)


def _clip(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """xywh boxes cut to the image."""
    x0 = np.clip(boxes[:, 0], 0, width)
    y0 = np.clip(boxes[:, 1], 0, height)
    x1 = np.clip(boxes[:, 0] + boxes[:, 2], 0, width)
    y1 = np.clip(boxes[:, 1] + boxes[:, 3], 0, height)
    return np.stack([x0, y0, x1 - x0, y1 - y0], 1).astype(np.float32)
