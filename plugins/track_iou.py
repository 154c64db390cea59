"""track=iou: link detections across frames into ROI sequences by box overlap.

The camera turns fast (a board moves tens of pixels per frame), so each open track's box is
first moved by the compass's heading change between the two frames (a pure rotation moves a
point at angle a off the optical axis to a - dh), then matched to the new detections by IoU
with the Hungarian assignment (scipy).
"""

from __future__ import annotations

import numpy as np

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.core.settings import Setting
from sweeploc_cli.core.stage import Artifact, Stage
from sweeploc_cli.geometry.boxes import iou_matrix
from sweeploc_cli.stagekit.tracks import merge_fragments, roi_bearings_deg


class IouTracker(Stage):
    kind = "track"
    name = "iou"
    preference = 10  # the default
    version = 3
    description = "links detections by IoU after compass-predicted motion"
    uses = ("compass", "camera")
    settings = (
        Setting("min_iou", 0.2, range="0..1"),
        Setting(
            "max_gap_frames", 6, "a track survives this many frames without a match", range=">=0"
        ),
        Setting(
            "same_class",
            True,
            "only link boxes whose top landmark agrees, unless they overlap well",
        ),
        Setting(
            "margin_px",
            6.0,
            "boxes are grown by this before IoU, so small far boards still link",
            range=">=0",
        ),
        Setting(
            "merge_bearing_deg",
            2.0,
            "join fragments pointing the same way (stagekit/tracks.py)",
            range=">=0",
        ),
    )

    def run(self, ctx, upstream) -> Artifact:
        from scipy.optimize import linear_sum_assignment  # 0.8 s to import: only when run

        det = upstream["detect"].arrays
        frame_index = det["frame_index"]
        boxes = det["box_xywh"].astype(float)
        probs = det["probs"]
        order = np.argsort(frame_index, kind="stable")
        seq = np.full(len(frame_index), -1, np.int32)
        margin = float(self.conf["margin_px"])
        open_tracks: list[dict] = []
        next_id = 0
        for frame in np.unique(frame_index):
            rows = order[frame_index[order] == frame]
            open_tracks = [
                t for t in open_tracks if frame - t["frame"] <= self.conf["max_gap_frames"]
            ]
            predicted = np.array(
                [_predict(t["box"], t["frame"], frame, ctx) for t in open_tracks]
            ).reshape(-1, 4)
            cost = 1.0 - iou_matrix(_grow(predicted, margin), _grow(boxes[rows], margin))
            if self.conf["same_class"] and len(open_tracks) and len(rows):
                top_new = probs[rows, :-1].argmax(axis=1)
                top_old = np.array([t["top"] for t in open_tracks])
                differ = top_old[:, None] != top_new[None, :]
                cost = np.where(differ & (cost > 0.5), 1.0, cost)
            matched_rows = set()
            if cost.size:
                for ti, ri in zip(*linear_sum_assignment(cost), strict=True):
                    if 1.0 - cost[ti, ri] >= self.conf["min_iou"]:
                        track, row = open_tracks[ti], rows[ri]
                        seq[row] = track["id"]
                        track.update(box=boxes[row], frame=frame, top=probs[row, :-1].argmax())
                        matched_rows.add(ri)
            for ri, row in enumerate(rows):
                if ri not in matched_rows:
                    seq[row] = next_id
                    open_tracks.append(
                        {
                            "id": next_id,
                            "box": boxes[row],
                            "frame": frame,
                            "top": probs[row, :-1].argmax(),
                        }
                    )
                    next_id += 1
        keep = order[seq[order] >= 0]
        sequence = seq[keep]
        if len(keep) and ctx.compass is not None and self.conf["merge_bearing_deg"] > 0:
            bearings = roi_bearings_deg(ctx, frame_index[keep], boxes[keep])
            sequence = merge_fragments(
                sequence, frame_index[keep], boxes[keep], bearings, self.conf["merge_bearing_deg"]
            )
        return Artifact(
            data={
                "tracker": self.name,
                "sequences": int(next_id),
                "landmarks": upstream["detect"].data["landmarks"],
            },
            arrays={
                "sequence": sequence,
                "frame_index": frame_index[keep].astype(np.int32),
                "box_xywh": boxes[keep].astype(np.float32),
                "probs": probs[keep],
                "score": det["score"][keep],
            },
        )


def _predict(box, from_frame, to_frame, ctx) -> np.ndarray:
    """The box moved by the camera's rotation between two frames (unchanged without a compass)."""
    if ctx.compass is None or ctx.camera is None or ctx.video is None:
        return np.asarray(box, float)
    h0, h1 = ctx.compass.heading_at(ctx.video.frame_time(np.array([from_frame, to_frame])))
    turn = np.radians((h1 - h0 + 180) % 360 - 180)
    f, cx = ctx.camera.focal_px, ctx.camera.cx
    x, y, w, h = box
    angle = np.arctan2(x + w / 2 - cx, f) - turn
    if abs(angle) >= np.pi / 2 - 0.05:
        return np.array([x, y, w, h], float)
    centre = cx + f * np.tan(angle)
    return np.array([centre - w / 2, y, w, h], float)


def _grow(boxes: np.ndarray, margin: float) -> np.ndarray:
    grown = np.array(boxes, float).reshape(-1, 4)
    grown[:, :2] -= margin
    grown[:, 2:] += 2 * margin
    return grown


@hookimpl
def sweeploc_register_stages(register):
    register(IouTracker)
