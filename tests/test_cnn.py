"""The cnn detector family: augmentation geometry, training on a tiny survey, weights files."""

import cv2
import numpy as np
import pytest
import torch

from sweeploc_cli.errors import InputError
from sweeploc_cli.vision import cnn_detector
from sweeploc_cli.vision.cnn_augment import (
    AugmentConfig,
    classifier_crop,
    cut_by_frame_edge,
    locator_sample,
    motion_blur,
    pyramid,
    random_homography,
    warp_with_boxes,
)
from sweeploc_cli.vision.cnn_model import decode_boxes, extract_crops
from sweeploc_cli.vision.cnn_train import locator_targets
from sweeploc_cli.vision.detector import NullProgress

TINY_PARAMS = {
    "work_width": 160,
    "locator_canvas": [96, 96],
    "locator_epochs": 1,
    "locator_steps_per_epoch": 2,
    "locator_batch": 2,
    "locator_width": 8,
    "classifier_width": 8,
    "classifier_steps": 1,
    "classifier_batch": 16,
}


@pytest.fixture(scope="module")
def tiny_build(tmp_path_factory):
    """A cnn detector trained for a few steps on a 12-photo survey of the tiny site."""
    from helpers import TINY_SITE

    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.sim.survey import survey_site
    from sweeploc_cli.vision.survey_data import SurveyData

    site = load_site(TINY_SITE)
    ids = [lm.id for lm in site.landmarks]
    root = tmp_path_factory.mktemp("cnn")
    survey_site(site, root / "survey", per_landmark=3, seed=0)
    survey = SurveyData.load(root / "survey", ids)
    out = root / "detector"
    out.mkdir()
    metrics = cnn_detector.build(site, survey, out, dict(TINY_PARAMS), NullProgress())
    return ids, survey, out, metrics


def test_build_writes_the_weights_their_onnx_copies_and_reports_metrics(tiny_build):
    ids, _, out, metrics = tiny_build
    names = sorted(p.name for p in out.iterdir())
    assert names[-1] == "cnn.pt" and len(names) == 4
    assert {n.split("-", 1)[1] for n in names[:-1]} == {
        "cnn_classifier.onnx",
        "cnn_locator.onnx",
        "cnn_meta.json",
    }
    assert len(metrics["locator_loss"]) == 1 and len(metrics["classifier_loss"]) == 1
    assert np.isfinite(metrics["classifier_loss"][0])
    assert metrics["elapsed_s"]["total"] > 0
    state = torch.load(out / "cnn.pt", weights_only=True)
    assert state["meta"]["landmark_ids"] == ids
    assert state["meta"]["format"] == "sweeploc.cnn-detector"


def test_classify_and_detect_shapes(tiny_build):
    ids, survey, out, _ = tiny_build
    detector = cnn_detector.load(out, ids, {})
    image = survey.images[0].read()
    boxes = np.array([[10, 20, 40, 20], [50, 30, 30, 30], [0, 0, 160, 120]], np.float32)
    probs = detector.classify(image, boxes)
    assert probs.shape == (3, len(ids) + 1) and probs.dtype == np.float32
    assert np.allclose(probs.sum(1), 1.0, atol=1e-5)
    assert detector.classify(image, np.zeros((0, 4))).shape == (0, len(ids) + 1)
    found, found_probs = detector.detect(image)
    assert found.dtype == np.float32 and found_probs.dtype == np.float32
    assert found.ndim == 2 and found.shape[1] == 4
    assert found_probs.shape == (len(found), len(ids) + 1)
    # A frame of another size: boxes come back in its own pixels.
    big = cv2.resize(image, (320, 240))
    found, _ = detector.detect(big)
    assert np.all(found[:, 0] >= 0) and np.all(found[:, 0] + found[:, 2] <= 320 + 1e-3)


def test_weights_round_trip(tiny_build, tmp_path):
    ids, survey, out, _ = tiny_build
    image = survey.images[1].read()
    boxes = survey.images[1].boxes
    first = cnn_detector.load(out, ids, {})
    copy = tmp_path / "mine.pt"
    copy.write_bytes((out / "cnn.pt").read_bytes())
    second = cnn_detector.load(tmp_path / "elsewhere", ids, {"weights": str(copy)})
    assert np.allclose(first.classify(image, boxes), second.classify(image, boxes), atol=1e-6)


def test_weights_for_other_landmarks_are_refused(tiny_build, tmp_path):
    ids, _, out, _ = tiny_build
    with pytest.raises(
        InputError, match="trained for 4 landmarks, the site has 5.*not trained: extra"
    ):
        cnn_detector.load_weights_file(out / "cnn.pt", ids + ["extra"])
    with pytest.raises(InputError, match="same 4 landmarks in another order"):
        cnn_detector.load_weights_file(out / "cnn.pt", ids[::-1])
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file at all")
    with pytest.raises(InputError, match="not a SweepLoc cnn weights file"):
        cnn_detector.load_weights_file(junk, ids)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(InputError, match="not a SweepLoc cnn weights file"):
        cnn_detector.load_weights_file(other, ids)
    with pytest.raises(InputError, match="no file"):
        cnn_detector.load(tmp_path, ids, {})


