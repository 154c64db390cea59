"""The training-free sift detector family on the tiny site: build, detect, classify, load."""

import json

import cv2
import numpy as np
import pytest
from helpers import TINY_SITE

from sweeploc_cli.errors import InputError
from sweeploc_cli.geometry.boxes import iou
from sweeploc_cli.models.site import load_site
from sweeploc_cli.sim.signboards import make_signboard
from sweeploc_cli.vision import detector, sift_detector
from sweeploc_cli.vision.survey_data import SurveyData

SIZE = (320, 240)  # frame width, height


def wall(seed: int) -> np.ndarray:
    """A textured BGR frame: smooth noise plus a few rectangles, as walls and doors give."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.random((SIZE[1], SIZE[0], 3)).astype(np.float32), (0, 0), 4)
    frame = (60 + 150 * (noise - noise.min()) / np.ptp(noise)).astype(np.uint8)
    for _ in range(6):
        x, y = rng.integers(0, SIZE[0] - 40), rng.integers(0, SIZE[1] - 40)
        colour = tuple(int(c) for c in rng.integers(30, 220, 3))
        cv2.rectangle(frame, (int(x), int(y)), (int(x + 35), int(y + 30)), colour, -1)
    return frame


def paste(frame: np.ndarray, board: np.ndarray, quad) -> np.ndarray:
    """frame with board perspective-warped onto quad (4 corners, clockwise from top-left)."""
    h, w = board.shape[:2]
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    warp = cv2.getPerspectiveTransform(src, np.float32(quad))
    size = frame.shape[1::-1]
    warped = cv2.warpPerspective(board, warp, size, flags=cv2.INTER_AREA)
    mask = cv2.warpPerspective(np.full((h, w), 255, np.uint8), warp, size) > 127
    out = frame.copy()
    out[mask] = warped[mask]
    return out


def box_of(quad) -> np.ndarray:
    q = np.float32(quad)
    return np.concatenate([q.min(0), q.max(0) - q.min(0)])


# A board slightly turned away: its right side shorter, as a board seen from the left.
QUAD = [[70, 80], [230, 88], [230, 162], [70, 168]]


def write_survey(folder, site) -> SurveyData:
    """Four photos, one board each at a different place and size, in COCO layout."""
    (folder / "images").mkdir(parents=True)
    images, annotations = [], []
    for n, landmark in enumerate(site.landmarks):
        board = make_signboard(landmark, 256)
        x0, y0, width = 30 + 15 * n, 40 + 10 * n, 200 - 20 * n
        quad = [
            [x0, y0],
            [x0 + width, y0 + 4],
            [x0 + width, y0 + width // 2],
            [x0, y0 + width // 2],
        ]
        name = f"images/p{n}.png"
        cv2.imwrite(str(folder / name), paste(wall(100 + n), board, quad))
        images.append({"id": n + 1, "file_name": name, "width": SIZE[0], "height": SIZE[1]})
        annotations.append(
            {"id": n + 1, "image_id": n + 1, "category_id": n + 1, "bbox": box_of(quad).tolist()}
        )
    categories = [{"id": i + 1, "name": lm.id} for i, lm in enumerate(site.landmarks)]
    coco = {"images": images, "annotations": annotations, "categories": categories}
    (folder / "annotations.json").write_text(json.dumps(coco))
    return SurveyData.load(folder, [lm.id for lm in site.landmarks])


class RecordingProgress:
    def __init__(self):
        self.tasks = []

    def task(self, description, total):
        record = {"description": description, "total": total, "done": 0}
        self.tasks.append(record)

        def advance(n=1, info=""):
            record["done"] += n

        return advance


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    site = load_site(TINY_SITE)
    root = tmp_path_factory.mktemp("sift")
    survey = write_survey(root / "survey", site)
    out = root / "index"
    out.mkdir()
    progress = RecordingProgress()
    metrics = sift_detector.build(site, survey, out, {"background_photos": 4}, progress)
    return site, out, metrics, progress


@pytest.fixture(scope="module")
def sift(built):
    site, out, _, _ = built
    return sift_detector.load(out, [lm.id for lm in site.landmarks], {})


def test_family_is_registered_and_declares_its_contract():
    module = detector.family("sift")
    assert module is sift_detector
    assert isinstance(module.DETECTOR_VERSION, int) and isinstance(module.DEFAULT_PARAMS, dict)


def test_build_writes_a_plain_npz_index_and_reports_progress(built):
    site, out, metrics, progress = built
    with np.load(out / "sift_index.npz", allow_pickle=False) as npz:
        assert list(npz["landmark_ids"]) == [lm.id for lm in site.landmarks]
        n = len(npz["descriptors"])
        assert npz["descriptors"].shape == (n, 128) and npz["descriptors"].dtype == np.uint8
        assert npz["keypoint_xy"].shape == (n, 2) and npz["reference_id"].shape == (n,)
        kinds = set(npz["reference_kind"].tolist())
        assert kinds == {0, 1, 2, 3}  # board, blurred board, survey crop, background
        assert npz["reference_corners"].shape == (len(npz["reference_kind"]), 4, 2)
    header = json.loads((out / "sift_index.json").read_text())
    assert header["schema"] == "sweeploc.sift_index" and header["descriptors"] == n
    assert metrics["survey_crops_registered"] >= 3  # crops mapped onto their boards
    assert all(t["done"] == t["total"] > 0 for t in progress.tasks), progress.tasks


def test_detect_finds_a_pasted_board_at_its_box(built, sift):
    site = built[0]
    for k in (0, 2):  # two different boards, on a wall unlike the survey's
        frame = paste(wall(7 + k), make_signboard(site.landmarks[k], 256), QUAD)
        boxes, probs = sift.detect(frame)
        assert boxes.dtype == np.float32 and probs.shape == (len(boxes), 5)
        best = int(np.argmin(probs[:, -1]))
        assert iou(boxes[best], box_of(QUAD)) >= 0.7
        assert probs[best, :-1].argmax() == k and probs[best, -1] < 0.5
        assert np.allclose(probs.sum(1), 1.0, atol=1e-5)


def test_classify_puts_the_pasted_landmark_first(built, sift):
    site = built[0]
    frame = paste(wall(11), make_signboard(site.landmarks[3], 256), QUAD)
    bare = [250, 10, 60, 40]  # a patch of wall beside the board
    probs = sift.classify(frame, np.array([box_of(QUAD), bare], np.float32))
    assert probs.shape == (2, 5) and probs.dtype == np.float32
    assert np.allclose(probs.sum(1), 1.0, atol=1e-5)
    assert probs[0, :-1].argmax() == 3 and probs[0, -1] < 0.5
    assert probs[1].argmax() == 4  # the wall: background
    assert sift.classify(frame, np.zeros((0, 4))).shape == (0, 5)


def test_frame_without_features_gives_empty_detections(sift):
    flat = np.full((SIZE[1], SIZE[0], 3), 128, np.uint8)
    boxes, probs = sift.detect(flat)
    assert boxes.shape == (0, 4) and probs.shape == (0, 5)
    assert boxes.dtype == probs.dtype == np.float32
    row = sift.classify(flat, np.array([[10, 10, 50, 30]]))
    assert np.isclose(row.sum(), 1.0) and row[0].argmax() == 4


def test_load_refuses_an_index_of_other_landmarks(built):
    site, out, _, _ = built
    ids = [lm.id for lm in site.landmarks]
    with pytest.raises(InputError, match="rebuild"):
        sift_detector.load(out, ids[::-1], {})
    with pytest.raises(InputError, match="no sift index"):
        sift_detector.load(out.parent, ids, {})


def test_options_are_checked_and_stage_settings_ignored(built):
    site, out, _, _ = built
    ids = [lm.id for lm in site.landmarks]
    loaded = sift_detector.load(out, ids, {"ratio": 0.8, "schedule": "compass"})
    assert loaded.options["ratio"] == 0.8
    with pytest.raises(InputError, match="ratio"):
        sift_detector.load(out, ids, {"ratio": 1.5})
    with pytest.raises(InputError, match="min_inliers"):
        sift_detector.load(out, ids, {"min_inliers": 2})


def test_overlapping_boxes_of_two_landmarks_are_one_board():
    strong = (12.0, 1, [100, 50, 60, 30])
    weak_same_board = (5.0, 3, [104, 52, 58, 30])
    elsewhere = (4.0, 0, [10, 10, 40, 20])
    kept = sift_detector.resolve_overlaps([weak_same_board, elsewhere, strong], 0.3)
    assert [(k[1], k[3]) for k in kept] == [(1, {3: 5.0}), (0, {})]


def test_build_is_repeatable(built, tmp_path):
    site, out, _, _ = built
    survey = SurveyData.load(out.parent / "survey", [lm.id for lm in site.landmarks])
    sift_detector.build(site, survey, tmp_path, {"background_photos": 4}, detector.NullProgress())
    with np.load(out / "sift_index.npz") as a, np.load(tmp_path / "sift_index.npz") as b:
        assert all(np.array_equal(a[name], b[name]) for name in a.files)
