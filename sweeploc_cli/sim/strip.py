"""Render a cylindrical panorama strip of the 2.5-D scene seen from one point.

Columns are headings (uniform in angle), rows are tan(elevation) (uniform), both at `f_px`
pixels per radian at the horizon. Walls and obstacles are extruded floor to ceiling, so each
column needs one horizontal ray cast; every pixel of the column then lies on that wall, the
floor, the ceiling or a signboard. All surfaces are sampled from one texture atlas with one
cv2.remap call, choosing the mip level from each pixel's footprint.

A camera that only rotates about this point sees exactly a reprojection of the strip; frames
are made that way (frames.py), which is what makes rendering faster than real time.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sweeploc_cli.sim.atlas import LEVELS
from sweeploc_cli.sim.raycast import cast_signs, cast_walls

FAR_M = 1e4
SIGN_GLOW = 1.08  # boards are lit (often backlit): a little brighter than the wall


@dataclass
class Strip:
    origin: np.ndarray  # (3,) viewpoint, z = camera height
    az0: float  # heading (rad) of the left edge of column 0
    t_top: float  # tan(elevation) at the top edge of row 0
    f_px: float  # pixels per radian
    image: np.ndarray  # (H, W, 3) BGR uint8
    depth: np.ndarray  # (W,) horizontal distance to the wall in each column (m)

    def column_of(self, heading_rad):
        """Fractional column (remap coordinates) of headings, unwrapped into this strip."""
        mid = self.az0 + self.image.shape[1] / (2 * self.f_px)
        rel = np.mod(np.asarray(heading_rad) - mid + np.pi, 2 * np.pi) - np.pi + mid
        return (rel - self.az0) * self.f_px - 0.5

    def row_of(self, tan_elevation):
        return (self.t_top - np.asarray(tan_elevation)) * self.f_px - 0.5


def _level(footprint_texels):
    lod = np.log2(np.maximum(footprint_texels, 1.0))
    return np.clip(np.floor(lod + 0.3), 0, LEVELS - 1).astype(np.int32)


def render_strip(scene, origin, az_min, az_max, t_min, t_max, f_px) -> Strip:
    origin = np.asarray(origin, float)
    cam_z = float(origin[2])
    ceiling = scene.ceiling_m
    atlas = scene.atlas
    width = max(1, int(np.ceil((az_max - az_min) * f_px)))
    height = max(1, int(np.ceil((t_max - t_min) * f_px)))
    az = az_min + (np.arange(width) + 0.5) / f_px
    dirs = np.stack([np.sin(az), np.cos(az)], axis=1)
    walls = cast_walls(scene, origin, dirs)
    depth = np.where(np.isfinite(walls.distance), walls.distance, FAR_M)
    boards = cast_signs(scene, origin, dirs, depth)
    t = (t_max - (np.arange(height) + 0.5) / f_px).astype(np.float32)[:, None]
    tpm = np.float32(scene.texels_per_m)
    depth32 = depth.astype(np.float32)[None, :]
    z = cam_z + depth32 * t

    # Walls: u along the wall (per column), v down from the ceiling (per pixel).
    wall_tex = scene.seg_tex[walls.segment][None, :]
    wall_level = _level(depth / f_px / np.maximum(walls.cos_incidence, 0.25) * tpm)[None, :]
    wall_u = (walls.u_m * tpm).astype(np.float32)[None, :]
    mx, my = atlas.lookup(wall_tex, wall_level, wall_u, (ceiling - z) * tpm, tiled=True)

    wall_light = scene.light_at(walls.point[:, 0], walls.point[:, 1]).astype(np.float32)
    # Walls darken towards floor and ceiling corners (ambient occlusion, by eye).
    zc = np.clip(z, 0, ceiling)
    ao = 1.0 - 0.22 * np.exp(-zc / 0.5) - 0.12 * np.exp(-(ceiling - zc) / 0.5)
    gain = (wall_light * scene.seg_gain[walls.segment])[None, :] * ao

    # Floor (rows looking down) and ceiling (rows looking up): only where the wall ends.
    down = np.flatnonzero(t[:, 0] < 0)
    up = np.flatnonzero(t[:, 0] > 0)
    for rows, plane_h, tex, is_floor in (
        (down, cam_z, scene.floor_tex, True),
        (up, ceiling - cam_z, scene.ceiling_tex, False),
    ):
        if not len(rows):
            continue
        sl = slice(rows[0], rows[-1] + 1)
        tr = np.abs(t[sl])
        plane_d = plane_h / np.maximum(tr, 1e-6)
        mask = (z[sl] < 0) if is_floor else (z[sl] > ceiling)
        px = origin[0] + plane_d * dirs[None, :, 0].astype(np.float32)
        py = origin[1] + plane_d * dirs[None, :, 1].astype(np.float32)
        along = plane_h / np.maximum(tr * tr, 1e-6) / f_px
        level = _level(np.maximum(along, plane_d / f_px) * tpm)
        pmx, pmy = atlas.lookup(tex, level, px * tpm, -py * tpm, tiled=True)
        mx[sl] = np.where(mask, pmx, mx[sl])
        my[sl] = np.where(mask, pmy, my[sl])
        light = scene.light_at(px, py) if is_floor else np.float32(1.0)
        gain[sl] = np.where(mask, light, gain[sl])

    # Boards hanging on the wall each column meets.
    has_board = boards.sign >= 0
    if has_board.any():
        cols = np.flatnonzero(has_board)
        cs = slice(cols[0], cols[-1] + 1)
        signs = scene.signs
        idx = np.where(has_board, boards.sign, 0)[cs]
        board_z = cam_z + np.where(has_board[cs], boards.distance[cs], FAR_M)[None, :] * t
        top = (signs.elevation + signs.height / 2)[idx][None, :]
        v_frac = ((top - board_z) / signs.height[idx][None, :]).astype(np.float32)
        on_board = has_board[cs][None, :] & (v_frac >= 0) & (v_frac <= 1)
        tex = signs.tex[idx]
        cos_b = np.abs(np.einsum("ij,ij->i", dirs[cs], signs.facing[idx]))
        texels_per_m = atlas.base_w[tex] / signs.width[idx]
        foot = boards.distance[cs] / f_px / np.maximum(cos_b, 0.25) * texels_per_m
        level = _level(np.where(has_board[cs], foot, 1.0))[None, :]
        bmx, bmy = atlas.lookup(
            tex[None, :],
            level,
            (boards.s[cs] * atlas.base_w[tex]).astype(np.float32)[None, :],
            v_frac * atlas.base_h[tex][None, :],
            tiled=False,
        )
        mx[:, cs] = np.where(on_board, bmx, mx[:, cs])
        my[:, cs] = np.where(on_board, bmy, my[:, cs])
        gain[:, cs] = np.where(on_board, (wall_light[cs] * SIGN_GLOW)[None, :], gain[:, cs])

    image = cv2.remap(atlas.image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    gain3 = cv2.merge([gain.astype(np.float32)] * 3)
    image = cv2.multiply(image, gain3, dtype=cv2.CV_8U)
    return Strip(origin, float(az_min), float(t_max), float(f_px), image, depth.astype(np.float32))
