"""Turn panorama strips into camera frames: reprojection, parallax, blur, light, noise.

A frame is a cv2.remap of the strip seen from the strip's viewpoint O. The camera centre C sits
a few cm away (the phone moves on an arc and jitters), so each pixel's ray is first followed to
the wall, floor or ceiling it meets (depth from the strip) and the hit point is looked up as
seen from O: a depth-based parallax correction. Maps are computed on a coarse grid and
interpolated (cv2.resize on a grid aligned to its sampling), which is exact to a fraction of a
pixel except at depth edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sweeploc_cli.geometry.camera import Intrinsics, heading_of, pixel_rays, rotation
from sweeploc_cli.sim.pedestrians import draw_people

MAP_STEP_PX = 4


@dataclass(frozen=True)
class Photometry:
    """Per-clip camera response: scene brightness, white balance, noise, vignetting."""

    brightness: float = 1.0  # scene illumination relative to nominal
    wb_gains: tuple[float, float, float] = (1.0, 1.0, 1.0)  # B, G, R after auto white balance
    noise_std: float = 2.0  # sensor noise (8-bit levels) at unit gain
    vignette: float = 0.25  # brightness loss in the corners
    target_level: float = 118.0  # auto exposure aims the mean at this level
    ae_time_s: float = 0.35  # auto exposure reaction time

    def as_dict(self) -> dict:
        return {
            "brightness": round(self.brightness, 4),
            "wb_gains_bgr": [round(g, 4) for g in self.wb_gains],
            "noise_std": self.noise_std,
            "vignette": self.vignette,
            "auto_exposure_target": self.target_level,
            "auto_exposure_time_s": self.ae_time_s,
        }


def random_photometry(rng, noise_std=2.0) -> Photometry:
    # Lighting differs between clips (time of day, which lights are on) and the camera's white
    # balance never fully corrects a warm or cool cast.
    warmth = rng.normal(0, 0.06)
    return Photometry(
        brightness=float(np.exp(rng.normal(0, 0.25))),
        wb_gains=(float(1 - warmth), 1.0, float(1 + warmth)),
        noise_std=float(noise_std),
        vignette=float(rng.uniform(0.15, 0.35)),
    )


class FrameMaker:
    def __init__(self, scene, K: Intrinsics, photometry: Photometry, rng):
        self.scene = scene
        self.K = K
        self.photometry = photometry
        self.rng = rng
        w, h = K.width, K.height
        # Grid node j sits at pixel S*j - (S/2 + 0.5): then cv2.resize by S is exact bilinear
        # interpolation of the nodes, shifted by S pixels (cropped off), covering the whole frame.
        step = MAP_STEP_PX
        nx = int(np.ceil(w / step)) + 2
        ny = int(np.ceil(h / step)) + 2
        offset = step / 2 + 0.5
        gx, gy = np.meshgrid(np.arange(nx) * step - offset, np.arange(ny) * step - offset)
        self.grid = (gx.astype(float), gy.astype(float))
        self.fine_size = (nx * step, ny * step)
        fx, fy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        self.pixels = (fx, fy)
        border = np.zeros((ny, nx), bool)
        border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
        self.border = border
        r2 = ((fx - K.cx) ** 2 + (fy - K.cy) ** 2) / (K.cx**2 + K.cy**2)
        vig = 1.0 - photometry.vignette * r2**1.5
        self.vignette = cv2.merge([np.clip(vig * 255, 0, 255).astype(np.uint8)] * 3)
        self.noise_pos, self.noise_neg = self._noise_bank(photometry.noise_std)
        self.ae_gain = None

    def _noise_bank(self, std):
        """Signed Gaussian noise split into two saturating uint8 layers (fast to apply)."""
        h, w = self.K.height + 32, self.K.width + 32
        noise = self.rng.normal(0, std, (h, w, 3)) if std > 0 else np.zeros((h, w, 3))
        pos = np.clip(np.rint(noise), 0, 255).astype(np.uint8)
        neg = np.clip(np.rint(-noise), 0, 255).astype(np.uint8)
        return pos, neg

    # -- geometry --------------------------------------------------------------------------

    def view_extent(self, pose):
        """(headings, tan elevations) of the frame's border rays, for sizing a strip."""
        R = rotation(pose.heading_deg, pose.pitch_deg, pose.roll_deg)
        gx, gy = self.grid
        d = pixel_rays(self.K, R, gx[self.border], gy[self.border])
        return heading_of(d), d[:, 2] / np.hypot(d[:, 0], d[:, 1])

    def coarse_maps(self, pose, strip):
        """Strip coordinates for the coarse grid of this frame, with parallax from C to O."""
        R = rotation(pose.heading_deg, pose.pitch_deg, pose.roll_deg)
        gx, gy = self.grid
        d = pixel_rays(self.K, R, gx, gy)
        c = np.asarray(pose.centre, float)
        hd = np.hypot(d[..., 0], d[..., 1])
        t = d[..., 2] / hd
        col = np.clip(np.rint(strip.column_of(heading_of(d))), 0, len(strip.depth) - 1)
        wall_d = strip.depth[col.astype(int)]
        ceiling = self.scene.ceiling_m
        with np.errstate(divide="ignore", invalid="ignore"):
            plane_d = np.where(t < 0, c[2] / -t, np.where(t > 0, (ceiling - c[2]) / t, np.inf))
        reach = np.minimum(wall_d, plane_d)
        hit = c + d / hd[..., None] * reach[..., None]
        v = hit - strip.origin
        return (
            strip.column_of(heading_of(v)).astype(np.float32),
            strip.row_of(v[..., 2] / np.hypot(v[..., 0], v[..., 1])).astype(np.float32),
        )

    # -- one frame ----------------------------------------------------------------------------

    def render(self, strip, pose, t_s, people, blur_px: float, dt_s: float) -> np.ndarray:
        cmx, cmy = self.coarse_maps(pose, strip)
        s, w, h = MAP_STEP_PX, self.K.width, self.K.height
        mx = cv2.resize(cmx, self.fine_size, interpolation=cv2.INTER_LINEAR)[s : s + h, s : s + w]
        my = cv2.resize(cmy, self.fine_size, interpolation=cv2.INTER_LINEAR)[s : s + h, s : s + w]
        pad = int(np.ceil(blur_px / 2)) + 3
        strip_h, strip_w = strip.image.shape[:2]
        c0 = max(int(np.floor(cmx.min())) - pad, 0)
        c1 = min(int(np.ceil(cmx.max())) + pad, strip_w)
        r0 = max(int(np.floor(cmy.min())) - 3, 0)
        r1 = min(int(np.ceil(cmy.max())) + 3, strip_h)
        crop = strip.image[r0:r1, c0:c1].copy()
        if people:
            draw_people(crop, c0, r0, strip, people, t_s)
        length = int(round(blur_px))
        if length >= 2:
            # Heading rotation during the exposure smears the cylinder horizontally: a box
            # filter along the strip rows (the paper's blur filter, eq. 1).
            crop = cv2.blur(crop, (length, 1), borderType=cv2.BORDER_REPLICATE)
        # Fixed-point maps (1/32 px) remap about 1.5x faster than float maps.
        m1, m2 = cv2.convertMaps(mx - c0, my - r0, cv2.CV_16SC2)
        frame = cv2.remap(crop, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return self._develop(frame, dt_s)

    def _develop(self, frame, dt_s):
        """Camera pipeline: auto exposure, white balance, vignetting, sensor noise."""
        ph = self.photometry
        small = cv2.resize(frame, (64, 48), interpolation=cv2.INTER_AREA)
        level = float(small.mean()) * ph.brightness + 1e-3
        wanted = float(np.clip(ph.target_level / level, 0.5, 2.5))
        if self.ae_gain is None:
            self.ae_gain = wanted
        else:
            alpha = 1.0 - np.exp(-dt_s / ph.ae_time_s)
            self.ae_gain += alpha * (wanted - self.ae_gain)
        lut = np.empty((1, 256, 3), np.uint8)
        levels = np.arange(256, dtype=np.float64)
        for ch in range(3):
            gain = ph.brightness * self.ae_gain * ph.wb_gains[ch]
            lut[0, :, ch] = np.clip(levels * gain, 0, 255)
        frame = cv2.LUT(frame, lut)
        frame = cv2.multiply(frame, self.vignette, scale=1 / 255)
        oy, ox = self.rng.integers(0, 32, 2)
        hgt, wid = frame.shape[:2]
        frame = cv2.add(frame, self.noise_pos[oy : oy + hgt, ox : ox + wid])
        return cv2.subtract(frame, self.noise_neg[oy : oy + hgt, ox : ox + wid])
