"""Training of the cnn detector's two networks from a site survey (paper 4.1).

Survey photos are decoded and downscaled once (with pyramids, so that every augmented sample
is a cheap warp); every sample after that is drawn on the fly by cnn_augment, so no epoch
sees the same image twice. Both loops are seeded and run on the CPU with all cores.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch.nn import functional as F

from sweeploc_cli.core.prefetch import prefetched
from sweeploc_cli.geometry.boxes import iou_matrix
from sweeploc_cli.vision.cnn_augment import (
    NO_AUGMENTATION,
    AugmentConfig,
    classifier_crop,
    locator_sample,
    pyramid,
    random_background_box,
)
from sweeploc_cli.vision.cnn_model import (
    LOCATOR_STRIDE,
    BoardLocator,
    CropClassifier,
    decode_boxes,
    nms,
    to_tensor,
)
from sweeploc_cli.vision.pyramid_store import MEMORY_BUDGET_BYTES, PyramidFile, decoded_bytes
from sweeploc_cli.vision.survey_data import SurveyImage

log = logging.getLogger(__name__)

PYRAMID_LEVELS = 5


def training_device() -> torch.device:
    """A CUDA GPU when there is one (build-site on a GPU machine), else the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


NEGATIVE_SCALES = (1.0, 0.6, 0.35)


@dataclass
class TrainImages:
    """Survey photos decoded once: classifier pyramids at up to the reference width, locator
    pyramids at the working width (in memory, or in a file for a big survey), and the boxes
    in each one's pixels."""

    classifier: Sequence[list[np.ndarray]]
    classifier_boxes: list[np.ndarray]
    labels: list[np.ndarray]
    locator: Sequence[list[np.ndarray]]
    locator_boxes: list[np.ndarray]


def prepare_images(
    images: list[SurveyImage],
    reference_width: int,
    work_width: int,
    budget_bytes: float = MEMORY_BUDGET_BYTES,
):
    """Decode and downscale the photos (the only time they are read); their pyramids stay
    in memory unless they would take more than `budget_bytes` (pyramid_store.py)."""
    total = sum(decoded_bytes(i.width, i.height, work_width, reference_width) for i in images)
    stores: tuple[Sequence, Sequence] = ([], [])
    if total > budget_bytes:
        log.info(
            "the survey's %d photos decode to %.1f GB: their pyramids go to a temporary file",
            len(images), total / 1e9,
        )  # fmt: skip
        stores = (PyramidFile(), PyramidFile())
    out = TrainImages(stores[0], [], [], stores[1], [])
    for item in images:
        image = original = item.read()
        height, width = image.shape[:2]
        scale = min(1.0, reference_width / width)
        if scale < 1.0:
            size = (round(width * scale), round(height * scale))
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        out.classifier.append(pyramid(image, PYRAMID_LEVELS))
        out.classifier_boxes.append(item.boxes.astype(np.float32) * scale)
        out.labels.append(item.labels.astype(np.int64))
        work_scale = work_width / width
        size = (work_width, max(8, round(height * work_scale)))
        small = cv2.resize(original, size, interpolation=cv2.INTER_AREA)
        out.locator.append(pyramid(small, PYRAMID_LEVELS))
        out.locator_boxes.append(item.boxes.astype(np.float32) * work_scale)
    return out


# ---- locator ---------------------------------------------------------------------------


