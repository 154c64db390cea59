"""Detector family `sift`: training-free landmark detection by local-feature matching.

Frame features (OpenCV SIFT, compared as RootSIFT) are matched against one FLANN index over
the features of every landmark's references and of the venue's bare walls (sift_index.py). A
match passes Lowe's ratio test against the nearest feature of a *different* landmark or the
background (a landmark has many references, so the plain second neighbour is usually the same
landmark). Matches are grouped by reference group (a board and the survey crops registered
onto it) and verified by a RANSAC affine fit (a homography when there are enough inliers); the
board corners, projected into the frame, give the box. A colour-thumbnail cue helps name small
boards. docs/detector-sift.md describes the mapping to K+1 probabilities and the measurements.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from sweeploc_cli.errors import InputError
from sweeploc_cli.geometry.boxes import iou
from sweeploc_cli.vision.detector import LandmarkDetector, empty_detections
from sweeploc_cli.vision.sift_index import (
    KIND_BACKGROUND,
    KIND_SURVEY,
    SiftIndex,
    background_references,
    board_references,
    describe,
    index_references,
    make_sift,
    root_sift,
    survey_references,
    thumbnail,
)

DETECTOR_VERSION = 1
DEFAULT_PARAMS = {
    # Reference images (docs/detector-sift.md has the measurements behind these values).
    "board_width_px": 256,  # width of the rendered board reference
    "board_blur_fractions": [0.1, 0.25, 0.5],  # renderings blurred horizontally by this x height
    "survey_crops_per_landmark": 1000,  # the largest boxes of each landmark in the survey
    "crop_margin": 0.1,  # share of the box added on each side of a survey crop (SIFT support)
    "crop_min_box_px": 12,  # survey boxes shorter than this are skipped
    "crop_min_height_px": 96,  # smaller crops are upscaled to this height before SIFT
    "max_reference_side_px": 256,
    "contrast_threshold": 0.02,  # SIFT's (OpenCV default 0.04; lower finds more on boards)
    "max_features_per_reference": 800,
    "register_survey": True,  # map survey crops into their board's coordinates (one model)
    "register_min_inliers": 10,
    "register_passes": 3,  # later passes register crops onto crops registered before
    "background_photos": 200,  # survey photos whose walls and floors become negatives
    "background_features_per_photo": 300,
}
DEFAULT_OPTIONS = {
    "ratio": 0.95,  # Lowe ratio against the nearest feature of another landmark or background
    "knn": 8,  # neighbours searched per frame feature
    "flann_checks": 48,
    "upscale": 1.0,  # frame resize before SIFT in detect() (1.5: +1 pt recall, 1.6x time)
    "contrast_threshold": 0.02,  # SIFT threshold on frames and ROIs
    "edge_threshold": 20.0,  # SIFT's edge-response limit (OpenCV 10; higher keeps more)
    "min_inliers": 3,  # RANSAC inliers a reference group needs to become a detection
    "ransac_px": 4.0,  # reprojection threshold, frame pixels (after upscale)
    "homography_min_inliers": 12,  # fewer: an affine model only
    "support_half": 3.1,  # inliers at which p_background = 0.5
    "support_scale": 1.0,  # logistic width of that mapping, inliers
    "vote_weight": 0.25,  # weight of a soft nearest-neighbour vote next to an inlier
    "overlap_iou": 0.3,  # boxes of different landmarks overlapping this much are one board
    # The board-colour cue (hand-written, not SIFT): a tiny Lab thumbnail of the box against
    # every reference's; at 12-20 px SIFT finds a handful of features, colour survives.
    "colour_weight": 0.3,  # its evidence, in inliers, for the best-matching landmark (0: off)
    "colour_tau": 1.0,  # rms Lab difference over which that evidence falls by e
    "box_margin": 0.15,  # classify(): the box is enlarged by this share on each side
    "classify_height_px": 96,  # classify(): ROI resized to this height before SIFT
}
_MAX_FOREGROUND = 0.995  # even a strong match is wrong now and then: never p_background = 0
_MAX_GROUPS = 40  # references verified per call, by match count (bounds the RANSAC time)
# A board's sides stay near vertical (little roll); its top and bottom slope in perspective.
_MAX_LEAN_DEG = 25.0
_MAX_SLOPE_DEG = 50.0


def build(site, survey, out_dir, params, progress) -> dict:
    """Render boards, crop survey boxes, describe them all once and save sift_index.npz."""
    params = {**DEFAULT_PARAMS, **(params or {})}
    started = time.perf_counter()
    cv2.setRNGSeed(int(params.get("seed", 0)))  # RANSAC in the registration: repeatable builds
    ids = [lm.id for lm in site.landmarks]
    if survey is not None and list(survey.landmark_ids) != ids:
        raise InputError("the survey's landmark ids differ from the site's")
    advance = progress.task("render board references", len(ids))
    refs = []
    for i, landmark in enumerate(site.landmarks):
        refs += board_references(landmark, i, params)
        advance(1, landmark.id)
    if survey is not None:
        advance = progress.task("crop survey boxes", len(survey.images))
        refs += survey_references(survey, params, advance)
        advance = progress.task("background features", len(survey.images))
        refs += background_references(survey, params, advance)
    index = index_references(refs, ids, params, progress)
    per_landmark = np.bincount(index.descriptor_landmark, minlength=len(ids) + 1)
    refs_per_landmark = np.bincount(index.reference_landmark, minlength=len(ids) + 1)
    metrics = {
        "references": len(refs),
        "descriptors": int(len(index.descriptors)),
        "min_references_per_landmark": int(refs_per_landmark[:-1].min()),
        "min_descriptors_per_landmark": int(per_landmark[:-1].min()),
        "background_descriptors": int(per_landmark[-1]),
        "survey_crops_registered": int(
            np.sum(
                (index.reference_kind == KIND_SURVEY)
                & (index.reference_group != np.arange(len(refs)))
            )
        ),
        "build_s": round(time.perf_counter() - started, 2),
    }
    index.save(Path(out_dir), {"descriptor": "rootsift", "params": params, **metrics})
    return metrics


def load(folder, landmark_ids, options=None) -> SiftDetector:
    """The detector of the index in `folder`; options: see DEFAULT_OPTIONS."""
    index, _ = SiftIndex.load(folder)
    if list(index.landmark_ids) != list(landmark_ids):
        raise InputError(
            f"sift index in {folder} was built for landmarks {_short(index.landmark_ids)}, "
            f"not {_short(landmark_ids)}: rebuild the site"
        )
    # The detect stage's conf also holds its own settings (schedule, delta): take ours only.
    chosen = {k: v for k, v in (options or {}).items() if k in DEFAULT_OPTIONS}
    return SiftDetector(index, _checked({**DEFAULT_OPTIONS, **chosen}))


_MAY_BE_ZERO = ("vote_weight", "box_margin", "colour_weight")
_LOWER_BOUNDS = {"knn": 1, "flann_checks": 1, "min_inliers": 3, "homography_min_inliers": 4}


def _checked(options: dict) -> dict:
    """Options as floats/ints, each positive (ratio and overlap_iou at most 1)."""
    out = {}
    for key, value in options.items():
        kind = type(DEFAULT_OPTIONS[key])
        try:
            number = kind(value)
        except (TypeError, ValueError):
            raise InputError(f"sift option {key}={value!r} is not a number") from None
        low = _LOWER_BOUNDS.get(key, 0)
        too_big = key in ("ratio", "overlap_iou") and number > 1
        if number < low or (number == 0 and key not in _MAY_BE_ZERO) or too_big:
            raise InputError(f"sift option {key}={value!r} is out of range")
        out[key] = number
    return out


def _short(ids) -> str:
    ids = list(ids)
    return ",".join(ids[:4]) + (f",... ({len(ids)})" if len(ids) > 4 else "")


class SiftDetector(LandmarkDetector):
    name = "sift"

    def __init__(self, index: SiftIndex, options: dict):
        super().__init__(index.landmark_ids)
        self.index = index
        self.options = options
        self.sift = make_sift(options["contrast_threshold"], 0, options["edge_threshold"])
        self._desc_landmark = index.descriptor_landmark
        self._desc_group = index.reference_group[index.reference_id]
        # cv2.flann_Index is the FLANN kd-forest behind cv2.FlannBasedMatcher, used directly
        # because it returns neighbour arrays instead of per-match Python objects. Its trees
        # are randomised by OpenCV's RNG: a fixed seed makes detections repeatable.
        cv2.setRNGSeed(0)
        self._flann = cv2.flann_Index(root_sift(index.descriptors), dict(algorithm=1, trees=4))
        boards = index.reference_kind != KIND_BACKGROUND
        self._thumb_landmark = index.reference_landmark[boards]
        self._thumbs = _thumb_vectors(index.reference_thumbnail[boards])

    # --- matching ---------------------------------------------------------------------------

    def _match(self, desc_u8: np.ndarray):
        """Matches of frame features: (query rows, index rows, votes).

        (query, index) pairs pass the ratio test; a query feature may match several
        reference groups of its landmark (each once), so every group's verification sees all
        of that landmark's evidence. votes (n, 2): per query feature the landmark of its
        nearest reference (-1 for background) and a soft weight 1 - d1/d2 (0 when d1 = d2).
        """
        k = min(int(self.options["knn"]), len(self._desc_landmark))
        if len(desc_u8) == 0 or k < 1:
            return np.zeros(0, int), np.zeros(0, int), np.zeros((len(desc_u8), 2))
        idx, dist2 = self._flann.knnSearch(
            root_sift(desc_u8), k, params=dict(checks=int(self.options["flann_checks"]))
        )
        dist = np.sqrt(np.maximum(dist2, 0))
        lm = self._desc_landmark[idx]
        other = lm != lm[:, :1]
        # The nearest other landmark (or background); none among the k: the k-th distance.
        j = np.where(other.any(1), other.argmax(1), k - 1)
        d2 = np.maximum(dist[np.arange(len(idx)), j], 1e-9)
        background = len(self.landmark_ids)
        ok = (lm == lm[:, :1]) & (lm < background) & (dist < self.options["ratio"] * d2[:, None])
        voter = np.where(lm[:, 0] < background, lm[:, 0], -1)
        votes = np.stack([voter, np.clip(1.0 - dist[:, 0] / d2, 0.0, 1.0) * (voter >= 0)], 1)
        q, col = np.nonzero(ok)
        rows = idx[q, col]
        group = self._desc_group[rows]
        _, keep = np.unique(q * (len(self.index.reference_landmark) + 1) + group, return_index=True)
        return q[keep], rows[keep], votes

    def _verify(self, q, rows, xy, size_limit):
        """Geometric verification per reference group: landmark -> (inliers, quad (4, 2))."""
        ref = self._desc_group[rows]
        counts = np.bincount(ref, minlength=len(self.index.reference_landmark))
        found: dict[int, tuple[int, np.ndarray]] = {}
        for r in np.argsort(-counts)[:_MAX_GROUPS]:
            if counts[r] < self.options["min_inliers"]:
                break
            sel = ref == r
            landmark = int(self.index.reference_landmark[r])
            if landmark in found and found[landmark][0] >= counts[r]:
                continue
            fit = self._fit(self.index.keypoint_xy[rows[sel]], xy[q[sel]], r, size_limit)
            if fit is not None and fit[0] > found.get(landmark, (0, None))[0]:
                found[landmark] = fit
        return found

    def _fit(self, src, dst, ref, size_limit):
        """RANSAC affine (then homography with enough inliers) and the board quad, or None."""
        src = np.ascontiguousarray(src, np.float32)
        dst = np.ascontiguousarray(dst, np.float32)
        thr = float(self.options["ransac_px"])
        model, mask = cv2.estimateAffine2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=thr)
        if model is None:
            return None
        inliers = int(mask.sum())
        corners = self.index.reference_corners[ref]
        quad = cv2.transform(corners[None], model)[0]
        if inliers >= self.options["homography_min_inliers"]:
            h, hmask = cv2.findHomography(src, dst, cv2.USAC_MAGSAC, thr)
            if h is not None and int(hmask.sum()) >= inliers:
                h_quad = cv2.perspectiveTransform(corners[None], h)[0]
                if _plausible(h_quad, corners, size_limit):
                    return int(hmask.sum()), h_quad
        if inliers < self.options["min_inliers"] or not _plausible(quad, corners, size_limit):
            return None
        return inliers, quad

    # --- probabilities ----------------------------------------------------------------------

    def _p_foreground(self, support: float) -> float:
        z = (support - self.options["support_half"]) / self.options["support_scale"]
        return float(1.0 / (1.0 + np.exp(-z)))

    def _row(self, support: float, weights: np.ndarray) -> np.ndarray:
        """K+1 probabilities: p_fg from the winner's support, shared in proportion to weights."""
        p_fg = min(self._p_foreground(support), _MAX_FOREGROUND)
        row = np.zeros(self.num_classes, np.float64)
        weights = weights + 1e-3  # every landmark keeps a little mass
        row[:-1] = p_fg * weights / weights.sum()
        row[-1] = 1.0 - p_fg
        return row.astype(np.float32)

    def _votes(self, votes, xy=None, box=None) -> np.ndarray:
        """Soft votes per landmark, of the query features inside box (x, y, w, h) if given."""
        keep = votes[:, 0] >= 0
        if box is not None:
            x, y, w, h = box
            keep &= (xy[:, 0] >= x) & (xy[:, 0] <= x + w) & (xy[:, 1] >= y) & (xy[:, 1] <= y + h)
        lm = votes[keep, 0].astype(int)
        return np.bincount(lm, votes[keep, 1], minlength=len(self.landmark_ids))

    def _colour(self, frame_bgr: np.ndarray, box) -> np.ndarray:
        """Colour evidence per landmark: colour_weight * exp(-(d_k - d_best) / colour_tau)."""
        k = len(self.landmark_ids)
        weight = float(self.options["colour_weight"])
        thumb = thumbnail(frame_bgr, box) if weight > 0 and len(self._thumbs) else None
        if thumb is None:
            return np.zeros(k)
        rms = np.sqrt(np.mean((self._thumbs - _thumb_vectors(thumb[None])) ** 2, axis=1))
        best = np.full(k, np.inf)
        np.minimum.at(best, self._thumb_landmark, rms)
        return weight * np.exp(-(best - best.min()) / float(self.options["colour_tau"]))

    # --- the contract -----------------------------------------------------------------------

    def detect(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        gray = _gray(frame_bgr)
        height, width = gray.shape
        scale = float(self.options["upscale"])
        if scale != 1.0:
            gray = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
        xy, _, _, desc = describe(self.sift, gray)
        q, rows, votes = self._match(desc)
        found = self._verify(q, rows, xy, (gray.shape[1], gray.shape[0]))
        xy = xy / scale
        cands = []
        for landmark, (inliers, quad) in found.items():
            box = _clip_box(quad / scale, width, height)
            if box is not None:
                cands.append((float(inliers), landmark, box))
        if not cands:
            return empty_detections(self.num_classes)
        boxes, rows = [], []
        for support, landmark, box, absorbed in resolve_overlaps(
            cands, self.options["overlap_iou"]
        ):
            weights = self._votes(votes, xy, box) * self.options["vote_weight"]
            weights += self._colour(frame_bgr, box)
            weights[landmark] += support
            for other, other_support in absorbed.items():
                weights[other] = max(weights[other], other_support)
            boxes.append(box)
            rows.append(self._row(support, weights))
        return np.array(boxes, np.float32).reshape(-1, 4), np.stack(rows)

    def classify(self, frame_bgr: np.ndarray, boxes_xywh: np.ndarray) -> np.ndarray:
        boxes = np.asarray(boxes_xywh, np.float32).reshape(-1, 4)
        gray = _gray(frame_bgr)
        rows = []
        for box in boxes:
            crop = _roi(gray, box, self.options["box_margin"], self.options["classify_height_px"])
            if crop is None:
                rows.append(self._row(0.0, self._colour(frame_bgr, box)))
                continue
            xy, _, _, desc = describe(self.sift, crop)
            q, matched, votes = self._match(desc)
            size = (crop.shape[1], crop.shape[0])
            found = self._verify(q, matched, xy, (4 * size[0], 4 * size[1]))
            weights = self._votes(votes) * self.options["vote_weight"]
            for landmark, (inliers, _) in found.items():
                weights[landmark] += inliers
            # p_background from the SIFT evidence alone: any box has a closest colour.
            support = float(weights.max(initial=0.0))
            rows.append(self._row(support, weights + self._colour(frame_bgr, box)))
        return np.stack(rows) if rows else np.zeros((0, self.num_classes), np.float32)


def resolve_overlaps(candidates, overlap_iou: float) -> list:
    """One box per board: (support, landmark, box) candidates -> kept (..., absorbed).

    Boxes of different landmarks that overlap by overlap_iou or more are one board seen as
    two: the stronger is kept, and `absorbed` ({landmark: support}) lists the weaker ones,
    which keep a share of the probability (two look-alike boards are a likely confusion).
    """
    kept: list = []
    for support, landmark, box in sorted(candidates, key=lambda c: -c[0]):
        host = next((k for k in kept if iou(k[2], box) >= overlap_iou), None)
        if host is None:
            kept.append((support, landmark, box, {}))
        elif landmark != host[1]:
            host[3][landmark] = max(host[3].get(landmark, 0.0), support)
    return kept


def _thumb_vectors(thumbs: np.ndarray) -> np.ndarray:
    """Lab thumbnails (n, h, w, 3) as float rows, lightness at half weight (lighting varies)."""
    v = thumbs.astype(np.float32)
    v[..., 0] *= 0.5
    return v.reshape(len(v), -1)


def _gray(frame_bgr: np.ndarray) -> np.ndarray:
    if frame_bgr.ndim == 2:
        return frame_bgr
    return cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2GRAY)


