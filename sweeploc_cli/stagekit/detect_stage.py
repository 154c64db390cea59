"""The detect stage of a built detector (cnn, sift): detection on compass-chosen start frames.

Subclasses name the detector `family`; the rest is shared: the start-frame schedule
(vision/schedule.py), the confidence threshold delta (paper 7.3) on 1 - background
probability, loading the detector once per open site (`ctx.resources`; track=framewise and
identify reuse it through `detector_for`), and a landmark database reduced to a random share
of the site's landmarks (`landmark_ratio`, paper Fig. 20).
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import numpy as np

from sweeploc_cli.core.settings import Setting
from sweeploc_cli.core.stage import Artifact, Stage
from sweeploc_cli.errors import InputError
from sweeploc_cli.vision.detector import LandmarkDetector
from sweeploc_cli.vision.schedule import StartFrameSchedule


class DetectorStage(Stage):
    kind = "detect"
    family = ""  # the detector family (vision/detector.py FAMILIES)
    uses = ("video", "compass", "camera", "site")
    settings = (
        Setting(
            "delta",
            0.5,
            "paper 7.3: ROIs below this confidence (1 - p_background) are dropped",
            range="0..1",
        ),
        Setting(
            "schedule",
            "compass",
            'start frames by camera turn; "every": all frames (slow)',
            range="compass|every",
        ),
        Setting(
            "turn_fraction",
            0.5,
            "detect again after turning this share of the field of view",
            range=">0",
        ),
        Setting(
            "max_gap_frames",
            30,
            "... or after this many frames, whichever comes first",
            range=">=1",
        ),
        Setting(
            "landmark_ratio",
            1.0,
            "share of the landmarks in the database (paper Fig. 20)",
            range="0..1",
        ),
        Setting("landmark_seed", 0, "which ones, when the ratio is below 1", range=">=0"),
    )

    def input_digests(self, ctx) -> dict:
        weights = self.conf.get("weights")
        if weights:
            return {"weights": _file_digest(Path(weights))}
        return {"detector": self._info(ctx).key}

    def _info(self, ctx):
        from sweeploc_cli.sitebuild.detectors import current_detector

        return current_detector(ctx.site, ctx.build, self.family)

    def options(self) -> dict:
        """Run-time options the family's load() receives."""
        return {"weights": self.conf.get("weights")} if self.conf.get("weights") else {}

    def detector(self, ctx):
        """The loaded LandmarkDetector (cached per process), reduced to the landmark database
        when `landmark_ratio` is below 1."""
        detector = self._loaded_detector(ctx)
        known = self.database_landmarks(list(ctx.build.landmark_ids))
        return detector if known is None else DatabaseSubset(detector, known)

    def database_landmarks(self, landmark_ids: list[str]) -> list[str] | None:
        """The landmarks the database holds (site order), or None for all of them."""
        ratio = float(self.conf["landmark_ratio"])
        if ratio >= 1.0:
            return None
        count = min(len(landmark_ids), max(2, round(ratio * len(landmark_ids))))
        rng = np.random.default_rng(int(self.conf["landmark_seed"]))
        chosen = set(rng.choice(len(landmark_ids), count, replace=False).tolist())
        return [lm for i, lm in enumerate(landmark_ids) if i in chosen]

    def load(self, ctx) -> None:
        self._loaded_detector(ctx)

    def _loaded_detector(self, ctx):
        from sweeploc_cli.vision.detector import family as family_module

        module = family_module(self.family)
        weights = self.conf.get("weights")
        info = None if weights else self._info(ctx)
        folder = None if info is None else info.folder
        # keyed by the build key too: a detector retrained into the same folder is reloaded
        where = str(weights) if weights else f"{folder}@{info.key}"
        cache_key = ("detector", self.family, where, repr(sorted(self.options().items())))
        return ctx.resources.get(
            cache_key,
            lambda: module.load(
                folder or Path(weights).parent, list(ctx.build.landmark_ids), self.options()
            ),
        )

    def start_frames(self, ctx) -> list[int]:
        count = ctx.video.info.frame_count
        if self.conf["schedule"] == "every":
            return list(range(count))
        if self.conf["schedule"] != "compass":
            raise InputError("detect.schedule must be 'compass' or 'every'")
        times = ctx.video.frame_times()
        headings = ctx.compass.heading_at(times)
        schedule = StartFrameSchedule(
            ctx.camera.hfov_deg, float(self.conf["turn_fraction"]), int(self.conf["max_gap_frames"])
        )
        return [i for i in range(len(times)) if schedule.is_start(i, float(headings[i]))]

    def frame_feed(self, ctx) -> StartFrameDetections:
        """This stage's work frame by frame, for a track stage that decodes the clip anyway
        (track=kcf): it pushes every frame once and detect's artifact comes from `artifact`,
        the same as `run` makes by decoding the start frames itself."""
        return StartFrameDetections(
            self.detector(ctx), self.start_frames(ctx), float(self.conf["delta"])
        )

    def run(self, ctx, upstream) -> Artifact:
        feed = self.frame_feed(ctx)
        for index, _, image in ctx.frames(feed.start_frames):
            feed.push(index, image)
        return self.artifact(ctx, feed)

    def artifact(self, ctx, feed: StartFrameDetections) -> Artifact:
        """The detect artifact of a feed that has seen every start frame."""
        arrays = feed.arrays()
        subset = {}
        if isinstance(feed.detector, DatabaseSubset):  # only then: a full database keeps its data
            subset = {"database_landmarks": list(feed.detector.known_ids)}
        return Artifact(
            data={
                "detector": self.name,
                "detector_family": self.family,
                "detector_conf": dict(self.conf),
                "landmarks": list(ctx.build.landmark_ids),
                "background_column": True,
                "frames_processed": feed.start_frames,
                "frame_count": int(ctx.video.info.frame_count),
                "detections": len(arrays["score"]),
                **subset,
            },
            arrays=arrays,
        )


