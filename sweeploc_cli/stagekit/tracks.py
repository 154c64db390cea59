"""Helpers shared by trackers: where an ROI points in the world, and joining track fragments.

The camera turns about a nearly fixed point, so a static board keeps one world bearing
(compass heading plus the ROI's angle off the optical axis) however it moves in the image.
Two fragments of a track with the same bearing and height, never in the same frame, are one
board seen twice: joining them gives identify all its views and the filter one observation.
"""

from __future__ import annotations

import numpy as np


def roi_bearings_deg(ctx, frame_index: np.ndarray, boxes: np.ndarray, smooth_s=None) -> np.ndarray:
    """World bearing (degrees clockwise from north, unwrapped near the heading) of each ROI."""
    t_s = ctx.video.frame_time(np.asarray(frame_index))
    kwargs = {} if smooth_s is None else {"smooth_s": smooth_s}
    heading = ctx.compass.heading_at(t_s, **kwargs)
    centre_x = boxes[:, 0] + boxes[:, 2] / 2
    offset = np.degrees(np.arctan2(centre_x - ctx.camera.cx, ctx.camera.focal_px))
    return heading + offset


def merge_fragments(
    sequence: np.ndarray,
    frame_index: np.ndarray,
    boxes: np.ndarray,
    bearings_deg: np.ndarray,
    max_bearing_gap_deg: float,
) -> np.ndarray:
    """Sequence ids after joining fragments of one board; ids are renumbered 0..S-1."""
    ids = np.unique(sequence)
    summary = []
    for s in ids:
        rows = sequence == s
        b = np.radians(bearings_deg[rows])
        summary.append(
            {
                "bearing": np.degrees(np.arctan2(np.sin(b).mean(), np.cos(b).mean())),
                "y": float(np.median(boxes[rows, 1] + boxes[rows, 3] / 2)),
                "h": float(np.median(boxes[rows, 3])),
                "frames": set(frame_index[rows].tolist()),
            }
        )
    parent = list(range(len(ids)))
    frames_of_root = {i: summary[i]["frames"] for i in range(len(ids))}

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    # Hand-written union-find: a few dozen fragments, no library needed.
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            a, b = summary[i], summary[j]
            gap = abs((a["bearing"] - b["bearing"] + 180) % 360 - 180)
            same_height = abs(a["y"] - b["y"]) <= 0.5 * max(a["h"], b["h"])
            ri, rj = root(i), root(j)
            if ri == rj or gap > max_bearing_gap_deg or not same_height:
                continue
            if frames_of_root[ri].isdisjoint(frames_of_root[rj]):
                parent[rj] = ri
                frames_of_root[ri] = frames_of_root[ri] | frames_of_root.pop(rj)
    roots = np.array([root(i) for i in range(len(ids))])
    _, new_ids = np.unique(roots, return_inverse=True)
    lookup = dict(zip(ids.tolist(), new_ids.tolist(), strict=True))
    return np.array([lookup[s] for s in sequence.tolist()], np.int32)