def test_warp_moves_boxes_with_the_image():
    from scipy import ndimage

    rng = np.random.default_rng(3)
    box = np.array([[60.0, 50.0, 70.0, 30.0]])
    for _ in range(5):
        image = np.zeros((160, 200), np.float32)
        for x, y in ((60, 50), (130, 50), (130, 80), (60, 80)):  # the box's corners
            image[y, x] = 255
        warp = random_homography(rng, box[0], perspective=0.2, rotate_deg=10)
        warped, moved = warp_with_boxes(image, box, warp, (200, 160))
        # Where each painted corner went: the weighted centre of its blob after the warp.
        blobs, count = ndimage.label(warped > 1, structure=np.ones((3, 3)))
        assert count == 4
        spots = np.array(ndimage.center_of_mass(warped, blobs, range(1, count + 1)))[:, ::-1]
        low, high = spots.min(0), spots.max(0)
        # The transformed box is the box around the transformed corners.
        assert np.allclose(low, moved[0, :2], atol=0.5)
        assert np.allclose(high, moved[0, :2] + moved[0, 2:], atol=0.5)


def test_motion_blur_is_horizontal():
    image = np.zeros((21, 21), np.uint8)
    image[10, 10] = 210
    blurred = motion_blur(image, 7)
    assert np.count_nonzero(blurred[10]) == 7 and blurred[10, 10] == 30
    assert np.count_nonzero(blurred) == 7  # nothing leaks to other rows
    assert motion_blur(image, 1) is image


def _board_image():
    """A dark photo with one bright board and its box."""
    image = np.full((120, 160, 3), 30, np.uint8)
    image[40:60, 50:100] = 220
    return image, np.array([50.0, 40.0, 50.0, 20.0])


def test_classifier_crop_is_aligned_with_its_box():
    image, box = _board_image()
    still = AugmentConfig(
        reference_width=160, perspective=0.0, rotate_deg=0.0, jitter=0.0, max_blur=0.0,
        brightness=(1.0, 1.0), contrast=(1.0, 1.0), colour_gain=0.0, max_noise=0.0,
        jpeg_probability=0.0, min_height=20, max_height=20, defocus_probability=0.0,
    )  # fmt: skip
    crop = classifier_crop(pyramid(image, 3), box, np.random.default_rng(0), still, (32, 64), 0.25)
    # Margin 0.25 of 32 rows: the board fills rows ~5.3-26.7 and columns ~10.7-53.3.
    assert crop[8:24, 14:50].min() > 200
    assert crop[:3].max() < 60 and crop[:, :7].max() < 60 and crop[:, -7:].max() < 60
    same = extract_crops(image, box[None], (32, 64), 0.25)[0]
    assert np.abs(crop.astype(int) - same.astype(int)).max() <= 2


def test_a_frame_edge_cuts_the_board_as_extract_crops_reads_past_it():
    image, box = _board_image()
    rng = np.random.default_rng(3)
    sides = set()
    for _ in range(40):
        cut, frame = cut_by_frame_edge(image, box, rng, AugmentConfig(min_cut_visible=0.5))
        bounded = np.flatnonzero(np.isfinite(frame))
        assert len(bounded) == 1
        side = int(bounded[0])
        sides.add(side)
        edge = int(frame[side])
        if side == 1:  # the top: rows above the edge repeat the edge row
            assert 40 < edge <= 50 and (cut[:edge] == image[edge]).all()
        elif side == 3:  # the bottom
            assert 50 <= edge <= 58 and (cut[edge:] == image[edge - 1]).all()
        elif side == 0:
            assert 50 < edge <= 75 and (cut[:, :edge] == image[:, edge : edge + 1]).all()
        else:
            assert 75 <= edge <= 95 and (cut[:, edge:] == image[:, edge - 1 : edge]).all()
    assert sides == {0, 1, 2, 3}


def test_a_cut_crop_centres_on_the_board_left_in_the_frame():
    image, box = _board_image()
    image = image + np.random.default_rng(0).integers(0, 20, image.shape, np.uint8)  # texture
    cut = AugmentConfig(
        reference_width=160, perspective=0.0, rotate_deg=0.0, jitter=0.0, max_blur=0.0,
        brightness=(1.0, 1.0), contrast=(1.0, 1.0), colour_gain=0.0, max_noise=0.0,
        jpeg_probability=0.0, min_height=20, max_height=20, defocus_probability=0.0,
        cut_probability=1.0,
    )  # fmt: skip
    for seed in range(8):
        crop = classifier_crop(
            pyramid(image, 3), box, np.random.default_rng(seed), cut, (32, 64), 0.25
        )
        # The box stops at the edge, so the crop is centred on the board's visible part ...
        assert crop[12:20, 24:40].min() > 200
        # ... and past the edge, in the margin, one row or column repeats.
        grey = crop.astype(int).sum(2)
        repeated = [
            np.ptp(grey[:4], 0).max(), np.ptp(grey[-4:], 0).max(),
            np.ptp(grey[:, :6], 1).max(), np.ptp(grey[:, -6:], 1).max(),
        ]  # fmt: skip
        assert min(repeated) <= 3