def _roi(gray, box, margin, height_px):
    """The enlarged box cut from gray and resized to height_px tall, or None if empty."""
    x, y, w, h = (float(v) for v in box)
    x0, y0 = int(max(0, np.floor(x - margin * w))), int(max(0, np.floor(y - margin * h)))
    x1 = int(min(gray.shape[1], np.ceil(x + w + margin * w)))
    y1 = int(min(gray.shape[0], np.ceil(y + h + margin * h)))
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    crop = gray[y0:y1, x0:x1]
    scale = float(height_px) / crop.shape[0]
    interp = cv2.INTER_CUBIC if scale > 1 else cv2.INTER_AREA
    return cv2.resize(crop, None, fx=scale, fy=scale, interpolation=interp)


def _plausible(quad: np.ndarray, corners: np.ndarray, size_limit) -> bool:
    """A board-like quad: convex, upright (edges near axis-aligned), sane size and aspect."""
    if not np.all(np.isfinite(quad)) or not cv2.isContourConvex(quad.astype(np.float32)):
        return False
    top, right, bottom, left = (quad[(i + 1) % 4] - quad[i] for i in range(4))
    if top[0] <= 0 or bottom[0] >= 0 or right[1] <= 0 or left[1] >= 0:
        return False  # mirrored or turned over
    slopes = np.degrees(np.arctan2(np.abs([top[1], bottom[1]]), np.abs([top[0], bottom[0]])))
    leans = np.degrees(np.arctan2(np.abs([left[0], right[0]]), np.abs([left[1], right[1]])))
    if slopes.max() > _MAX_SLOPE_DEG or leans.max() > _MAX_LEAN_DEG:
        return False
    w = 0.5 * (np.linalg.norm(top) + np.linalg.norm(bottom))
    h = 0.5 * (np.linalg.norm(left) + np.linalg.norm(right))
    if h < 4 or w < 4 or w > size_limit[0] or h > size_limit[1]:
        return False
    ref_w, ref_h = corners[2] - corners[0]
    aspect = (w / h) / (ref_w / ref_h)
    return 0.25 <= aspect <= 2.0  # a board seen obliquely is narrower, never much wider


def _clip_box(quad, width, height):
    x0, y0 = np.maximum(quad.min(0), 0)
    x1, y1 = np.minimum(quad.max(0), (width, height))
    if x1 - x0 < 3 or y1 - y0 < 3:
        return None
    return [float(x0), float(y0), float(x1 - x0), float(y1 - y0)]
