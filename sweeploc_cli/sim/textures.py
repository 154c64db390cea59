"""Procedural, tileable surface textures (BGR uint8) for walls, floors and ceilings.

Noise is made periodic by construction (filtered in the Fourier domain), so every tile repeats
without seams. Each texture covers `TILE_M` metres square.
"""

from __future__ import annotations

import numpy as np

TILE_PX = 256
TILE_M = 2.4  # one tile covers 2.4 m: a whole number of 0.6 m floor and ceiling panels


def periodic_noise(rng: np.random.Generator, size: int, cutoff: float) -> np.ndarray:
    """Zero-mean, unit-std noise that tiles seamlessly; `cutoff` in cycles per tile."""
    spectrum = rng.normal(size=(size, size)) + 1j * rng.normal(size=(size, size))
    fy = np.fft.fftfreq(size)[:, None] * size
    fx = np.fft.fftfreq(size)[None, :] * size
    spectrum *= np.exp(-(fx**2 + fy**2) / (2 * cutoff**2))
    field = np.real(np.fft.ifft2(spectrum))
    return ((field - field.mean()) / (field.std() + 1e-9)).astype(np.float32)


def _to_bgr(luma: np.ndarray, bgr: tuple[float, float, float]) -> np.ndarray:
    img = luma[..., None] * np.asarray(bgr, np.float32)[None, None, :]
    return np.clip(img, 0, 255).astype(np.uint8)


def _panel_lines(size: int, panels: int, width_px: int) -> np.ndarray:
    """1 where grout/joint lines between `panels` panels per tile run, else 0."""
    pos = np.arange(size) % (size // panels)
    line = (pos < width_px).astype(np.float32)
    return np.maximum(line[:, None], line[None, :])


def plaster(rng, color) -> np.ndarray:
    luma = 0.92 + 0.025 * periodic_noise(rng, TILE_PX, 6) + 0.02 * periodic_noise(rng, TILE_PX, 60)
    return _to_bgr(luma, color)


def floor_tiles(rng, color) -> np.ndarray:
    panels = 4  # 0.6 m tiles
    size = TILE_PX // panels
    idx = np.arange(TILE_PX) // size
    per_tile = rng.normal(0, 0.04, size=(panels, panels)).astype(np.float32)
    luma = 0.9 + per_tile[idx[:, None], idx[None, :]]
    luma += 0.03 * periodic_noise(rng, TILE_PX, 40) + 0.02 * periodic_noise(rng, TILE_PX, 8)
    luma -= 0.35 * _panel_lines(TILE_PX, panels, 2)
    return _to_bgr(luma, color)


def wood(rng, color) -> np.ndarray:
    planks = 8
    x = np.arange(TILE_PX)
    plank = x // (TILE_PX // planks)
    per_plank = rng.normal(0, 0.06, size=planks).astype(np.float32)[plank]
    grain = periodic_noise(rng, TILE_PX, 30)
    # Grain runs along the planks: smear the noise vertically.
    grain = 0.5 * grain + 0.5 * np.roll(grain, 3, axis=0)
    luma = 0.85 + per_plank[None, :] + 0.06 * grain
    luma -= 0.3 * (x % (TILE_PX // planks) < 2)[None, :]
    return _to_bgr(luma, color)


def metal(rng, color) -> np.ndarray:
    brushed = periodic_noise(rng, TILE_PX, 80)
    brushed = brushed.mean(axis=1, keepdims=True) * 0.6 + 0.4 * brushed
    luma = 0.85 + 0.06 * brushed + 0.03 * periodic_noise(rng, TILE_PX, 4)
    luma -= 0.25 * _panel_lines(TILE_PX, 2, 2)
    return _to_bgr(luma, color)


def shopfront(rng, color) -> np.ndarray:
    """Glazed front: dark glass with reflections and vertical mullions every 1.2 m."""
    luma = 0.45 + 0.12 * periodic_noise(rng, TILE_PX, 3) + 0.05 * periodic_noise(rng, TILE_PX, 20)
    x = np.arange(TILE_PX)
    mullion = (x % (TILE_PX // 2) < 5).astype(np.float32)[None, :]
    luma = luma * (1 - mullion) + 0.95 * mullion
    return _to_bgr(luma, color)


def ceiling(rng) -> np.ndarray:
    """Suspended ceiling panels with one bright light panel per tile."""
    luma = 0.82 + 0.02 * periodic_noise(rng, TILE_PX, 30)
    luma -= 0.2 * _panel_lines(TILE_PX, 4, 2)
    q = TILE_PX // 4
    luma[q + 3 : 2 * q - 3, q + 3 : 2 * q - 3] = 1.25  # the light saturates: realistic glare
    return _to_bgr(luma, (215, 220, 222))


# Surface kinds the renderer knows, each with its texture maker and a palette of tints.
MATERIALS = {
    "wall": (plaster, [(200, 205, 210), (185, 200, 215), (210, 210, 200), (170, 185, 195)]),
    "stall": (wood, [(60, 110, 160), (50, 80, 120), (90, 140, 180), (120, 150, 170)]),
    "shop": (shopfront, [(150, 140, 130), (120, 130, 140), (160, 150, 140)]),
    "pillar": (plaster, [(205, 205, 205), (180, 190, 200)]),
    "seating": (wood, [(70, 130, 90), (60, 100, 140), (100, 120, 150)]),
    "kiosk": (wood, [(80, 120, 170), (140, 90, 70)]),
    "escalator": (metal, [(190, 190, 185)]),
    "lift": (metal, [(170, 175, 180)]),
    "other": (plaster, [(190, 190, 190)]),
}
FLOOR_COLORS = [(200, 200, 195), (175, 185, 200), (190, 195, 205)]
