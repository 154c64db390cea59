"""identify=tenengrad (paper 4.3): one observation per ROI sequence.

For each sequence: the Tenengrad sharpness of every ROI (eq. 2-4, Sobel on the real frame),
the sequence's landmark probabilities eta (eq. 5-6) with sharpness weights normalised to sum
to one, the key frame (ROI centre nearest the image centre) and the bearing: each ROI's compass
heading at its frame time plus its centre's angle off the optical axis, averaged over the
ROIs within `bearing_window_deg` of the axis.

Why the weights are normalised (see docs/stages.md): raw Tenengrad values are in the
hundreds to thousands, so eq. 6 with raw weights makes every softmax in eq. 5 one-hot. With
weights summing to one, `combine="log"` (the default) takes eta = softmax(sum_i w_i log p_i),
a sharpness-weighted geometric mean of the ROI distributions: as confident as one ROI, led
by the sharp ones. `combine="linear"` is eq. 6 on probabilities (a weighted mean), renormalised.

When the ROIs come from a tracker (their probabilities copied from the detection that started
the sequence), each sequence's ROIs are re-scored with the detector's `classify` (paper 4.3:
tracked ROIs are scored without running detection), up to `classify_max_rois` of them spread
evenly over the sequence, in the same single pass over the frames as the sharpness.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.core.settings import Setting
from sweeploc_cli.core.stage import Artifact, Stage
from sweeploc_cli.errors import InputError
from sweeploc_cli.stagekit.detect_stage import detector_for

EPS = 1e-6


class TenengradIdentifier(Stage):
    kind = "identify"
    name = "tenengrad"
    preference = 10  # the default
    # 7: each key frame's turn rate; 6: sweep order across a turn from the time; 5: the
    # bearing averaged over the ROIs near the optical axis
    version = 7
    description = "sharpness-weighted landmark probabilities, key frame and bearing per sequence"
    uses = ("video", "compass", "camera")
    settings = (
        Setting("combine", "log", 'or "linear" (eq. 6 on probabilities)', range="log|linear"),
        Setting(
            "compass_smooth_s",
            0.2,
            "local linear fit of the compass (docs/compass.md measures it)",
            range=">=0",
        ),
        Setting("min_rois", 2, "shorter sequences are too weak to identify", range=">=1"),
        Setting(
            "bearing_window_deg",
            20.0,
            "the bearing is the mean over the sequence's ROIs whose centre is within this angle "
            "of the optical axis (and not cut by the image edge), each its frame's heading plus "
            "its offset; 0: the key frame's alone",
            range="0..90",
        ),
        Setting("drop_border_keyframes", True, "a box cut by the image edge has a biased centre"),
        Setting(
            "rescore", True, "score tracked ROIs with the detector's classify (when it has one)"
        ),
        Setting(
            "classify_max_rois",
            12,
            "per sequence, spread evenly: more adds time, little evidence",
            range=">=1",
        ),
    )

    def run(self, ctx, upstream) -> Artifact:
        if self.conf["combine"] not in ("log", "linear"):
            raise InputError(
                f"identify.combine must be 'log' or 'linear', not {self.conf['combine']!r}"
            )
        track = upstream["track"]
        ids = track.data["landmarks"]
        arrays = track.arrays
        detector = None
        if self.conf["rescore"] and track.data.get("roi_probs") == "start_detection":
            detector = detector_for(ctx, upstream["detect"])
        chosen = (
            _rows_to_classify(arrays, ctx.camera.width, int(self.conf["classify_max_rois"]))
            if detector is not None
            else np.zeros(0, int)
        )
        sharpness, probs = _read_rois(ctx, arrays, detector, chosen)
        width = ctx.camera.width
        observations, etas = [], []
        for seq in np.unique(arrays["sequence"]):
            rows = np.flatnonzero(arrays["sequence"] == seq)
            if len(rows) < int(self.conf["min_rois"]):
                continue
            boxes = arrays["box_xywh"][rows].astype(float)
            centres = boxes[:, :2] + boxes[:, 2:] / 2
            key_row = int(
                np.argmin(np.hypot(centres[:, 0] - ctx.camera.cx, centres[:, 1] - ctx.camera.cy))
            )
            key = rows[key_row]
            kx, ky, kw, kh = arrays["box_xywh"][key].astype(float)
            if self.conf["drop_border_keyframes"] and not _inside_frame(boxes[[key_row]], width)[0]:
                continue
            scored = rows if detector is None else np.intersect1d(rows, chosen)
            eta = _eta(probs[scored], sharpness[scored], self.conf["combine"])
            frame = int(arrays["frame_index"][key])
            t_s = float(ctx.video.frame_time(frame))
            heading = float(
                ctx.compass.heading_at(np.array([t_s]), smooth_s=self.conf["compass_smooth_s"])[0]
            )
            offset = math.degrees(math.atan2(kx + kw / 2 - ctx.camera.cx, ctx.camera.focal_px))
            bearing, frames = self._window_bearing(ctx, arrays, rows, heading + offset)
            top = np.argsort(eta)[::-1][:3]
            observations.append(
                {
                    "sequence": int(seq),
                    "key_frame": frame,
                    "t_s": round(t_s, 4),
                    "heading_deg": round(heading % 360, 3),
                    "turn_rate_deg_per_s": round(float(ctx.compass.turn_rate_at(t_s)), 2),
                    "offset_deg": round(offset, 3),
                    "bearing_deg": round(bearing % 360, 3),
                    "bearing_frames": frames,
                    "box_xywh": [round(float(v), 1) for v in (kx, ky, kw, kh)],
                    "roi_count": int(len(rows)),
                    "sharpness_key": round(float(sharpness[key]), 2),
                    "top": [[ids[i], round(float(eta[i]), 4)] for i in top],
                }
            )
            etas.append(eta)
        duration = ctx.video.last_frame_s
        direction = ctx.compass.direction(0.0, duration)
        angles = _sweep_angles(
            ctx,
            [o["bearing_deg"] for o in observations],
            [o["t_s"] for o in observations],
            direction,
        )
        # The HMM's transitions are defined by the order of rotation (paper 5.2), so the
        # observations go in that order, which is not always key-frame time order.
        order = np.lexsort(([o["t_s"] for o in observations], angles))
        for o, angle in zip(observations, angles, strict=True):
            o["sweep_angle_deg"] = round(float(angle), 3)
        observations = [observations[i] for i in order]
        eta_array = np.array([etas[i] for i in order], np.float32).reshape(-1, len(ids))
        return Artifact(
            data={
                "landmarks": ids,
                "direction": direction,
                "combine": self.conf["combine"],
                "rescored_rois": int(len(chosen)),
                "observations": observations,
            },
            arrays={"eta": eta_array, "sharpness": sharpness.astype(np.float32)},
        )

    def _window_bearing(self, ctx, arrays, rows, key_bearing: float) -> tuple[float, int]:
        """(bearing, ROIs averaged): the circular mean of the bearings of the sequence's ROIs
        near the optical axis, or the key frame's when none is. Averaging the frames in which a
        board crosses the middle lowers the box-centre and compass noise of a single frame (on
        tuning set fp191 the median residual against the truth fell from 0.72 to 0.51
        degrees; docs/stages.md#identify)."""
        window = float(self.conf["bearing_window_deg"])
        if window <= 0:
            return key_bearing, 1
        boxes = arrays["box_xywh"][rows].astype(float)
        inside = _inside_frame(boxes, ctx.camera.width)
        bearings, offsets = _bearings_of_rois(
            ctx, boxes, arrays["frame_index"][rows], float(self.conf["compass_smooth_s"])
        )
        near = inside & (np.abs(offsets) <= window)
        if not near.any():
            return key_bearing, 1
        spread = (bearings[near] - key_bearing + 180.0) % 360.0 - 180.0
        return key_bearing + float(np.mean(spread)), int(near.sum())


def _inside_frame(boxes: np.ndarray, width: int) -> np.ndarray:
    """(N,) the boxes not cut by the left or right image edge (a cut box's centre is biased)."""
    return (boxes[:, 0] > 1) & (boxes[:, 0] + boxes[:, 2] < width - 1)


def _bearings_of_rois(ctx, boxes: np.ndarray, frames: np.ndarray, smooth_s: float):
    """(bearing, offset off the optical axis) in degrees of each ROI: its frame's compass
    heading plus the angle of its centre."""
    headings = ctx.compass.heading_at(np.asarray(ctx.video.frame_time(frames), float), smooth_s)
    centres = boxes[:, 0] + boxes[:, 2] / 2
    offsets = np.degrees(np.arctan2(centres - ctx.camera.cx, ctx.camera.focal_px))
    return headings + offsets, offsets


def _sweep_angles(ctx, bearings_deg, times_s, direction: str) -> np.ndarray:
    """How far the sweep had turned when each bearing was met, from the first frame's edge.

    The bearing gives the angle up to whole turns. A sweep whose view spans more than a turn
    (a 350-degree sweep with a 60-degree lens spans 410) meets the boards it started on a
    second time at its end, so the whole turns come from the key frame's time: the compass's
    unwrapped turn by then. Without it those boards sorted first, out of the order they were
    seen in, and the HMM and the found sequence put them there.
    """
    if not bearings_deg:
        return np.zeros(0)
    compass = ctx.compass
    start = float(compass.heading_at(np.array([0.0]))[0])
    half_view = ctx.camera.hfov_deg / 2 + 5.0  # boards already in the first frame come first
    bearings = np.asarray(bearings_deg, float)
    sign = 1.0 if direction == "cw" else -1.0
    angles = np.mod(sign * (bearings - start) + half_view, 360.0)
    # The turn the view's edge had made at each key frame, unwrapped (the compass's own
    # readings are), plus the half view: where a board at the optical axis would lie.
    times = np.clip(np.asarray(times_s, float), compass.t_s[0], compass.t_s[-1])
    unwrapped = np.interp(times, compass.t_s, compass.heading_deg)
    at_start = float(np.interp(0.0, compass.t_s, compass.heading_deg))
    expected = sign * (unwrapped - at_start) + half_view
    return angles + 360.0 * np.round((expected - angles) / 360.0)


def tenengrad(gray: np.ndarray) -> float:
    """Mean squared Sobel gradient magnitude (eq. 3-4) of a grayscale patch."""
    if gray.shape[0] < 3 or gray.shape[1] < 3:
        return 0.0
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    return float(np.mean(gx * gx + gy * gy))


def _rows_to_classify(arrays, width: int, max_rois: int) -> np.ndarray:
    """Up to max_rois rows per sequence, spread evenly, preferring boxes inside the frame."""
    inside = _inside_frame(arrays["box_xywh"], width)
    chosen = []
    for seq in np.unique(arrays["sequence"]):
        rows = np.flatnonzero(arrays["sequence"] == seq)
        rows = rows[inside[rows]] if inside[rows].any() else rows
        picks = np.unique(np.linspace(0, len(rows) - 1, min(max_rois, len(rows))).round())
        chosen.extend(rows[picks.astype(int)])
    return np.array(sorted(chosen), int)


def _read_rois(ctx, arrays, detector, chosen) -> tuple[np.ndarray, np.ndarray]:
    """(sharpness of every ROI, probs of every ROI), reading each needed frame once, in order.

    Without a detector the probabilities are the track's; with one, the chosen rows are
    re-scored by its classify (the other rows keep the track's). The pixels come from what
    the track stage kept (ctx.roi_pixels) where that holds every region needed; other frames
    are decoded.
    """
    frame_index, boxes = arrays["frame_index"], arrays["box_xywh"]
    sharpness = np.zeros(len(frame_index))
    probs = np.array(arrays["probs"], np.float32)
    rescore = set(int(r) for r in chosen)
    by_frame: dict[int, list[int]] = {}
    for row, frame in enumerate(frame_index):
        by_frame.setdefault(int(frame), []).append(row)
    size = (ctx.camera.width, ctx.camera.height)
    scored: list[list[int]] = []  # the rows of each frame handed to the classifier

    def frames_to_rescore():
        """Each needed frame's pixels once, in order: its ROIs' sharpness, then the rows to
        re-score (per kept region of the frame, or for the whole decoded frame)."""
        for image, (ox, oy), group in _pixel_groups(ctx, by_frame, boxes, rescore, detector):
            gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            for row in group:
                x, y, bw, bh = boxes[row]  # the box in frame pixels, cut to the frame
                x0, y0 = max(0, int(round(x))), max(0, int(round(y)))
                x1, y1 = min(size[0], int(round(x + bw))), min(size[1], int(round(y + bh)))
                if x1 > x0 and y1 > y0:
                    sharpness[row] = tenengrad(gray[y0 - oy : y1 - oy, x0 - ox : x1 - ox])
            rows = [r for r in group if r in rescore]
            if rows:
                scored.append(rows)
                yield image, boxes[rows] - np.array([ox, oy, 0, 0], np.float32)

    if detector is None:
        for _ in frames_to_rescore():
            pass
        return sharpness, probs
    results = detector.classify_batch(frames_to_rescore())  # fills `scored` as it reads
    for rows, rescored in zip(scored, results, strict=True):
        probs[rows] = rescored
    return sharpness, probs


def _pixel_groups(ctx, by_frame, boxes, rescore, detector):
    """(pixels, origin, rows) in frame order: a region the track stage kept, with the rows it
    holds (their box, and what classify reads for a row to re-score), or the decoded frame
    with all its rows when some row is not held."""
    size = (ctx.camera.width, ctx.camera.height)
    plans: dict[int, list | None] = {}
    for index, rows in sorted(by_frame.items()):
        groups: dict[int, tuple] = {}
        for row in rows:
            box = boxes[row : row + 1]
            regions = [np.column_stack([box[:, :2], box[:, :2] + box[:, 2:]])]
            if row in rescore:
                needed = detector.pixels_needed(box)
                if needed is None:
                    groups = {}
                    break
                regions.append(needed)
            found = ctx.roi_pixels.region(index, np.concatenate(regions), size)
            if found is None:
                groups = {}
                break
            groups.setdefault(id(found[1]), (found, []))[1].append(row)
        plans[index] = list(groups.values()) or None
    missing = [index for index, plan in plans.items() if plan is None]
    decoded = ctx.frames(missing) if missing else iter(())
    for index, plan in plans.items():
        if plan is None:
            decoded_index, _, image = next(decoded)
            assert decoded_index == index
            yield image, (0, 0), by_frame[index]
        else:
            for (origin, pixels), rows in plan:
                yield pixels, origin, rows


def _eta(probs: np.ndarray, sharpness: np.ndarray, combine: str) -> np.ndarray:
    """Sequence probability over the K landmarks (background column dropped) from its ROIs."""
    landmark_probs = probs[:, :-1].astype(float)
    landmark_probs /= np.maximum(landmark_probs.sum(axis=1, keepdims=True), EPS)
    total = sharpness.sum()
    weights = sharpness / total if total > 0 else np.full(len(sharpness), 1 / len(sharpness))
    if combine == "linear":
        eta = weights @ landmark_probs
        return eta / eta.sum()
    if combine != "log":
        raise ValueError(f"identify.combine must be 'log' or 'linear', not {combine!r}")
    logits = weights @ np.log(landmark_probs + EPS)
    logits -= logits.max()
    eta = np.exp(logits)
    return eta / eta.sum()


@hookimpl
def sweeploc_register_stages(register):
    register(TenengradIdentifier)
