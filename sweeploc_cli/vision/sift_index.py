"""The feature index of the sift detector: reference images of every landmark and their features.

References per landmark are its board rendering (`make_signboard`, which also renders a real
venue's own logo files) and crops of its boxes in the survey photos. Every reference is
described once with OpenCV's SIFT; the index is one `sift_index.npz` (no pickles) plus
`sift_index.json` (schema, descriptor kind, counts). docs/detector-sift.md describes the layout.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path

import cv2
import numpy as np

from sweeploc_cli.core.files import write_npz_atomic
from sweeploc_cli.errors import InputError
from sweeploc_cli.geometry.boxes import iou

INDEX_NPZ = "sift_index.npz"
INDEX_JSON = "sift_index.json"
INDEX_SCHEMA = "sweeploc.sift_index"
INDEX_SCHEMA_VERSION = 1

KIND_BOARD = 0  # the board rendering
KIND_BOARD_BLURRED = 1  # the rendering with horizontal motion blur (sweeps blur while turning)
KIND_SURVEY = 2  # a crop of a survey photo
KIND_BACKGROUND = 3  # a survey photo with its boards masked out: walls, floor, ceiling
THUMB_W, THUMB_H = 24, 12  # colour thumbnail of a board: what is left of a 14 px tall board


@dataclass
class Reference:
    """One reference image (grey) of landmark `landmark`; corners (4, 2) of the board in it."""

    image: np.ndarray
    landmark: int
    kind: int
    corners: np.ndarray
    mask: np.ndarray | None = None  # where features may be found (None: everywhere)
    thumbnail: np.ndarray | None = None  # (THUMB_H, THUMB_W, 3) Lab of the board's box


@dataclass
class SiftIndex:
    """All reference features, stacked; arrays as saved in sift_index.npz."""

    landmark_ids: list[str]
    descriptors: np.ndarray  # (N, 128) uint8 raw SIFT (RootSIFT is applied when matching)
    keypoint_xy: np.ndarray  # (N, 2) float32 pixels of the reference group's base reference
    keypoint_size: np.ndarray  # (N,) float32 SIFT keypoint diameter in reference pixels
    keypoint_angle: np.ndarray  # (N,) float32 degrees
    reference_id: np.ndarray  # (N,) int32
    reference_landmark: np.ndarray  # (R,) int32 landmark index (site order); K = background
    reference_kind: np.ndarray  # (R,) int8 KIND_*
    reference_size: np.ndarray  # (R, 2) int32 width, height px
    reference_corners: np.ndarray  # (R, 4, 2) float32 board corners, clockwise from top-left
    # (R,) int32: references of one group share keypoint coordinates (a board rendering, its
    # blurred copies and the survey crops registered onto it), so one fit uses all their matches
    reference_group: np.ndarray
    reference_thumbnail: np.ndarray  # (R, THUMB_H, THUMB_W, 3) uint8 Lab; zeros for background

    @property
    def descriptor_landmark(self) -> np.ndarray:
        """(N,) landmark index of every descriptor."""
        return self.reference_landmark[self.reference_id]

    def save(self, folder: Path, info: dict) -> None:
        write_npz_atomic(
            folder / INDEX_NPZ,
            compressed=False,
            arrays=dict(
                landmark_ids=np.array(self.landmark_ids, dtype=str),
                descriptors=self.descriptors,
                keypoint_xy=self.keypoint_xy,
                keypoint_size=self.keypoint_size,
                keypoint_angle=self.keypoint_angle,
                reference_id=self.reference_id,
                reference_landmark=self.reference_landmark,
                reference_kind=self.reference_kind,
                reference_size=self.reference_size,
                reference_corners=self.reference_corners,
                reference_group=self.reference_group,
                reference_thumbnail=self.reference_thumbnail,
            ),
        )
        header = {"schema": INDEX_SCHEMA, "schema_version": INDEX_SCHEMA_VERSION, **info}
        (folder / INDEX_JSON).write_text(json.dumps(header, indent=1, allow_nan=False))

    @classmethod
    def load(cls, folder: str | Path) -> tuple[SiftIndex, dict]:
        folder = Path(folder)
        try:
            header = json.loads((folder / INDEX_JSON).read_text())
            with np.load(folder / INDEX_NPZ, allow_pickle=False) as npz:
                arrays = {name: npz[name] for name in npz.files}
        except FileNotFoundError:
            raise InputError(f"{folder} holds no sift index (build the site again)") from None
        except (OSError, ValueError) as exc:
            raise InputError(f"sift index in {folder} cannot be read: {exc}") from None
        if (
            header.get("schema") != INDEX_SCHEMA
            or header.get("schema_version") != INDEX_SCHEMA_VERSION
            or set(arrays) != {f.name for f in fields(cls)}
        ):
            raise InputError(f"sift index in {folder} has an unknown layout; rebuild the site")
        ids = [str(v) for v in arrays.pop("landmark_ids")]
        return cls(landmark_ids=ids, **arrays), header


def make_sift(contrast_threshold: float, max_features: int = 0, edge_threshold: float = 10.0):
    return cv2.SIFT_create(
        nfeatures=int(max_features),
        contrastThreshold=float(contrast_threshold),
        edgeThreshold=float(edge_threshold),
    )


def describe(sift: cv2.SIFT, gray: np.ndarray, mask: np.ndarray | None = None):
    """SIFT keypoints as arrays: xy (n, 2), size (n,), angle (n,), descriptors (n, 128) uint8."""
    keypoints, desc = sift.detectAndCompute(gray, mask)
    if not keypoints:
        empty = np.zeros((0,), np.float32)
        return np.zeros((0, 2), np.float32), empty, empty, np.zeros((0, 128), np.uint8)
    xy = np.array([k.pt for k in keypoints], np.float32)
    size = np.array([k.size for k in keypoints], np.float32)
    angle = np.array([k.angle for k in keypoints], np.float32)
    # OpenCV's SIFT descriptors are floats holding integers 0..255: uint8 loses nothing.
    return xy, size, angle, np.clip(np.rint(desc), 0, 255).astype(np.uint8)


def root_sift(desc_u8: np.ndarray) -> np.ndarray:
    """RootSIFT (Arandjelovic & Zisserman 2012): L1-normalise, then square root, as float32."""
    desc = desc_u8.astype(np.float32)
    desc /= np.maximum(desc.sum(axis=1, keepdims=True), 1e-6)
    return np.sqrt(desc)


def thumbnail(image_bgr: np.ndarray, box) -> np.ndarray | None:
    """The box (x, y, w, h) of a BGR image as a THUMB_W x THUMB_H Lab thumbnail, or None."""
    x, y, w, h = (float(v) for v in box)
    x0, y0 = int(max(0, np.floor(x))), int(max(0, np.floor(y)))
    x1 = int(min(image_bgr.shape[1], np.ceil(x + w)))
    y1 = int(min(image_bgr.shape[0], np.ceil(y + h)))
    if image_bgr.ndim != 3 or x1 - x0 < 2 or y1 - y0 < 2:
        return None
    small = cv2.resize(image_bgr[y0:y1, x0:x1], (THUMB_W, THUMB_H), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(cv2.GaussianBlur(small, (3, 3), 0), cv2.COLOR_BGR2LAB)


def _box_corners(x0, y0, x1, y1) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float32)


def _fit_size(image: np.ndarray, corners: np.ndarray, min_h: int, max_side: int):
    """Resize so the height is at least min_h and no side exceeds max_side; corners follow."""
    h, w = image.shape[:2]
    scale = max(1.0, min_h / h)
    scale = min(scale, max_side / max(h * scale, w * scale) * scale)
    if abs(scale - 1.0) < 1e-3:
        return image, corners
    size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC
    return cv2.resize(image, size, interpolation=interp), corners * scale


def board_references(landmark, index: int, params: dict) -> list[Reference]:
    """The rendering of landmark's board, and horizontally blurred copies of it."""
    from sweeploc_cli.sim.signboards import make_signboard

    board = make_signboard(landmark, int(params["board_width_px"]))
    h, w = board.shape[:2]
    corners = _box_corners(0, 0, w, h)
    gray = cv2.cvtColor(board, cv2.COLOR_BGR2GRAY)
    thumb = thumbnail(board, (0, 0, w, h))
    refs = [Reference(gray, index, KIND_BOARD, corners, thumbnail=thumb)]
    for fraction in params["board_blur_fractions"]:
        # Blur length as a share of the board height: 0.2 is a 6 px blur on a 30 px board.
        k = int(round(fraction * h))
        if k >= 2:
            blurred = cv2.blur(board, (k, 1), borderType=cv2.BORDER_REPLICATE)
            gray = cv2.cvtColor(blurred, cv2.COLOR_BGR2GRAY)
            thumb = thumbnail(blurred, (0, 0, w, h))
            refs.append(Reference(gray, index, KIND_BOARD_BLURRED, corners, thumbnail=thumb))
    return refs


