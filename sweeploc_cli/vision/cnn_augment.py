"""Training-data augmentation for the cnn detector (paper 4.1, Table 3).

The paper augments its landmark database by resizing, projective transformation, brightness
adjustment and blurring, transforming the boxes with the images. Here two more matter: survey
photos are sharp and boards in them are big, while sweep frames are smeared horizontally by the
turning camera (paper eq. 1, a 1 x l box filter) and their boards are often only 12-30 px tall.
So every sample is first rendered at "sweep scale" (box heights and blur lengths drawn from
what sweeps show, in pixels of a frame `reference_width` wide), then blurred and degraded
there, and only then cropped for the network.

Geometry is in pixels with boxes as (x, y, w, h); a homography H maps source to output
pixel coordinates (x' ~ H @ [x, y, 1]).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from sweeploc_cli.geometry.boxes import iou_matrix
from sweeploc_cli.vision.cnn_model import crop_regions, extract_crops


@dataclass(frozen=True)
class AugmentConfig:
    """Ranges of the random transforms; lengths in pixels of a reference-width frame."""

    reference_width: int = 800  # the frame width box heights and blur lengths refer to
    min_height: float = 10.0  # box heights drawn log-uniformly in [min_height, max_height]
    max_height: float = 110.0
    max_blur: float = 26.0  # horizontal motion blur length (paper eq. 1)
    blur_probability: float = 0.85
    defocus_probability: float = 0.3  # a slight Gaussian blur (focus, video scaling)
    perspective: float = 0.08  # corner displacement, as a share of the box size
    rotate_deg: float = 3.0  # camera roll
    jitter: float = 0.12  # box position/size error, as a share of the box size
    brightness: tuple[float, float] = (0.55, 1.45)
    contrast: tuple[float, float] = (0.7, 1.3)
    colour_gain: float = 0.08  # white-balance error per channel
    max_noise: float = 6.0  # sensor noise std (grey levels)
    jpeg_probability: float = 0.5  # video compression: re-encode at a random JPEG quality
    resize: bool = True  # draw sweep-scale box heights; False: boards keep their photo size
    # A near, high board runs out of the frame: with `cut_probability`, a frame edge (the top
    # half of the time) cuts the board to `min_cut_visible`-0.9 of its extent.
    cut_probability: float = 0.0
    min_cut_visible: float = 0.4


# Every random transform off (the paper's "w/o Data-Aug", Fig. 12): samples are the survey
# photos' boxes at their own size, unwarped, unblurred, with their own brightness.
NO_AUGMENTATION = dict(
    min_height=1.0, max_height=1.0, max_blur=0.0, blur_probability=0.0, defocus_probability=0.0,
    perspective=0.0, rotate_deg=0.0, jitter=0.0, brightness=(1.0, 1.0), contrast=(1.0, 1.0),
    colour_gain=0.0, max_noise=0.0, jpeg_probability=0.0, resize=False, cut_probability=0.0,
)  # fmt: skip


def box_corners(boxes_xywh: np.ndarray) -> np.ndarray:
    """(n, 4, 2) corners (top-left, top-right, bottom-right, bottom-left) of xywh boxes."""
    b = np.asarray(boxes_xywh, np.float64).reshape(-1, 4)
    x0, y0, x1, y1 = b[:, 0], b[:, 1], b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]
    return np.stack([np.stack(p, 1) for p in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))], 1)


def transform_boxes(boxes_xywh: np.ndarray, homography: np.ndarray) -> np.ndarray:
    """The axis-aligned boxes around the transformed corners of each box."""
    corners = box_corners(boxes_xywh)
    if len(corners) == 0:
        return np.zeros((0, 4), np.float32)
    moved = cv2.perspectiveTransform(corners.reshape(-1, 1, 2), homography).reshape(-1, 4, 2)
    low, high = moved.min(1), moved.max(1)
    return np.concatenate([low, high - low], 1).astype(np.float32)


def clip_boxes(boxes_xywh: np.ndarray, width: float, height: float) -> np.ndarray:
    """Boxes cut to the image [0, width] x [0, height] (empty ones get zero size)."""
    b = np.asarray(boxes_xywh, np.float64).reshape(-1, 4)
    x0, y0 = np.clip(b[:, 0], 0, width), np.clip(b[:, 1], 0, height)
    x1 = np.clip(b[:, 0] + b[:, 2], 0, width)
    y1 = np.clip(b[:, 1] + b[:, 3], 0, height)
    return np.stack([x0, y0, x1 - x0, y1 - y0], 1).astype(np.float32)


def random_homography(
    rng: np.random.Generator, anchor_xywh, perspective: float, rotate_deg: float
) -> np.ndarray:
    """A projective transform moving the anchor box's corners by up to `perspective` of its
    size, with a small roll about its centre: a board seen from another place."""
    x, y, w, h = (float(v) for v in anchor_xywh)
    source = box_corners([[x, y, w, h]])[0].astype(np.float32)
    shift = rng.uniform(-perspective, perspective, (4, 2)) * np.array([w, h])
    angle = np.radians(rng.uniform(-rotate_deg, rotate_deg))
    centre = np.array([x + w / 2, y + h / 2])
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    target = (source + shift - centre) @ rotation.T + centre
    return cv2.getPerspectiveTransform(source, target.astype(np.float32)).astype(np.float64)


def cut_by_frame_edge(
    image: np.ndarray, box_xywh: np.ndarray, rng: np.random.Generator, config: AugmentConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The image as a frame whose edge cuts the box: beyond the edge, the edge's row or
    column repeats (what extract_crops reads past a frame's border). Also returns the
    frame's extent (x0, y0, x1, y1), unbounded on the three other sides."""
    x, y, w, h = (float(v) for v in box_xywh)
    side = rng.choice(4, p=[0.5, 1 / 6, 1 / 6, 1 / 6])  # top, bottom, left, right
    visible = rng.uniform(config.min_cut_visible, 0.9)
    out = image.copy()
    rows, cols = image.shape[:2]
    frame = np.array([-np.inf, -np.inf, np.inf, np.inf])
    if side == 0:
        edge = int(np.clip(round(y + (1 - visible) * h), 0, rows - 1))
        out[:edge] = image[edge]
        frame[1] = edge
    elif side == 1:
        edge = int(np.clip(round(y + visible * h), 1, rows))
        out[edge:] = image[edge - 1]
        frame[3] = edge
    elif side == 2:
        edge = int(np.clip(round(x + (1 - visible) * w), 0, cols - 1))
        out[:, :edge] = image[:, edge : edge + 1]
        frame[0] = edge
    else:
        edge = int(np.clip(round(x + visible * w), 1, cols))
        out[:, edge:] = image[:, edge - 1 : edge]
        frame[2] = edge
    return out, frame


