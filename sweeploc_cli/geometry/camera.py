"""Pinhole camera: intrinsics, orientation from heading/pitch/roll, rays and projection.

World: x east, y north, z up. Heading clockwise from north. Camera axes as in OpenCV
(x right, y down, z forward). Pitch is positive looking up; positive roll dips the camera's
right side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Camera axes expressed in the world for heading 0, level: right = east, down = -z, fwd = north.
_BASE = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    hfov_deg: float

    @property
    def focal_px(self) -> float:
        return (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2 * math.atan((self.height / 2) / self.focal_px))

    def as_dict(self) -> dict:
        return {
            "size_px": [self.width, self.height],
            "hfov_deg": self.hfov_deg,
            "focal_px": round(self.focal_px, 4),
            "principal_point_px": [self.cx, self.cy],
        }


def rotation(heading_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """World-from-camera rotation matrix."""
    h, p, r = (math.radians(v) for v in (heading_deg, pitch_deg, roll_deg))
    ch, sh = math.cos(-h), math.sin(-h)
    yaw = np.array([[ch, -sh, 0], [sh, ch, 0], [0, 0, 1]])
    cp, sp = math.cos(p), math.sin(p)
    pitch = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    cr, sr = math.cos(r), math.sin(r)
    roll = np.array([[cr, 0, sr], [0, 1, 0], [-sr, 0, cr]])
    return yaw @ pitch @ roll @ _BASE


def pixel_rays(K: Intrinsics, R: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """World directions (..., 3) of the rays through pixels (xs, ys)."""
    cam = np.stack(
        [(xs - K.cx) / K.focal_px, (ys - K.cy) / K.focal_px, np.ones_like(xs, dtype=float)], -1
    )
    return cam @ R.T


def project(
    K: Intrinsics, R: np.ndarray, centre: np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) of world points (N, 3) and a mask of those in front."""
    cam = (np.asarray(points, float) - centre[None, :]) @ R
    depth = cam[:, 2]
    in_front = depth > 1e-3
    safe = np.where(in_front, depth, 1.0)
    uv = np.stack([K.cx + K.focal_px * cam[:, 0] / safe, K.cy + K.focal_px * cam[:, 1] / safe], 1)
    return uv, in_front


def heading_of(dirs: np.ndarray) -> np.ndarray:
    """Heading (rad, clockwise from north) of world direction vectors (..., 2 or 3)."""
    return np.arctan2(dirs[..., 0], dirs[..., 1])
