"""Brand logos: simple-icons SVGs rendered to RGBA with resvg, or a site's own images.

Rendering happens at run time and is cached per process; no logo image is committed.
"""

from __future__ import annotations

import warnings
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

import sweeploc_cli.models.opencv_logs  # noqa: F401 - OpenCV's own lines off stderr


def brand_icon(slug: str):
    """The simple-icons entry for `slug`, or None if the pack has no such brand."""
    import simple_icons_pack

    return simple_icons_pack.get_icon(slug)


# Pixels an image read from a site pack or survey may have: a phone photo is 12-50 MP. A
# 20000x20000 PNG of 1.1 MB would take 2.4 GB to decode (issue 12, finding 7).
MAX_IMAGE_PIXELS = 50_000_000


def image_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from the file's header, without decoding it; None if not an image.

    Pillow reads the header only (OpenCV has no header-only read); its own bomb check would
    warn on stderr or raise for huge sizes, so both count as "too big" here.
    """
    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(path) as image:
                return image.size
    except (Image.DecompressionBombWarning, Image.DecompressionBombError):
        return (MAX_IMAGE_PIXELS + 1, 1)
    except (OSError, ValueError, SyntaxError):  # not an image Pillow knows
        return None


def too_many_pixels(path: Path) -> str | None:
    """Why the image at `path` is too big to read, or None."""
    size = image_size(path)
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        return f"image {path} has more than {MAX_IMAGE_PIXELS / 1e6:g} million pixels"
    return None


def image_readable(path: Path) -> bool:
    """Whether OpenCV decodes the file; check `too_many_pixels` first (this decodes it)."""
    return path.is_file() and cv2.imread(str(path), cv2.IMREAD_UNCHANGED) is not None


def hex_to_bgr(color: str) -> tuple[int, int, int]:
    """'#RRGGBB' to OpenCV's blue-green-red order (all images here are BGR)."""
    color = color.lstrip("#")
    return int(color[4:6], 16), int(color[2:4], 16), int(color[0:2], 16)


@lru_cache(maxsize=256)
def icon_mask(slug: str, size_px: int) -> np.ndarray:
    """Coverage mask (float32 0..1, size_px square) of a simple-icons logo shape."""
    import resvg_py

    icon = brand_icon(slug)
    if icon is None:
        raise KeyError(f"unknown simple-icons slug {slug!r}")
    png = resvg_py.svg_to_bytes(svg_string=icon.svg, width=size_px, height=size_px)
    rgba = cv2.imdecode(np.frombuffer(bytes(png), np.uint8), cv2.IMREAD_UNCHANGED)
    return rgba[..., 3].astype(np.float32) / 255.0


def render_logo(logo, size_px: int) -> np.ndarray:
    """The logo as (bgr uint8 image, alpha float32 0..1), longest side `size_px`."""
    if logo.source == "simple-icons":
        alpha = icon_mask(logo.slug, size_px)
        bgr = np.empty((*alpha.shape, 3), np.uint8)
        bgr[:] = hex_to_bgr(logo.color)
        return bgr, alpha
    return _image_logo(str(logo.path), size_px)


@lru_cache(maxsize=128)
def _image_logo(path: str, size_px: int):
    too_big = too_many_pixels(Path(path))
    if too_big:
        raise OSError(too_big)
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise OSError(f"cannot read logo image {path}")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGRA)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2BGRA)
    scale = size_px / max(img.shape[:2])
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return img[..., :3].copy(), img[..., 3].astype(np.float32) / 255.0
