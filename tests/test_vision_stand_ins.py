"""The oracle detector, the IoU tracker and the Tenengrad identifier on their own."""

import cv2
import numpy as np
import pytest
from helpers import TINY_SITE

from sweeploc_cli.models.site import load_site
from sweeploc_cli.stagekit.tracks import merge_fragments
from sweeploc_plugins.detect_oracle import OracleDetector, _confusion_targets
from sweeploc_plugins.identify_tenengrad import _eta, tenengrad


def test_tenengrad_falls_with_motion_blur():
    rng = np.random.default_rng(0)
    patch = (rng.random((60, 80)) * 255).astype(np.uint8)
    patch = cv2.resize(cv2.resize(patch, (20, 15)), (80, 60), interpolation=cv2.INTER_NEAREST)
    values = [tenengrad(patch)]
    for length in (3, 9, 21):  # paper eq. 1: horizontal box filters of growing length
        values.append(tenengrad(cv2.blur(patch, (length, 1))))
    assert all(a > b for a, b in zip(values, values[1:], strict=False))
    assert tenengrad(np.zeros((2, 2), np.uint8)) == 0.0


def test_eta_weights_sharp_rois_and_is_not_one_hot():
    k = 4
    sharp_right = np.array([0.7, 0.1, 0.1, 0.05, 0.05])  # K landmarks + background
    blurred_wrong = np.array([0.1, 0.7, 0.1, 0.05, 0.05])
    probs = np.stack([sharp_right, blurred_wrong])
    eta = _eta(probs, np.array([900.0, 100.0]), "log")
    assert eta.shape == (k,) and np.isclose(eta.sum(), 1.0)
    assert eta.argmax() == 0  # the sharp ROI leads
    assert eta.max() < 0.95  # raw Tenengrad weights (eq. 6 literally) would make it one-hot
    linear = _eta(probs, np.array([900.0, 100.0]), "linear")
    assert linear.argmax() == 0 and np.isclose(linear.sum(), 1.0)
    equal = _eta(probs, np.array([0.0, 0.0]), "log")  # no texture at all: equal weights
    assert np.isclose(equal[0], equal[1])