class StartFrameDetections:
    """The detector on each start frame as the frames arrive in order: the rows detect's
    artifact will hold, numbered as they are found, and the time the detector took.
    start_frames None: every frame pushed is one (track=framewise)."""

    def __init__(self, detector, start_frames: list[int] | None, delta: float):
        self.detector = detector
        self.start_frames = None if start_frames is None else list(start_frames)
        self.delta = delta
        self._pending = None if start_frames is None else set(self.start_frames)
        self._frame_index: list[int] = []
        self._boxes: list[np.ndarray] = []
        self._probs: list[np.ndarray] = []
        self.elapsed_s = 0.0

    @property
    def last_start_frame(self) -> int:
        """The last frame the detector runs on (-1: none; every frame: unknown, so -1 too)."""
        return max(self.start_frames, default=-1) if self.start_frames is not None else -1

    def push(self, index: int, image: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """The detections [(row, xywh), ...] on frame `index` (none unless it is a start frame)."""
        if self._pending is not None:
            if index not in self._pending:
                return []
            self._pending.discard(index)
        started = time.perf_counter()
        boxes, probs = self.detector.detect(image)
        self.elapsed_s += time.perf_counter() - started
        keep = (1.0 - probs[:, -1]) >= self.delta
        first = len(self._frame_index)
        self._frame_index += [index] * int(keep.sum())
        self._boxes.append(boxes[keep])
        self._probs.append(probs[keep])
        return list(enumerate(boxes[keep], start=first))

    def arrays(self) -> dict[str, np.ndarray]:
        """The detect artifact's arrays: ROIs below delta (1 - background probability) dropped."""
        k1 = self.detector.num_classes
        probs = np.concatenate(self._probs) if self._probs else np.zeros((0, k1), np.float32)
        boxes = np.concatenate(self._boxes) if self._boxes else np.zeros((0, 4))
        return {
            "frame_index": np.asarray(self._frame_index, np.int32),
            "box_xywh": boxes.astype(np.float32),
            "score": (1.0 - probs[:, -1]).astype(np.float32),
            "probs": probs.astype(np.float32),
        }


def detect_on_frames(detector, frames, delta: float) -> dict[str, np.ndarray]:
    """The detect artifact's arrays: `detector` on each (index, t, frame) of `frames`."""
    feed = StartFrameDetections(detector, None, delta)
    for index, _, image in frames:
        feed.push(index, image)
    return feed.arrays()


class DatabaseSubset(LandmarkDetector):
    """A detector whose database holds only some landmarks: the probability of the others
    goes to background, as if it had never been trained on them (paper Fig. 20). Masking
    the full detector's output stands in for retraining on each subset, which would cost
    a training run per ratio."""

    def __init__(self, detector: LandmarkDetector, known_ids: list[str]):
        super().__init__(detector.landmark_ids)
        self.detector = detector
        self.name = detector.name
        self.known_ids = list(known_ids)
        known = set(known_ids)
        self.unknown = np.array([lm not in known for lm in detector.landmark_ids] + [False])

    def _mask(self, probs: np.ndarray) -> np.ndarray:
        probs = np.array(probs, np.float32, copy=True)
        probs[:, -1] += probs[:, self.unknown].sum(1)
        probs[:, self.unknown] = 0.0
        return probs

    def detect(self, frame_bgr):
        boxes, probs = self.detector.detect(frame_bgr)
        return boxes, self._mask(probs)

    def classify(self, frame_bgr, boxes_xywh):
        return self._mask(self.detector.classify(frame_bgr, boxes_xywh))

    def pixels_needed(self, boxes_xywh):
        return self.detector.pixels_needed(boxes_xywh)

    def classify_batch(self, frames_and_boxes):
        return [self._mask(p) for p in self.detector.classify_batch(frames_and_boxes)]


def detector_for(ctx, detect_artifact):
    """The detector that made `detect_artifact` (with its landmark database), or None (the
    oracle has no image model)."""
    from sweeploc_cli.core.registry import stage_registry

    data = detect_artifact.data
    if not data.get("detector_family"):
        return None
    stage_class = stage_registry().get("detect", data["detector"])
    return stage_class(data.get("detector_conf") or {}).detector(ctx)


def _file_digest(path: Path) -> str:
    if not path.is_file():
        raise InputError(f"--set detect.weights: no file at {path}")
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as exc:
        raise InputError(f"--set detect.weights: cannot read {path} ({exc.strerror})") from None
