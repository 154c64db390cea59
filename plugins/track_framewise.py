"""track=framewise: the slow baseline of paper 4.2, the detector on every frame, linked by IoU.

It exists to measure what detect-and-track saves: the detector that made the detect artifact
is run again on every frame (with the same threshold delta), and the boxes are linked exactly
as track=iou links them.
"""

from __future__ import annotations

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.core.stage import Artifact
from sweeploc_cli.errors import InputError
from sweeploc_cli.stagekit.detect_stage import detect_on_frames, detector_for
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
        arrays = detect_on_frames(detector, ctx.frames(), delta)
        frames_read = list(range(ctx.video.info.frame_count))  # frames() reads them all
        every_frame = Artifact(
            data={
                **detect.data,
                "frames_processed": frames_read,
                "detections": len(arrays["score"]),
            },
            arrays=arrays,
        )
        linked = super().run(ctx, {**upstream, "detect": every_frame})
        linked.data.update(
            tracker=self.name, roi_probs="detector", frames_detected=len(frames_read)
        )
        return linked


@hookimpl
def sweeploc_register_stages(register):
    register(FramewiseTracker)
