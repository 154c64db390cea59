"""One texture atlas holding every mip level of every surface texture.

The strip renderer then samples all surfaces of a view with a single cv2.remap call: each pixel's
map points into the right texture and level of this one image.
"""

from __future__ import annotations

import cv2
import numpy as np

LEVELS = 8
PAD = 2  # texels of border around each level so bilinear reads never bleed into a neighbour
ATLAS_WIDTH = 4096


class TextureAtlas:
    def __init__(self):
        self._textures: list[tuple[np.ndarray, bool]] = []

    def add(self, image: np.ndarray, tiled: bool) -> int:
        """Register a BGR texture; tiled textures repeat (wrap padding), others clamp."""
        self._textures.append((image, tiled))
        return len(self._textures) - 1

    def build(self) -> None:
        n = len(self._textures)
        # Per (texture, level): left, top, width, height of the unpadded level in the atlas.
        self.x0 = np.zeros((n, LEVELS), np.float32)
        self.y0 = np.zeros((n, LEVELS), np.float32)
        self.w = np.zeros((n, LEVELS), np.float32)
        self.h = np.zeros((n, LEVELS), np.float32)
        self.tiled = np.array([t for _, t in self._textures], bool)
        placements, cursor_x, cursor_y, shelf_h = [], 0, 0, 0
        for tex_id, (image, tiled) in enumerate(self._textures):
            level_img = image
            for level in range(LEVELS):
                if level > 0 and min(level_img.shape[:2]) >= 4:
                    level_img = cv2.pyrDown(level_img)
                mode = "wrap" if tiled else "edge"
                padded = np.pad(level_img, ((PAD, PAD), (PAD, PAD), (0, 0)), mode=mode)
                ph, pw = padded.shape[:2]
                if cursor_x + pw > ATLAS_WIDTH:
                    cursor_x, cursor_y, shelf_h = 0, cursor_y + shelf_h, 0
                placements.append((cursor_x, cursor_y, padded))
                self.x0[tex_id, level] = cursor_x + PAD
                self.y0[tex_id, level] = cursor_y + PAD
                self.h[tex_id, level], self.w[tex_id, level] = level_img.shape[:2]
                cursor_x += pw
                shelf_h = max(shelf_h, ph)
        self.image = np.zeros((cursor_y + shelf_h, ATLAS_WIDTH, 3), np.uint8)
        for x, y, padded in placements:
            self.image[y : y + padded.shape[0], x : x + padded.shape[1]] = padded
        self.base_w = self.w[:, 0].copy()
        self.base_h = self.h[:, 0].copy()

    def lookup(self, tex, level, u, v, tiled: bool):
        """Atlas pixel coordinates of texel (u, v), given in level-0 texels of texture `tex`.

        All arguments broadcast (keep tex and level small: per row or per column). Tiled
        textures wrap, others clamp to their edge.
        """
        level = np.clip(level, 0, LEVELS - 1)
        w, h = self.w[tex, level], self.h[tex, level]
        lu = u * (w / self.base_w[tex])
        lv = v * (h / self.base_h[tex])
        if tiled:
            lu, lv = np.mod(lu, w), np.mod(lv, h)
        else:
            lu, lv = np.clip(lu, 0, w - 1), np.clip(lv, 0, h - 1)
        mx = (lu + (self.x0[tex, level] - 0.5)).astype(np.float32)
        my = (lv + (self.y0[tex, level] - 0.5)).astype(np.float32)
        mx, my = np.broadcast_arrays(mx, my)
        return np.ascontiguousarray(mx), np.ascontiguousarray(my)