def test_locator_sample_keeps_boxes_on_boards():
    image, box = _board_image()
    rng = np.random.default_rng(1)
    for _ in range(5):
        canvas, boxes, _ = locator_sample(
            [pyramid(image, 3)], [box[None]], rng, AugmentConfig(max_blur=0, jpeg_probability=0,
            max_noise=0), (96, 96), (0.3, 0.8), 1.0,
        )  # fmt: skip
        grey = canvas.mean(2)
        for x, y, w, h in boxes:
            if w > 6 and h > 6:
                inner = grey[
                    int(y + h / 2) - 1 : int(y + h / 2) + 2, int(x + w / 2) - 2 : int(x + w / 2) + 3
                ]
                assert inner.mean() > 1.5 * np.median(grey)


def test_locator_targets_decode_to_their_boxes():
    boxes = np.array([[20.0, 12.0, 30.0, 16.0], [60.0, 40.0, 12.0, 8.0]], np.float32)
    heat, dist, weight, mask = locator_targets(boxes, np.zeros((0, 4)), (24, 24))
    assert heat.max() == 1.0 and (heat == 1.0).sum() == 2 and mask.all()
    output = torch.from_numpy(np.concatenate([np.log(heat / (1 - heat + 1e-6) + 1e-6)[None], dist]))
    found, scores = decode_boxes(output, 10, 0.5)
    order = np.argsort(found[:, 0])
    assert np.allclose(found[order], boxes, atol=1e-3)
    ignored = locator_targets(boxes[:1], boxes[1:], (24, 24))[3]
    assert ignored[10:12, 15:18].max() == 0.0 and ignored[0, 0] == 1.0


def test_the_onnx_runtime_matches_torch_and_needs_no_torch(tiny_build):
    import subprocess
    import sys

    ids, survey, out, _ = tiny_build
    with_torch = cnn_detector.load(out, ids, {"engine": "torch"})
    with_onnx = cnn_detector.load(out, ids, {})
    assert type(with_onnx).__name__ == "OnnxCnnDetector"
    for image in (survey.images[0].read(), survey.images[5].read()):
        boxes = survey.images[0].boxes
        assert np.allclose(
            with_torch.classify(image, boxes), with_onnx.classify(image, boxes), atol=1e-4
        )
        b1, p1 = with_torch.detect(image)
        b2, p2 = with_onnx.detect(image)
        assert b1.shape == b2.shape and np.allclose(b1, b2, atol=0.05)
        assert np.allclose(p1, p2, atol=1e-4)
    script = (
        "import sys; from sweeploc_cli.vision import cnn_detector as c; "
        f"c.load({str(out)!r}, {ids!r}, {{}}); print('torch' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.stdout.strip() == "False", done.stderr


def test_a_survey_over_the_memory_budget_trains_from_a_file_with_the_same_pixels(
    tiny_build, monkeypatch
):
    """Issue 18: an airport's survey decodes to 20 GB; past the budget the pyramids go to a
    temporary file, and the training reads back exactly what it would have kept in memory."""
    from sweeploc_cli.vision import cnn_train
    from sweeploc_cli.vision.pyramid_store import PyramidFile, decoded_bytes

    _, survey, out, metrics = tiny_build
    images = list(survey.images)
    in_memory = cnn_train.prepare_images(images, 800, 512)
    in_file = cnn_train.prepare_images(images, 800, 512, budget_bytes=0)
    assert isinstance(in_memory.classifier, list) and isinstance(in_file.classifier, PyramidFile)
    for kept, stored in ((in_memory.classifier, in_file.classifier),
                         (in_memory.locator, in_file.locator)):  # fmt: skip
        assert len(stored) == len(kept) == len(images)
        for a, b in zip(kept, stored, strict=True):
            assert [x.shape for x in a] == [x.shape for x in b]
            assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
            b[0][0, 0] = 0  # a read-back level is the caller's own (writable) array
    assert in_file.classifier[-1:][0][0].flags.writeable
    width, height = images[0].width, images[0].height
    real = sum(x.nbytes for x in in_memory.classifier[0] + in_memory.locator[0])
    assert decoded_bytes(width, height, 512, 800) == pytest.approx(real, rel=0.02)
    # the whole build from the file gives the very same detector
    monkeypatch.setattr(cnn_train, "MEMORY_BUDGET_BYTES", 0)
    from helpers import TINY_SITE

    from sweeploc_cli.models.site import load_site

    again = out.parent / "from-file"
    again.mkdir()
    from_file = cnn_detector.build(load_site(TINY_SITE), survey, again, dict(TINY_PARAMS),
                                   NullProgress())  # fmt: skip
    assert from_file["locator_loss"] == metrics["locator_loss"]
    assert from_file["classifier_loss"] == metrics["classifier_loss"]