def background_references(survey, params: dict, progress_advance=None) -> list[Reference]:
    """Evenly chosen survey photos with every box (and a margin) masked out.

    Their features label the venue's own walls, floors and ceilings: a frame feature whose
    nearest reference is background casts no vote (negative examples for the ratio test).
    """
    count = min(len(survey.images), int(params["background_photos"]))
    chosen = set(np.linspace(0, len(survey.images) - 1, count).round().astype(int).tolist())
    refs = []
    for image_no, photo in enumerate(survey.images):
        if image_no in chosen:
            gray = cv2.cvtColor(photo.read(), cv2.COLOR_BGR2GRAY)
            mask = np.full(gray.shape, 255, np.uint8)
            for x, y, w, h in photo.boxes:
                m = 0.25  # SIFT's support region reaches past a keypoint: mask boards widely
                x0, y0 = int(max(0, x - m * w - 8)), int(max(0, y - m * h - 8))
                mask[y0 : int(y + h + m * h + 8), x0 : int(x + w + m * w + 8)] = 0
            h_img, w_img = gray.shape
            corners = _box_corners(0, 0, w_img, h_img)
            refs.append(Reference(gray, len(survey.landmark_ids), KIND_BACKGROUND, corners, mask))
        if progress_advance is not None:
            progress_advance(1, photo.path.name)
    return refs