def locator_targets(boxes: np.ndarray, ignored: np.ndarray, out_hw: tuple[int, int]):
    """Training targets on the stride-4 grid for a canvas's boxes.

    heat (h, w): an elliptical Gaussian per board centre (TTFNet's box-shaped Gaussian) with
    1 at the centre cell; dist (4, h, w): log distances (in cells) from a cell centre to the
    board's left, top, right and bottom edges; dist_weight (h, w): the Gaussian where the
    cell belongs to a board (the smaller board where two overlap); mask (h, w): 0 on ignored
    boards (cut by a mosaic edge), whose pixels teach nothing.
    """
    h, w = out_hw
    heat = np.zeros((h, w), np.float32)
    dist = np.zeros((4, h, w), np.float32)
    weight = np.zeros((h, w), np.float32)
    owner_area = np.full((h, w), np.inf, np.float32)
    mask = np.ones((h, w), np.float32)
    centres_x = (np.arange(w) + 0.5) * LOCATOR_STRIDE
    centres_y = (np.arange(h) + 0.5) * LOCATOR_STRIDE
    for x, y, bw, bh in np.asarray(ignored, np.float64).reshape(-1, 4):
        c0, c1 = int(x // LOCATOR_STRIDE), int(math.ceil((x + bw) / LOCATOR_STRIDE))
        r0, r1 = int(y // LOCATOR_STRIDE), int(math.ceil((y + bh) / LOCATOR_STRIDE))
        mask[max(r0, 0) : max(r1, 0), max(c0, 0) : max(c1, 0)] = 0.0
    for x, y, bw, bh in np.asarray(boxes, np.float64).reshape(-1, 4):
        if bw < 2 or bh < 2:
            continue
        cx, cy = x + bw / 2, y + bh / 2
        sx = max(0.54 * bw / 6, 0.6 * LOCATOR_STRIDE)
        sy = max(0.54 * bh / 6, 0.6 * LOCATOR_STRIDE)
        gx = np.exp(-((centres_x - cx) ** 2) / (2 * sx * sx))
        gy = np.exp(-((centres_y - cy) ** 2) / (2 * sy * sy))
        g = np.outer(gy, gx).astype(np.float32)
        col = int(np.clip(cx // LOCATOR_STRIDE, 0, w - 1))
        row = int(np.clip(cy // LOCATOR_STRIDE, 0, h - 1))
        g[row, col] = 1.0
        np.maximum(heat, g, out=heat)
        inside = (
            (centres_x[None] > x) & (centres_x[None] < x + bw)
            & (centres_y[:, None] > y) & (centres_y[:, None] < y + bh)
        )  # fmt: skip
        inside[row, col] = True
        own = inside & (g > 0.05) & (bw * bh < owner_area)
        owner_area[own] = bw * bh
        weight[own] = g[own]
        rows, cols = np.nonzero(own)
        px, py = centres_x[cols], centres_y[rows]
        edges = np.stack([px - x, py - y, x + bw - px, y + bh - py])
        dist[:, rows, cols] = np.log(np.maximum(edges, 0.25 * LOCATOR_STRIDE) / LOCATOR_STRIDE)
    return heat, dist, weight, mask


def locator_loss(output: torch.Tensor, heat, dist, weight, mask) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss on the heatmap + weighted L1 on log distances."""
    logit = output[:, 0]
    p = torch.sigmoid(logit).clamp(1e-4, 1 - 1e-4)
    positive = (heat >= 1.0).float() * mask
    negative = (1.0 - positive) * mask
    pos_loss = -torch.log(p) * (1 - p) ** 2 * positive
    neg_loss = -torch.log(1 - p) * p**2 * (1 - heat) ** 4 * negative
    focal = (pos_loss.sum() + neg_loss.sum()) / positive.sum().clamp(min=1.0)
    l1 = F.smooth_l1_loss(output[:, 1:], dist, reduction="none", beta=0.2).sum(1) * weight
    return focal + l1.sum() / weight.sum().clamp(min=1.0)


def train_locator(data: TrainImages, params: dict, progress) -> tuple[BoardLocator, dict]:
    """Train the class-agnostic board locator on augmented mosaics of the survey photos."""
    rng = np.random.default_rng(params["seed"])
    torch.manual_seed(params["seed"])
    config = augment_config(params)
    device = training_device()
    model = BoardLocator(params["locator_width"]).to(device, memory_format=torch.channels_last)
    epochs, steps = int(params["locator_epochs"]), int(params["locator_steps_per_epoch"])
    batch = int(params["locator_batch"])
    canvas = tuple(params["locator_canvas"])
    out_hw = (canvas[1] // LOCATOR_STRIDE, canvas[0] // LOCATOR_STRIDE)
    px_per_reference = params["work_width"] / params["reference_width"]
    # Without augmentation the mosaics keep the photos' own scale (as frames are scaled).
    scales = tuple(params["locator_scales"]) if config.resize else (1.0, 1.0)
    optimizer = torch.optim.AdamW(model.parameters(), params["locator_lr"], weight_decay=1e-4)
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, params["locator_lr"], total_steps=max(1, epochs * steps), pct_start=0.15
    )
    advance = progress.task("cnn board locator", epochs)
    losses = []
    model.train()
    batches = prefetched(
        _locator_batches(data, rng, config, canvas, scales, px_per_reference, out_hw, batch)
    )
    for epoch in range(epochs):
        epoch_loss = 0.0
        for _ in range(steps):
            images, targets = next(batches)
            heat, dist, weight, mask = (torch.from_numpy(t).to(device) for t in targets)
            output = model(to_tensor(images).to(device))
            loss = locator_loss(output, heat, dist, weight, mask)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            schedule.step()
            epoch_loss += float(loss.detach()) / steps
        losses.append(epoch_loss)
        advance(1, info=f"epoch {epoch + 1}/{epochs} loss {epoch_loss:.3f}")
    batches.close()
    model.cpu().eval()
    return model, {"locator_loss": [round(v, 4) for v in losses]}


def _locator_batches(data, rng, config, canvas, scales, px_per_reference, out_hw, batch):
    """Training mosaics and their targets, batch after batch, for as long as asked."""
    while True:
        images, targets = [], [[], [], [], []]
        for _ in range(batch):
            image, boxes, ignored = locator_sample(
                data.locator, data.locator_boxes, rng, config, canvas, scales, px_per_reference
            )
            images.append(image)
            for store, value in zip(targets, locator_targets(boxes, ignored, out_hw), strict=True):
                store.append(value)
        yield np.stack(images), [np.stack(t) for t in targets]


def locate(
    model: BoardLocator, image: np.ndarray, max_boxes: int, min_score: float, nms_iou: float
) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (xywh in the image's pixels) and scores from the locator on a work-scale image."""
    height, width = image.shape[:2]
    pad_h = -height % 32  # the trunk halves the size five times
    pad_w = -width % 32
    if pad_h or pad_w:
        image = cv2.copyMakeBorder(image, 0, pad_h, 0, pad_w, cv2.BORDER_REPLICATE)
    with torch.inference_mode():
        output = model(to_tensor(image))[0]
    boxes, scores = decode_boxes(output, max_boxes, min_score)
    keep = nms(boxes, scores, nms_iou)
    return boxes[keep], scores[keep]


def mine_hard_negatives(model: BoardLocator, data: TrainImages, params: dict, progress):
    """Locator boxes on the survey photos that hit no board: the classifier's hard negatives
    (ceiling lights, doors, bright patches). [(image index, box in classifier pixels)]."""
    advance = progress.task("cnn hard negatives", len(data.locator))
    found = []
    for index, levels in enumerate(data.locator):
        # Zoomed out too, since sweep boards are smaller than survey ones (a few fixed
        # scales: every new input shape costs the CPU backend a kernel set-up).
        scale = NEGATIVE_SCALES[index % len(NEGATIVE_SCALES)]
        image = levels[0]
        if scale < 1.0:
            size = (round(image.shape[1] * scale), round(image.shape[0] * scale))
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        boxes, scores = locate(model, image, 30, params["negative_min_score"], 0.5)
        boxes = boxes / scale
        truth = data.locator_boxes[index]
        if len(truth):
            boxes = boxes[iou_matrix(boxes, truth).max(1) < 0.2] if len(boxes) else boxes
        to_classifier = data.classifier[index][0].shape[1] / levels[0].shape[1]
        found.extend((index, b * to_classifier) for b in boxes if b[2] >= 2 and b[3] >= 2)
        last = index + 1 == len(data.locator)
        advance(1, info=f"{len(found)} found" if last or index % 100 == 99 else "")
    return found


# ---- classifier ------------------------------------------------------------------------


def augment_config(params: dict) -> AugmentConfig:
    """The augmentation ranges; `augment: false` (not a default parameter, so the key of a
    detector built with augmentation is unchanged) switches every transform off."""
    if not params.get("augment", True):
        return AugmentConfig(reference_width=int(params["reference_width"]), **NO_AUGMENTATION)
    return AugmentConfig(
        reference_width=int(params["reference_width"]),
        max_blur=float(params["max_blur"]),
        jitter=float(params["jitter"]),
        cut_probability=float(params["cut_probability"]),
    )


def _samples(data: TrainImages, negatives: list, rng, share: float) -> list[tuple]:
    """One epoch's (image index, box or None for a random background, label) list, shuffled:
    every board once, plus background samples (half hard negatives) making `share` of it."""
    items = [
        (i, box, int(label))
        for i, (boxes, labels) in enumerate(zip(data.classifier_boxes, data.labels, strict=True))
        for box, label in zip(boxes, labels, strict=True)
    ]
    count = max(8, int(round(len(items) * share / (1.0 - share))))
    hard = min(count // 2, len(negatives))
    for k in rng.choice(len(negatives), hard, replace=False) if hard else []:
        items.append((negatives[k][0], negatives[k][1], -1))
    for _ in range(count - hard):
        items.append((int(rng.integers(len(data.classifier))), None, -1))
    return [items[k] for k in rng.permutation(len(items))]


def _render(data: TrainImages, item, rng, config, params, background: int):
    """The augmented crop and class of one sample (-1 labels become the background class)."""
    index, box, label = item
    levels = data.classifier[index]
    if box is None:
        height, width = levels[0].shape[:2]
        box = random_background_box(width, height, data.classifier_boxes[index], rng)
        if box is None:  # a photo full of boards: use the corner, it is rarely a board
            box = np.array([0, 0, width * 0.2, height * 0.1])
    crop = classifier_crop(
        levels, box, rng, config, tuple(params["crop_size"]), params["crop_margin"]
    )
    return crop, background if label < 0 else label


def train_classifier(
    data: TrainImages, negatives: list, num_landmarks: int, params: dict, progress
) -> tuple[CropClassifier, dict]:
    """Train the K + 1 crop classifier on augmented survey boxes and background crops."""
    rng = np.random.default_rng(params["seed"] + 2)
    torch.manual_seed(params["seed"] + 2)
    config = augment_config(params)
    device = training_device()
    model = CropClassifier(
        num_landmarks + 1, params["classifier_width"], params["classifier_blocks"]
    ).to(device, memory_format=torch.channels_last)
    batch = int(params["classifier_batch"])
    per_epoch = len(_samples(data, negatives, np.random.default_rng(0), params["background_share"]))
    steps = max(1, math.ceil(per_epoch / batch))
    # Whole epochs (the unit the losses are reported in) adding up to classifier_steps.
    epochs = max(1, round(int(params["classifier_steps"]) / steps))
    optimizer = torch.optim.AdamW(
        model.parameters(), params["classifier_lr"], weight_decay=params["weight_decay"]
    )
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, params["classifier_lr"], total_steps=max(1, epochs * steps), pct_start=0.15
    )
    advance = progress.task("cnn landmark classifier", epochs)
    losses, accuracies = [], []
    model.train()
    batches = prefetched(
        _classifier_batches(data, negatives, rng, config, params, num_landmarks, batch)
    )
    for epoch in range(epochs):
        total, correct, seen = 0.0, 0, 0
        for _ in range(steps):
            crop_batch, label_batch = next(batches)
            crops = to_tensor(crop_batch).to(device)
            labels = torch.from_numpy(label_batch).to(device)
            logits = model(crops)
            loss = F.cross_entropy(logits, labels, label_smoothing=params["label_smoothing"])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            schedule.step()
            total += float(loss.detach()) * len(labels)
            correct += int((logits.argmax(1) == labels).sum())
            seen += len(labels)
        losses.append(total / seen)
        accuracies.append(correct / seen)
        advance(1, info=f"epoch {epoch + 1}/{epochs} loss {losses[-1]:.3f}")
    batches.close()
    model.cpu().eval()
    return model, {
        "classifier_loss": [round(v, 4) for v in losses],
        "classifier_train_accuracy": round(accuracies[-1], 4) if accuracies else None,
    }


def _classifier_batches(data, negatives, rng, config, params, num_landmarks, batch):
    """(crops, labels) batch after batch: each epoch's shuffled samples, then the next's."""
    while True:
        items = _samples(data, negatives, rng, params["background_share"])
        for start in range(0, len(items), batch):
            rendered = [
                _render(data, item, rng, config, params, num_landmarks)
                for item in items[start : start + batch]
            ]
            yield np.stack([r[0] for r in rendered]), np.array([r[1] for r in rendered], np.int64)


def held_out_accuracy(model: CropClassifier, data: TrainImages, params: dict) -> float | None:
    """Top-1 accuracy on augmented (sweep-like) crops of held-out photos' boards, 4 each."""
    rng = np.random.default_rng(12345)
    config = augment_config(params)
    crops, labels = [], []
    for index, (boxes, classes) in enumerate(zip(data.classifier_boxes, data.labels, strict=True)):
        for box, label in zip(boxes, classes, strict=True):
            for _ in range(4):
                item = (index, box, int(label))
                crops.append(_render(data, item, rng, config, params, background=-1)[0])
                labels.append(int(label))
    if not crops:
        return None
    with torch.inference_mode():
        logits = torch.cat([model(to_tensor(np.stack(crops[i : i + 256])))
                            for i in range(0, len(crops), 256)])  # fmt: skip
    return float((logits.argmax(1).numpy() == np.array(labels)).mean())


def timed(function, *args):
    """(result, elapsed seconds)."""
    started = time.perf_counter()
    result = function(*args)
    return result, round(time.perf_counter() - started, 2)
