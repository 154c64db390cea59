"""track=framewise: the slow baseline of paper 4.2, the detector on every frame, linked by IoU.

It exists to measure what detect-and-track saves: the detector that made the detect artifact
is run again on every frame (with the same threshold delta), and the boxes are linked exactly
as track=iou links them.
"""

from __future__ import annotations

import numpy as np

from sweeploc_cli.errors import InputError
from sweeploc_cli.hookspecs import hookimpl
from sweeploc_cli.stages import Artifact
from sweeploc_cli.vision.detect_stage import detector_for
from sweeploc_plugins.track_iou import IouTracker


class FramewiseTracker(IouTracker):
    name = "framewise"
    version = 1
    description = "baseline: the detector on every frame, boxes linked by IoU (slow)"
    uses = ("video", "compass", "camera")

    def run(self, ctx, upstream) -> Artifact:
        detect = upstream["detect"]
        detector = detector_for(ctx, detect)
        if detector is None:
            raise InputError(
                "track=framewise needs an image detector (cnn or sift); with detect=oracle use "
                "track=iou"
            )
        delta = float(detect.data["detector_conf"].get("delta", 0.5))
        frame_index, boxes, probs = [], [], []
        frames_read = 0
        for index, _, image in ctx.frames():
            frames_read += 1
            b, p = detector.detect(image)
            keep = (1.0 - p[:, -1]) >= delta
            frame_index += [index] * int(keep.sum())
            boxes.append(b[keep])
            probs.append(p[keep])
        k1 = detector.num_classes
        probs_array = np.concatenate(probs) if probs else np.zeros((0, k1), np.float32)
        every_frame = Artifact(
            data={**detect.data, "frames_processed": list(range(frames_read))},
            arrays={
                "frame_index": np.asarray(frame_index, np.int32),
                "box_xywh": np.concatenate(boxes) if boxes else np.zeros((0, 4), np.float32),
                "probs": probs_array.astype(np.float32),
                "score": (1.0 - probs_array[:, -1]).astype(np.float32),
            },
        )
        linked = super().run(ctx, {**upstream, "detect": every_frame})
        linked.data.update(tracker=self.name, roi_probs="detector", frames_detected=frames_read)
        return linked


@hookimpl
def sweeploc_register_stages(register):
    register(FramewiseTracker)