def warp_with_boxes(
    image: np.ndarray, boxes_xywh: np.ndarray, homography: np.ndarray, size_wh: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Warp the image (edges replicated) and transform its boxes the same way."""
    warped = cv2.warpPerspective(
        image, homography, (int(size_wh[0]), int(size_wh[1])), flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )  # fmt: skip
    return warped, transform_boxes(boxes_xywh, homography)


def motion_blur(image: np.ndarray, length: float) -> np.ndarray:
    """Horizontal motion blur: the paper's 1 x l box filter (eq. 1); l < 2 leaves it as is."""
    size = int(round(length))
    if size < 2:
        return image
    return cv2.blur(image, (size, 1), borderType=cv2.BORDER_REPLICATE)


def photometric(image: np.ndarray, rng: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    """Brightness, contrast and white balance: one lookup table per channel (cheap)."""
    mean = float(image.mean())
    contrast = rng.uniform(*config.contrast)
    gains = rng.uniform(*config.brightness) * (
        1 + rng.uniform(-config.colour_gain, config.colour_gain, 3)
    )
    levels = np.arange(256, dtype=np.float32)[:, None]
    table = ((levels - mean) * contrast + mean) * gains[None].astype(np.float32)
    table = np.clip(table, 0, 255).astype(np.uint8)[None]  # (1, 256, 3)
    return cv2.LUT(np.ascontiguousarray(image), table)


_GRAIN_SIZE = 512


@lru_cache(maxsize=1)
def _grain_bank() -> np.ndarray:
    return np.random.default_rng(0).standard_normal((_GRAIN_SIZE, _GRAIN_SIZE, 3), np.float32)


def _grain(rng: np.random.Generator, shape) -> np.ndarray:
    """Unit Gaussian noise of `shape`: a random window of a fixed bank (drawing fresh noise
    for every sample took most of the augmentation time)."""
    h, w = shape[:2]
    if h > _GRAIN_SIZE or w > _GRAIN_SIZE or len(shape) != 3 or shape[2] != 3:
        return rng.standard_normal(shape, dtype=np.float32)
    y, x = int(rng.integers(0, _GRAIN_SIZE - h + 1)), int(rng.integers(0, _GRAIN_SIZE - w + 1))
    return _grain_bank()[y : y + h, x : x + w]


def sensor(image: np.ndarray, rng: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    """Sensor noise and (often) compression artefacts, at the frame's own pixel scale."""
    noise = rng.uniform(0, config.max_noise)
    if noise > 0.5:
        grain = _grain(rng, image.shape) * np.float32(noise)
        image = np.clip(image + grain, 0, 255).astype(np.uint8)
    if rng.random() < config.jpeg_probability and min(image.shape[:2]) >= 8:
        quality = int(rng.integers(30, 90))
        ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            image = cv2.imdecode(data, cv2.IMREAD_COLOR)
    return image


def degrade(
    image: np.ndarray, rng: np.random.Generator, config: AugmentConfig, px_per_reference: float
) -> np.ndarray:
    """Sweep-like degradation of an image whose pixels are `px_per_reference` reference-frame
    pixels (blur lengths are drawn in reference pixels): motion blur, defocus, noise, JPEG."""
    if rng.random() < config.blur_probability:
        image = motion_blur(image, rng.uniform(0, config.max_blur) * px_per_reference)
    if rng.random() < config.defocus_probability:
        sigma = rng.uniform(0.3, 1.2) * max(px_per_reference, 0.5)
        image = cv2.GaussianBlur(image, (0, 0), sigma)
    return sensor(image, rng, config)


def pyramid(image: np.ndarray, levels: int) -> list[np.ndarray]:
    """The image and its Gaussian half-size reductions, so that shrinking a sample never
    needs a big area resize (interpolating by a factor >= 0.5 from the right level)."""
    out = [image]
    while len(out) < levels and min(out[-1].shape[:2]) >= 16:
        out.append(cv2.pyrDown(out[-1]))
    return out


def _level(levels: list[np.ndarray], scale: float) -> tuple[np.ndarray, float]:
    """The pyramid level to sample at `scale` (output px per base px) and its own factor."""
    index = int(np.clip(np.floor(np.log2(1.0 / max(scale, 1e-6))), 0, len(levels) - 1))
    factor = levels[index].shape[1] / levels[0].shape[1]
    return levels[index], factor


def jitter_boxes(boxes_xywh: np.ndarray, rng: np.random.Generator, amount: float) -> np.ndarray:
    """Boxes moved and resized by up to `amount` of their size (imprecise tracked ROIs)."""
    b = np.asarray(boxes_xywh, np.float64).reshape(-1, 4)
    w, h = b[:, 2], b[:, 3]
    grow = np.exp(rng.uniform(-amount, amount, (len(b), 2)))
    shift = rng.uniform(-amount, amount, (len(b), 2)) * np.stack([w, h], 1)
    cx, cy = b[:, 0] + w / 2 + shift[:, 0], b[:, 1] + h / 2 + shift[:, 1]
    nw, nh = w * grow[:, 0], h * grow[:, 1]
    return np.stack([cx - nw / 2, cy - nh / 2, nw, nh], 1).astype(np.float32)


def _log_uniform(rng, low, high):
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def _translation(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def classifier_crop(
    levels: list[np.ndarray],
    box_xywh,
    rng: np.random.Generator,
    config: AugmentConfig,
    size_hw: tuple[int, int],
    margin: float,
) -> np.ndarray:
    """One augmented training crop (h, w, 3) of the box in a frame-like photo (its pyramid).

    The box is resized to a random sweep-scale height (in reference-frame pixels), warped by
    a random perspective, motion-blurred and degraded there, then jittered and cropped
    exactly as inference crops it.
    """
    box = np.asarray(box_xywh, np.float64)
    reference = config.reference_width / levels[0].shape[1]  # reference px per photo px
    if config.resize:
        target_h = _log_uniform(rng, config.min_height, config.max_height)
    else:  # the board as the photo shows it, in reference-frame pixels
        target_h = box[3] * reference
    # A small survey board is not blown up past twice its reference size.
    scale = min(target_h / max(box[3], 1.0), 2.0 * reference)
    source, factor = _level(levels, scale)
    to_sweep = np.diag([scale / factor, scale / factor, 1.0])  # level px -> sweep px
    box_level = box * factor
    box_sweep = transform_boxes(box_level[None], to_sweep)[0]
    warp = random_homography(rng, box_sweep, config.perspective, config.rotate_deg)
    # Only the part of the sweep image that the jittered crop can reach is rendered.
    region = crop_regions(box_sweep[None], margin + 1.5 * config.jitter + 0.1)[0]
    origin = np.floor(region[:2])
    size = (int(np.ceil(region[2] - origin[0])) + 1, int(np.ceil(region[3] - origin[1])) + 1)
    homography = _translation(-origin[0], -origin[1]) @ warp @ to_sweep
    sweep, warped = warp_with_boxes(source, box_level[None], homography, size)
    sweep = degrade(sweep, rng, config, 1.0)
    boxes = jitter_boxes(warped, rng, config.jitter)
    if config.cut_probability > 0 and rng.random() < config.cut_probability:
        sweep, frame = cut_by_frame_edge(sweep, warped[0], rng, config)
        boxes = _within(boxes, frame)  # a detector's box stops at the frame's edge
    crop = extract_crops(sweep, boxes, size_hw, margin)[0]
    return photometric(crop, rng, config)


def _within(boxes_xywh: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """The boxes cut to a frame's extent (x0, y0, x1, y1)."""
    b = np.asarray(boxes_xywh, np.float64).reshape(-1, 4)
    x0, y0 = np.maximum(b[:, 0], frame[0]), np.maximum(b[:, 1], frame[1])
    x1, y1 = np.minimum(b[:, 0] + b[:, 2], frame[2]), np.minimum(b[:, 1] + b[:, 3], frame[3])
    return np.stack([x0, y0, np.maximum(x1 - x0, 1), np.maximum(y1 - y0, 1)], 1).astype(np.float32)


def random_background_box(
    width: float, height: float, boards: np.ndarray, rng: np.random.Generator, tries: int = 20
) -> np.ndarray | None:
    """A board-shaped box of the photo that overlaps no board (IoU < 0.2), or None."""
    for _ in range(tries):
        h = _log_uniform(rng, 0.03, 0.4) * height
        w = min(h * _log_uniform(rng, 0.4, 3.0), 0.9 * width)
        box = np.array([rng.uniform(0, width - w), rng.uniform(0, height - h), w, h])
        if len(boards) == 0 or iou_matrix(box[None], boards).max() < 0.2:
            return box
    return None


def _start_offset(rng, tile: int, canvas: int) -> int:
    """How far the first tile starts before the canvas edge (a random crop of the tiling)."""
    return int(rng.integers(0, tile - canvas + 1 if tile > canvas else tile))


def tile_mosaic(
    images: list[list[np.ndarray]],
    boxes: list[np.ndarray],
    rng: np.random.Generator,
    canvas_wh: tuple[int, int],
    scale: float,
    min_kept: float = 0.6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A canvas tiled with random images (pyramids) shrunk by `scale` (a mosaic, as YOLO
    trains with):
    survey boards become as small as sweep boards while the canvas stays full of real
    surroundings. Returns (canvas, boxes, ignored): boards cut by a tile edge to less than
    `min_kept` of their area are `ignored` (neither board nor background)."""
    canvas_w, canvas_h = int(canvas_wh[0]), int(canvas_wh[1])
    base_h, base_w = images[0][0].shape[:2]
    tile_w, tile_h = max(4, round(base_w * scale)), max(4, round(base_h * scale))
    canvas = np.empty((canvas_h, canvas_w, 3), np.uint8)
    kept, ignored = [], []
    top = -_start_offset(rng, tile_h, canvas_h)
    while top < canvas_h:
        left = -_start_offset(rng, tile_w, canvas_w)
        while left < canvas_w:
            index = int(rng.integers(len(images)))
            image, factor = _level(images[index], scale)
            sx = tile_w / (image.shape[1] / factor)
            sy = tile_h / (image.shape[0] / factor)
            tile = cv2.resize(image, (tile_w, tile_h), interpolation=cv2.INTER_LINEAR)
            cx0, cy0 = max(0, left), max(0, top)
            cx1, cy1 = min(canvas_w, left + tile_w), min(canvas_h, top + tile_h)
            canvas[cy0:cy1, cx0:cx1] = tile[cy0 - top : cy1 - top, cx0 - left : cx1 - left]
            b = np.asarray(boxes[index], np.float64).reshape(-1, 4)
            if len(b):
                moved = np.stack([b[:, 0] * sx + left, b[:, 1] * sy + top, b[:, 2] * sx,
                                  b[:, 3] * sy], 1)  # fmt: skip
                cut = clip_boxes(moved - [cx0, cy0, 0, 0], cx1 - cx0, cy1 - cy0) + [cx0, cy0, 0, 0]
                share = cut[:, 2] * cut[:, 3] / np.maximum(moved[:, 2] * moved[:, 3], 1e-6)
                kept.append(cut[share >= min_kept])
                ignored.append(cut[(share < min_kept) & (cut[:, 2] * cut[:, 3] > 0)])
            left += tile_w
        top += tile_h

    def stack(rows):
        return np.concatenate(rows).astype(np.float32) if rows else np.zeros((0, 4), np.float32)

    return canvas, stack(kept), stack(ignored)


def locator_sample(
    images: list[list[np.ndarray]],
    boxes: list[np.ndarray],
    rng: np.random.Generator,
    config: AugmentConfig,
    canvas_wh: tuple[int, int],
    scale_range: tuple[float, float],
    px_per_reference: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One locator training canvas: a mosaic at a random scale, warped by a random mild
    perspective (boxes follow), motion-blurred and degraded. (canvas, boxes, ignored)."""
    scale = _log_uniform(rng, *scale_range)
    canvas, kept, ignored = tile_mosaic(images, boxes, rng, canvas_wh, scale)
    width, height = canvas_wh
    warp = random_homography(rng, (0, 0, width, height), config.perspective / 2, config.rotate_deg)
    canvas = cv2.warpPerspective(
        canvas, warp, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    kept = clip_boxes(transform_boxes(kept, warp), width, height)
    ignored = clip_boxes(transform_boxes(ignored, warp), width, height)
    canvas = photometric(degrade(canvas, rng, config, px_per_reference), rng, config)
    return canvas, kept[kept[:, 3] > 0], ignored[ignored[:, 3] > 0]
