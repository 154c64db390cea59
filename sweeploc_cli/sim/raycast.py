"""Horizontal ray casting against wall segments and signboards.

Written with numpy by hand: shapely answers one geometry at a time, while the renderer needs
thousands of rays against hundreds of segments per view as one vectorised solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NO_HIT = np.inf


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def ray_segment_params(origin, dirs, p0, edge):
    """For rays origin + s*dir and segments p0 + w*edge: (s, w), shape (rays, segments)."""
    dx, dy = dirs[:, 0:1], dirs[:, 1:2]
    ex, ey = edge[None, :, 0], edge[None, :, 1]
    qx, qy = p0[None, :, 0] - origin[0], p0[None, :, 1] - origin[1]
    denom = _cross(dx, dy, ex, ey)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = _cross(qx, qy, ex, ey) / denom
        w = _cross(qx, qy, dx, dy) / denom
    return s, w


@dataclass
class WallHits:
    distance: np.ndarray  # horizontal distance to the first wall (m)
    segment: np.ndarray  # index of the segment hit
    u_m: np.ndarray  # texture coordinate along the wall ring (m)
    cos_incidence: np.ndarray  # |cos| of the angle between ray and wall normal
    point: np.ndarray  # (rays, 2) hit point


def cast_walls(scene, origin, dirs, chunk: int = 512) -> WallHits:
    origin = np.asarray(origin, float)[:2]
    n = len(dirs)
    distance = np.full(n, NO_HIT)
    segment = np.zeros(n, int)
    w_hit = np.zeros(n)
    for start in range(0, n, chunk):
        sl = slice(start, start + chunk)
        s, w = ray_segment_params(origin, dirs[sl], scene.p0, scene.edge)
        valid = (s > 1e-6) & (w >= -1e-9) & (w <= 1 + 1e-9)
        s = np.where(valid, s, NO_HIT)
        best = np.argmin(s, axis=1)
        rows = np.arange(len(best))
        distance[sl] = s[rows, best]
        segment[sl] = best
        w_hit[sl] = w[rows, best]
    u_m = scene.u0[segment] + np.clip(w_hit, 0, 1) * scene.seg_len[segment]
    cos_inc = np.abs(np.einsum("ij,ij->i", dirs, scene.seg_normal[segment]))
    point = origin[None, :] + dirs * np.where(np.isfinite(distance), distance, 0)[:, None]
    return WallHits(distance, segment, u_m, cos_inc, point)


@dataclass
class SignHits:
    distance: np.ndarray  # horizontal distance to the board, inf where none is in front
    sign: np.ndarray  # landmark index, -1 where none
    s: np.ndarray  # 0..1 across the board from the viewer's left


def cast_signs(scene, origin, dirs, wall_distance, tolerance_m: float = 0.1) -> SignHits:
    """The board each ray meets first, if it is on the wall the ray hits (front side only)."""
    signs = scene.signs
    origin = np.asarray(origin, float)[:2]
    n = len(dirs)
    if not len(signs.width):
        return SignHits(np.full(n, NO_HIT), np.full(n, -1), np.zeros(n))
    edge = signs.right - signs.left
    s, w = ray_segment_params(origin, dirs, signs.left, edge)
    front = (dirs @ signs.facing.T) < 0
    valid = front & (s > 1e-6) & (w >= 0) & (w <= 1) & (s <= wall_distance[:, None] + tolerance_m)
    s = np.where(valid, s, NO_HIT)
    best = np.argmin(s, axis=1)
    rows = np.arange(n)
    distance = s[rows, best]
    hit = np.isfinite(distance)
    return SignHits(distance, np.where(hit, best, -1), np.where(hit, w[rows, best], 0.0))


def segment_blocked(scene, a, b, candidates=None) -> np.ndarray:
    """True where the segment from a (2,) to each b (N, 2) crosses a wall segment.

    `candidates` restricts the test to those wall segment indices (e.g. from the STRtree).
    """
    p0, edge = scene.p0, scene.edge
    if candidates is not None:
        p0, edge = p0[candidates], edge[candidates]
    if not len(p0):
        return np.zeros(len(b), bool)
    dirs = np.asarray(b, float) - np.asarray(a, float)[None, :2]
    s, w = ray_segment_params(np.asarray(a, float)[:2], dirs, p0, edge)
    hits = (s > 1e-6) & (s < 1 - 1e-6) & (w > 1e-9) & (w < 1 - 1e-9)
    return hits.any(axis=1)