def survey_references(survey, params: dict, progress_advance=None) -> list[Reference]:
    """Crops (with a margin) of the survey boxes, the largest `survey_crops_per_landmark` each."""
    margin = float(params["crop_margin"])
    cap = int(params["survey_crops_per_landmark"])
    min_h = int(params["crop_min_height_px"])
    by_landmark: dict[int, list] = {}
    for image_no, photo in enumerate(survey.images):
        for box, label in zip(photo.boxes, photo.labels, strict=True):
            if box[3] >= params["crop_min_box_px"]:
                by_landmark.setdefault(int(label), []).append((box[2] * box[3], image_no, box))
    chosen = {}
    for label, items in by_landmark.items():
        for _, image_no, box in sorted(items, key=lambda t: -t[0])[:cap]:
            chosen.setdefault(image_no, []).append((label, box))
    refs = []
    for image_no, photo in enumerate(survey.images):
        if image_no in chosen:
            refs += _crops(photo, chosen[image_no], margin, min_h, params)
        if progress_advance is not None:
            progress_advance(1, photo.path.name)
    return refs


def _crops(photo, items, margin, min_h, params) -> list[Reference]:
    image = photo.read()
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    height, width = gray.shape
    refs = []
    for label, (x, y, w, h) in items:
        x0 = int(max(0, np.floor(x - margin * w)))
        y0 = int(max(0, np.floor(y - margin * h)))
        x1 = int(min(width, np.ceil(x + w + margin * w)))
        y1 = int(min(height, np.ceil(y + h + margin * h)))
        corners = _box_corners(x - x0, y - y0, x + w - x0, y + h - y0)
        crop, corners = _fit_size(
            gray[y0:y1, x0:x1], corners, min_h, int(params["max_reference_side_px"])
        )
        thumb = thumbnail(image, (x, y, w, h))
        refs.append(Reference(np.ascontiguousarray(crop), label, KIND_SURVEY, corners, None, thumb))
    return refs


def index_references(references: list[Reference], landmark_ids, params: dict, progress=None):
    """Describe every reference with SIFT, register survey crops onto their board, stack."""
    sift = make_sift(params["contrast_threshold"], params["max_features_per_reference"])
    background = make_sift(params["contrast_threshold"], params["background_features_per_photo"])
    advance = progress.task("describe references (SIFT)", len(references)) if progress else None
    feats = []
    for ref in references:
        if ref.kind == KIND_BACKGROUND:
            feats.append(list(describe(background, ref.image, ref.mask)))
        else:
            feats.append(_on_board(describe(sift, ref.image), ref.corners))
        if advance is not None:
            names = [*landmark_ids, "background"]
            advance(1, names[ref.landmark])
    group, corners = _register_all(references, feats, landmark_ids, params, progress)
    parts = [(*f, np.full(len(f[0]), n, np.int32)) for n, f in enumerate(feats)]
    xy, size, angle, desc, ref_id = (np.concatenate(col) for col in zip(*parts, strict=True))
    return SiftIndex(
        landmark_ids=list(landmark_ids),
        descriptors=desc.reshape(-1, 128),
        keypoint_xy=xy.reshape(-1, 2).astype(np.float32),
        keypoint_size=size.astype(np.float32),
        keypoint_angle=angle.astype(np.float32),
        reference_id=ref_id.astype(np.int32),
        reference_landmark=np.array([r.landmark for r in references], np.int32),
        reference_kind=np.array([r.kind for r in references], np.int8),
        reference_size=np.array([r.image.shape[1::-1] for r in references], np.int32),
        reference_corners=np.stack(corners).astype(np.float32),
        reference_group=group,
        reference_thumbnail=np.stack(
            [
                r.thumbnail
                if r.thumbnail is not None
                else np.zeros((THUMB_H, THUMB_W, 3), np.uint8)
                for r in references
            ]
        ),
    )


