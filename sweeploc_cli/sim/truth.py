"""Ground truth of a rendered view: which boards are visible, where, and how much of them.

Computed from exact geometry (the true camera centre, walls, people), independently of the
image, by sampling a grid of points over each board face.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import shapely

from sweeploc_cli.geometry.camera import project, rotation
from sweeploc_cli.geometry.visibility import DEFAULT_MAX_VIEW_ANGLE_DEG, DEFAULT_RANGE_M
from sweeploc_cli.sim.pedestrians import occluded_by_people
from sweeploc_cli.sim.raycast import segment_blocked

GRID_U, GRID_V = 17, 9  # sample points across and down each board (edges included)
CANDIDATE_RANGE_M = 45.0
CANDIDATE_MAX_ANGLE_DEG = 85.0
DUPLICATE_GAP_FRAMES = 10


@dataclass(frozen=True)
class Pose:
    t_s: float
    heading_deg: float
    pitch_deg: float
    roll_deg: float
    centre: tuple[float, float, float]


@lru_cache(maxsize=8)
def _board_grid(scene) -> np.ndarray:
    """(boards, GRID_V * GRID_U, 3) sample points of every board, computed once per scene."""
    signs = scene.signs
    s = np.linspace(0, 1, GRID_U)
    v = np.linspace(0, 1, GRID_V)
    top = signs.elevation + signs.height / 2
    along = signs.right - signs.left
    xy = signs.left[:, None, :] + s[None, :, None] * along[:, None, :]  # (L, U, 2)
    z = top[:, None] - v[None, :] * signs.height[:, None]  # (L, V)
    grid = np.empty((len(top), GRID_V, GRID_U, 3))
    grid[..., :2] = xy[:, None, :, :]
    grid[..., 2] = z[:, :, None]
    return grid.reshape(len(top), -1, 3)


def board_points(scene, index: int) -> np.ndarray:
    """(GRID_V * GRID_U, 3) points over board `index`, row-major from its top-left."""
    return _board_grid(scene)[index]


def _in_view(scene, K, R, centre, candidates) -> np.ndarray:
    """Cheap cull: candidates whose corner box overlaps the frame (or that straddle the camera)."""
    signs = scene.signs
    top = signs.elevation + signs.height / 2
    bottom = top - signs.height
    c = np.asarray(candidates, int)
    corners = np.stack(
        [
            np.column_stack([signs.left[c], top[c]]),
            np.column_stack([signs.right[c], top[c]]),
            np.column_stack([signs.left[c], bottom[c]]),
            np.column_stack([signs.right[c], bottom[c]]),
        ],
        axis=1,
    )  # (N, 4, 3)
    uv, front = project(K, R, centre, corners.reshape(-1, 3))
    uv, front = uv.reshape(-1, 4, 2), front.reshape(-1, 4)
    straddle = front.any(axis=1) & ~front.all(axis=1)
    lo = np.where(front[..., None], uv, np.inf).min(axis=1)
    hi = np.where(front[..., None], uv, -np.inf).max(axis=1)
    overlap = (
        (hi[:, 0] >= 0) & (lo[:, 0] <= K.width - 1) & (hi[:, 1] >= 0) & (lo[:, 1] <= K.height - 1)
    )
    return c[straddle | (front.all(axis=1) & overlap)]


def candidate_boards(
    scene, viewer_xy, max_range_m=CANDIDATE_RANGE_M, max_angle_deg=CANDIDATE_MAX_ANGLE_DEG
) -> np.ndarray:
    """Boards near enough and facing the viewer at all (occlusion is decided per point)."""
    signs = scene.signs
    rel = np.asarray(viewer_xy, float)[None, :] - signs.centre
    dist = np.linalg.norm(rel, axis=1)
    cos = np.einsum("ij,ij->i", rel, signs.facing) / np.maximum(dist, 1e-9)
    return np.flatnonzero((dist <= max_range_m) & (cos >= np.cos(np.radians(max_angle_deg))))


def board_visibility(scene, K, pose: Pose, index: int, people=()) -> dict | None:
    """Box (x, y, w, h px) and visible fraction of one board in a view, or None if unseen."""
    centre = np.asarray(pose.centre, float)
    R = rotation(pose.heading_deg, pose.pitch_deg, pose.roll_deg)
    pts = board_points(scene, index)
    uv, in_front = project(K, R, centre, pts)
    if not in_front.any():
        return None
    in_frame = in_front & (uv[:, 0] >= 0) & (uv[:, 0] <= K.width - 1)
    in_frame &= (uv[:, 1] >= 0) & (uv[:, 1] <= K.height - 1)
    if not in_frame.any():
        return None
    signs = scene.signs
    wedge = shapely.Polygon([centre[:2], signs.left[index], signs.right[index]])
    near_walls = scene.seg_tree.query(wedge, predicate="intersects")
    unhidden = in_front.copy()
    unhidden[unhidden] = ~segment_blocked(scene, centre, pts[unhidden, :2], near_walls)
    if people and unhidden.any():
        unhidden[unhidden] = ~occluded_by_people(people, pose.t_s, centre, pts[unhidden])
    seen = unhidden & in_frame
    if not seen.any():
        return None
    x0, y0 = uv[seen].min(axis=0)
    x1, y1 = uv[seen].max(axis=0)
    # A board cut by the frame edge (not hidden there) reaches that edge.
    cut = unhidden & ~in_frame
    if cut.any():
        outside = uv[cut]
        if (outside[:, 0] < 0).any():
            x0 = 0.0
        if (outside[:, 0] > K.width - 1).any():
            x1 = K.width - 1.0
        if (outside[:, 1] < 0).any():
            y0 = 0.0
        if (outside[:, 1] > K.height - 1).any():
            y1 = K.height - 1.0
    return {
        "box_xywh": [
            round(float(x0), 1),
            round(float(y0), 1),
            round(float(x1 - x0), 1),
            round(float(y1 - y0), 1),
        ],
        "visible_fraction": round(float(seen.mean()), 3),
    }


def visible_boards(scene, K, pose: Pose, candidates, people=()) -> list[dict]:
    out = []
    if not len(candidates):
        return out
    R = rotation(pose.heading_deg, pose.pitch_deg, pose.roll_deg)
    for index in _in_view(scene, K, R, np.asarray(pose.centre, float), candidates):
        vis = board_visibility(scene, K, pose, int(index), people)
        if vis is not None:
            out.append({"landmark": scene.site.landmarks[index].id, **vis})
    return out


def landmark_sequence(scene, K, poses: list[Pose], body_xy) -> list[dict]:
    """Boards in the order their centres cross the image centre column, with that frame.

    A board counts when it is within the site's viewing range and angle of the standing
    position, its centre is not hidden by walls, and the centre is inside the frame vertically
    at the crossing (a board passing above or below the view was not seen).
    """
    geometry = scene.site.geometry
    seen_from_body = set(
        geometry.visible_landmarks(body_xy, DEFAULT_RANGE_M, DEFAULT_MAX_VIEW_ANGLE_DEG).tolist()
    )
    signs = scene.signs
    centres = np.column_stack([signs.centre, signs.elevation])
    headings = np.array([p.heading_deg for p in poses])
    cam = np.array([p.centre for p in poses])
    events = []
    for index in sorted(seen_from_body):
        rel = centres[index][None, :2] - cam[:, :2]
        bearing = np.degrees(np.arctan2(rel[:, 0], rel[:, 1]))
        offset = (bearing - headings + 180.0) % 360.0 - 180.0
        sign_change = np.flatnonzero(
            (np.sign(offset[:-1]) != np.sign(offset[1:])) & (np.abs(offset[:-1]) < 45)
        )
        for i in sign_change:
            frame = int(i if abs(offset[i]) <= abs(offset[i + 1]) else i + 1)
            pose = poses[frame]
            R = rotation(pose.heading_deg, pose.pitch_deg, pose.roll_deg)
            uv, front = project(K, R, np.asarray(pose.centre), centres[index][None, :])
            if not front[0] or not 0 <= uv[0, 1] <= K.height - 1:
                continue
            blocked = segment_blocked(scene, np.asarray(pose.centre), signs.centre[index][None, :])
            if blocked[0]:
                continue
            lid = scene.site.landmarks[index].id
            if (
                events
                and events[-1]["landmark"] == lid
                and (frame - events[-1]["frame"] <= DUPLICATE_GAP_FRAMES)
            ):
                continue  # jitter while the board sits at the centre: one crossing, not two
            events.append(
                {
                    "landmark": lid,
                    "frame": frame,
                    "t_s": round(pose.t_s, 4),
                }
            )
    events.sort(key=lambda e: e["frame"])
    return events