@pytest.mark.parametrize("per", ["appearance", "detection"])
def test_oracle_confusion_rate_is_what_was_asked(per):
    site = load_site(TINY_SITE)
    ids = [lm.id for lm in site.landmarks]
    # 400 appearances of 8 frames each, landmarks cycling
    rows = [(frame, (frame // 8) % len(ids), [0, 0, 10, 10]) for frame in range(0, 3200)]
    conf = {"confusion": 0.15, "confusion_per": per}
    wrong = _confusion_targets(site, ids, rows, conf, np.random.default_rng(1))
    share = np.mean([w is not None for w in wrong])
    assert 0.11 < share < 0.19
    assert all(w != r[1] for w, r in zip(wrong, rows, strict=True) if w is not None)
    if per == "appearance":  # one decision per appearance: all its frames agree
        for start in range(0, 3200, 8):
            assert len({wrong[i] for i in range(start, start + 8)}) == 1


def test_oracle_is_never_a_default():
    assert OracleDetector.preference < 0


def test_fragments_of_one_board_are_joined_but_different_boards_are_not():
    sequence = np.array([0, 0, 1, 1, 2, 2])
    frames = np.array([1, 2, 5, 6, 5, 6])
    boxes = np.array([[100, 50, 20, 10]] * 6, float)
    bearings = np.array([40.0, 40.2, 40.5, 40.4, 80.0, 80.1])  # 0 and 1: one board; 2: another
    merged = merge_fragments(sequence, frames, boxes, bearings, max_bearing_gap_deg=2.0)
    assert merged[0] == merged[2] and merged[4] != merged[0]
    overlapping = merge_fragments(
        np.array([0, 1]), np.array([3, 3]), boxes[:2], np.array([40.0, 40.1]), 2.0
    )
    assert overlapping[0] != overlapping[1]  # two boxes in one frame are two boards


def test_the_bearing_averages_the_rois_near_the_optical_axis():
    """A board at bearing 121 seen while the camera turns at 30 deg/s: each ROI's heading plus
    offset is its bearing, here with +-1 degree of box error that alternates frame by frame.
    The window's mean cancels it; a box cut by the image edge (its centre is biased) and boxes
    beyond the window are left out; a window of 0 is the key frame's bearing alone."""
    from types import SimpleNamespace

    from sweeploc_plugins.identify_tenengrad import TenengradIdentifier

    focal, cx, width = 692.8, 399.5, 800
    ctx = SimpleNamespace(
        video=SimpleNamespace(frame_time=lambda f: np.asarray(f, float) / 30.0),
        compass=SimpleNamespace(heading_at=lambda t, smooth_s=0.2: 100.0 + 30.0 * np.asarray(t)),
        camera=SimpleNamespace(cx=cx, focal_px=focal, width=width),
    )
    frames = np.arange(0, 40)
    headings = 100.0 + frames  # 30 deg/s at 30 fps
    error = np.where(frames % 2 == 0, 1.0, -1.0)
    offsets = 121.0 - headings + error
    centres = cx + focal * np.tan(np.radians(offsets))
    boxes = np.stack([centres - 20, np.full(40, 200.0), np.full(40, 40.0), np.full(40, 30.0)], 1)
    boxes[21, 0] = 0.0  # cut by the left edge (only its box, not its bearing, matters here)
    arrays = {"box_xywh": boxes, "frame_index": frames}
    rows = np.arange(40)
    key = int(np.argmin(np.abs(offsets)))  # frame 21: offset 0 from the truth, +/-1 error
    key_bearing = headings[key] + offsets[key]
    stage = TenengradIdentifier({"bearing_window_deg": 9.5})
    bearing, used = stage._window_bearing(ctx, arrays, rows, float(key_bearing))
    near = (np.abs(offsets) <= 9.5) & (boxes[:, 0] > 1)
    assert used == int(near.sum()) and not near[21]
    assert abs(bearing - 121.0) < abs(key_bearing - 121.0) / 5
    alone = TenengradIdentifier({"bearing_window_deg": 0.0})._window_bearing(
        ctx, arrays, rows, float(key_bearing)
    )
    assert alone == (key_bearing, 1)


def test_a_sweep_whose_view_spans_more_than_a_turn_orders_its_last_boards_last():
    """Issue 17 (tuning set ml183, q007): a 350-degree clockwise sweep with a 60-degree lens
    meets the board it started on again at its end. Its bearing alone sorts that second
    sighting first; the compass's unwrapped turn by the key frame's time puts it last, and a
    board seen at the start keeps its place."""
    from types import SimpleNamespace

    from sweeploc_cli.models.compass import CompassTrack
    from sweeploc_plugins.identify_tenengrad import _sweep_angles

    t = np.linspace(0.0, 7.0, 71)
    compass = CompassTrack(t, np.mod(20.0 + 50.0 * t, 360.0))  # 350 degrees in 7 s
    ctx = SimpleNamespace(compass=compass, camera=SimpleNamespace(hfov_deg=60.0))
    # The same board (bearing 355) at the left edge of the first frame and centred at 6.7 s;
    # another board (bearing 100) centred at 1.6 s.
    angles = _sweep_angles(ctx, [355.0, 100.0, 355.0], [0.0, 1.6, 6.7], "cw")
    assert list(np.round(angles, 3)) == [10.0, 115.0, 370.0]
    backwards = CompassTrack(t, np.mod(20.0 - 50.0 * t, 360.0))
    ccw = SimpleNamespace(compass=backwards, camera=ctx.camera)
    angles = _sweep_angles(ccw, [45.0, 300.0, 45.0], [0.0, 1.6, 6.7], "ccw")
    assert list(np.round(angles)) == [10.0, 115.0, 370.0]