def _on_board(feats, corners) -> list:
    """Only the keypoints on the board: a crop's margin shows the wall (wood, tiles), whose
    features would otherwise match every wall in a sweep."""
    xy = feats[0]
    (x0, y0), (x1, y1) = corners.min(0), corners.max(0)
    inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
    return [column[inside] for column in feats]


def _register_all(references, feats, landmark_ids, params, progress):
    """Reference groups: each board's renderings, plus the survey crops registered onto it.

    A registered crop's keypoints are moved into board pixels (feats is updated in place).
    Later passes match the still unregistered crops against the board *and* the crops
    registered so far, so views too oblique for the rendering join through a nearer view.
    """
    group = np.arange(len(references), dtype=np.int32)
    corners = [ref.corners for ref in references]
    boards: dict[int, list[int]] = {}  # landmark -> its renderings (one coordinate frame)
    for n, ref in enumerate(references):
        if ref.kind in (KIND_BOARD, KIND_BOARD_BLURRED):
            boards.setdefault(ref.landmark, []).append(n)
    for members in boards.values():
        group[members] = members[0]
    pending = [n for n, ref in enumerate(references) if ref.kind == KIND_SURVEY]
    if not params["register_survey"] or not pending:
        return group, corners
    advance = progress.task("register survey crops onto boards", len(pending)) if progress else None
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    for _ in range(int(params["register_passes"])):
        unregistered = []
        for n in pending:
            members = boards.get(references[n].landmark)
            base = members[0] if members else -1
            model = np.nonzero(group == base)[0]
            h = None
            if len(model):
                xy = np.concatenate([feats[m][0] for m in model])
                desc = np.concatenate([feats[m][3] for m in model])
                h = _register(matcher, feats[n], xy, desc, corners[base], references[n], params)
            if h is None:
                unregistered.append(n)
                continue
            moved = list(feats[n])
            moved[0] = cv2.perspectiveTransform(feats[n][0][None], h)[0]
            feats[n] = _on_board(moved, corners[base])  # drops the wall of an oblique view
            group[n] = base
            corners[n] = corners[base]
            if advance is not None:
                advance(1, landmark_ids[references[n].landmark])
        if len(unregistered) == len(pending):
            break
        pending = unregistered
    if advance is not None:
        advance(len(pending), "not registered")
    return group, corners


def _register(matcher, crop_feats, board_xy, board_desc, board_corners, crop: Reference, params):
    """The homography crop -> board pixels, if the crop's features agree on one; else None.

    Registered crops share the board's coordinates, so a frame's matches to the board and to
    every registered view of it are verified together (Lowe's multi-view model, 2001).
    """
    xy, _, _, desc = crop_feats
    if len(desc) < params["register_min_inliers"] or len(board_desc) < 2:
        return None
    pairs = matcher.knnMatch(root_sift(desc), root_sift(board_desc), k=2)
    good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < 0.8 * m[1].distance]
    if len(good) < params["register_min_inliers"]:
        return None
    src = xy[[m.queryIdx for m in good]]
    dst = board_xy[[m.trainIdx for m in good]]
    h, mask = cv2.findHomography(src, dst, cv2.USAC_MAGSAC, 6.0)
    if h is None or int(mask.sum()) < params["register_min_inliers"]:
        return None
    # The board's corners seen in the crop must cover the annotated box: a wrong homography
    # fits some features and throws the board elsewhere.
    try:
        quad = cv2.perspectiveTransform(board_corners[None], np.linalg.inv(h))[0]
    except np.linalg.LinAlgError:
        return None
    if not cv2.isContourConvex(quad):
        return None
    box = crop.corners
    return h if iou(_xywh(quad.min(0), quad.max(0)), _xywh(box[0], box[2])) >= 0.5 else None


def _xywh(corner0, corner1) -> np.ndarray:
    return np.concatenate([corner0, np.asarray(corner1) - corner0])
