"""The renderable scene of a site: wall segments with materials, signboards, textures, lights.

Built once per site and process (`scene_for`), shared by clip rendering, truth and survey.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.signal import fftconvolve
from shapely.geometry import Point

from sweeploc_cli.sim import textures
from sweeploc_cli.sim.atlas import TextureAtlas
from sweeploc_cli.sim.signboards import make_signboard

SIGN_STANDOFF_M = 0.03  # boards stand this far proud of their wall
LIGHTMAP_CELL_M = 0.5


@dataclass
class Signs:
    centre: np.ndarray  # (L, 2) board centre on the floor plan
    tangent: np.ndarray  # (L, 2) unit vector to the viewer's right when facing the board
    facing: np.ndarray  # (L, 2) unit normal, towards the viewer
    width: np.ndarray
    height: np.ndarray
    elevation: np.ndarray  # centre height above the floor
    tex: np.ndarray  # atlas texture ids

    @property
    def left(self) -> np.ndarray:
        return self.centre - self.tangent * (self.width[:, None] / 2)

    @property
    def right(self) -> np.ndarray:
        return self.centre + self.tangent * (self.width[:, None] / 2)


class Scene:
    def __init__(self, site):
        self.site = site
        self.ceiling_m = site.ceiling_height_m
        self.rng = np.random.default_rng(zlib.crc32(site.name.encode()))
        self.atlas = TextureAtlas()
        self.texels_per_m = textures.TILE_PX / textures.TILE_M
        self._build_segments()
        self._build_surfaces()
        self.signs = self._build_signs()
        self.atlas.build()
        self._build_lightmap()

    # -- geometry --------------------------------------------------------------------------

    def _build_segments(self) -> None:
        site = self.site
        rings = [("wall", None, site.boundary.exterior)]
        rings += [("wall", None, ring) for ring in site.boundary.interiors]
        rings += [(o.kind, o.id, o.polygon.exterior) for o in site.obstacles]
        p0, p1, u0, surface, kinds = [], [], [], [], []
        for index, (kind, _, ring) in enumerate(rings):
            pts = np.asarray(ring.coords, float)
            seg_len = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            keep = seg_len > 1e-6
            p0.append(pts[:-1][keep])
            p1.append(pts[1:][keep])
            u0.append(np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])[keep])
            surface += [index] * int(keep.sum())
            kinds.append(kind)
        self.p0 = np.concatenate(p0)
        self.p1 = np.concatenate(p1)
        self.u0 = np.concatenate(u0)  # texture coordinate (m) at p0, continuous round a ring
        self.surface = np.asarray(surface)
        self.surface_kinds = kinds
        self.edge = self.p1 - self.p0
        self.seg_len = np.linalg.norm(self.edge, axis=1)
        self.seg_dir = self.edge / self.seg_len[:, None]
        self.seg_normal = np.stack([-self.seg_dir[:, 1], self.seg_dir[:, 0]], axis=1)
        self.seg_tree = shapely.STRtree(shapely.linestrings(np.stack([self.p0, self.p1], 1)))

    def _build_surfaces(self) -> None:
        """A tinted texture per (material, palette colour); per segment its texture and a
        brightness factor, so every store front differs a little, as real ones do."""
        tinted = {}
        for kind, (maker, palette) in textures.MATERIALS.items():
            base = maker(self.rng, (255, 255, 255)).astype(np.float32)
            for i, color in enumerate(palette):
                img = base * (np.asarray(color, np.float32) / 255.0)
                tinted[kind, i] = self.atlas.add(img.astype(np.uint8), tiled=True)
        surface_tex, surface_gain = [], []
        for index, kind in enumerate(self.surface_kinds):
            kind = kind if kind in textures.MATERIALS else "other"
            seed = zlib.crc32(f"{self.site.name}/{index}".encode())
            surface_tex.append(tinted[kind, seed % len(textures.MATERIALS[kind][1])])
            surface_gain.append(0.9 + 0.2 * ((seed >> 8) % 100) / 100)
        self.seg_tex = np.asarray(surface_tex)[self.surface]
        self.seg_gain = np.asarray(surface_gain, np.float32)[self.surface]
        floor_color = textures.FLOOR_COLORS[self.rng.integers(len(textures.FLOOR_COLORS))]
        self.floor_tex = self.atlas.add(textures.floor_tiles(self.rng, floor_color), tiled=True)
        self.ceiling_tex = self.atlas.add(textures.ceiling(self.rng), tiled=True)

    def _build_signs(self) -> Signs:
        site = self.site
        edges = shapely.union_all(
            [site.boundary.exterior, *site.boundary.interiors]
            + [o.polygon.exterior for o in site.obstacles]
        )
        centre, tangent, facing, tex = [], [], [], []
        for lm in site.landmarks:
            f = lm.facing_vector
            on_wall = edges.interpolate(edges.project(Point(lm.xy_m)))
            centre.append(np.array([on_wall.x, on_wall.y]) + SIGN_STANDOFF_M * f)
            facing.append(f)
            tangent.append(np.array([-f[1], f[0]]))
            board = make_signboard(lm)
            tex.append(self.atlas.add(board, tiled=False))
        lms = site.landmarks
        return Signs(
            centre=np.asarray(centre, float).reshape(-1, 2),
            tangent=np.asarray(tangent, float).reshape(-1, 2),
            facing=np.asarray(facing, float).reshape(-1, 2),
            width=np.array([lm.width_m for lm in lms], float),
            height=np.array([lm.height_m for lm in lms], float),
            elevation=np.array([lm.elevation_m for lm in lms], float),
            tex=np.asarray(tex, int),
        )

    def _build_lightmap(self) -> None:
        """Illumination factor over the floor plan from a grid of ceiling lights (mean ~1)."""
        minx, miny, maxx, maxy = self.site.boundary.bounds
        cell = LIGHTMAP_CELL_M
        nx = int(np.ceil((maxx - minx) / cell)) + 1
        ny = int(np.ceil((maxy - miny) / cell)) + 1
        spacing = 4.0 if self.ceiling_m < 5 else 6.0
        impulses = np.zeros((ny, nx), np.float32)
        step = max(1, int(round(spacing / cell)))
        impulses[step // 2 :: step, step // 2 :: step] = 1.0
        # Inverse-square law with cosine falloff from lights at the ceiling, seen at 1 m height.
        h = max(self.ceiling_m - 1.0, 1.0)
        r = int(np.ceil(3 * spacing / cell))
        yy, xx = np.mgrid[-r : r + 1, -r : r + 1] * cell
        kernel = (h**3 / (h * h + xx * xx + yy * yy) ** 1.5).astype(np.float32)
        light = fftconvolve(impulses, kernel, mode="same")
        light /= np.median(light) + 1e-9
        self.lightmap = np.clip(0.75 + 0.25 * light, 0.6, 1.3).astype(np.float32)
        self.lightmap_origin = (minx, miny)

    def light_at(self, x, y) -> np.ndarray:
        """Bilinear illumination factor at floor-plan points (any shape)."""
        import cv2

        x, y = np.broadcast_arrays(np.asarray(x, np.float32), np.asarray(y, np.float32))
        shape = x.shape
        # cv2.remap wants 2-D maps under 32767 on a side: lay the points out in rows.
        n, row = x.size, 4096
        pad = (-n) % row
        mx = np.pad((x.ravel() - self.lightmap_origin[0]) / LIGHTMAP_CELL_M, (0, pad))
        my = np.pad((y.ravel() - self.lightmap_origin[1]) / LIGHTMAP_CELL_M, (0, pad))
        out = cv2.remap(
            self.lightmap,
            mx.reshape(-1, row).astype(np.float32),
            my.reshape(-1, row).astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        return out.ravel()[:n].reshape(shape)


def scene_for(site) -> Scene:
    """The scene of a site, built once per loaded site object."""
    scene = getattr(site, "_render_scene", None)
    if scene is None:
        scene = Scene(site)
        site._render_scene = scene
    return scene
