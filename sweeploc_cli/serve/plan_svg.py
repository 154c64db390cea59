"""A site's floor plan as SVG for the web page: boundary, obstacles, landmarks and their ids.

The SVG's user units are the site's metres with y flipped (SVG's y grows downward, the map's
north is +y), so a point (x, y) of the site is drawn at (x, -y); the page draws the estimate,
its ellipse and the bearing lines in the same units on top (`site_summary` says so).

Written by hand: a few path elements do not need a plotting library, and the page styles
and overlays plain SVG far more easily than a matplotlib export.
"""

from __future__ import annotations

from typing import TYPE_CHECKING
from xml.sax.saxutils import escape, quoteattr

from shapely.geometry.base import BaseGeometry

if TYPE_CHECKING:
    from sweeploc_cli.models.site import Site

MARGIN_FRACTION = 0.04  # of the larger side, around the boundary


def plan_svg(site: Site) -> str:
    """The floor plan of a `models.site.Site` as a standalone SVG document."""
    x0, y0, x1, y1 = view_box(site)
    size = max(x1 - x0, y1 - y0)
    stroke = size / 400  # the same apparent line width on every venue
    parts = [
        '<svg xmlns="http://www.w3.org/2000/svg" '
        f'viewBox="{x0:.2f} {-y1:.2f} {x1 - x0:.2f} {y1 - y0:.2f}" '
        f'data-units="m" data-y="flipped" font-family="sans-serif">',
        f"<title>{escape(site.name)}</title>",
        f'<g id="plan" stroke-width="{stroke:.3f}">',
        _path(site.boundary, 'fill="#ffffff" stroke="#333333"'),
    ]
    for obstacle in site.obstacles:
        colours = 'fill="#555555" stroke="#333333"' if obstacle.kind == "wall" else (
            'fill="#d2d2d2" stroke="#8c8c8c"'
        )  # fmt: skip
        parts.append(_path(obstacle.polygon, colours))
    for zone in site.magnetic_zones:
        parts.append(_path(zone.polygon, 'fill="#f3d9ff" stroke="#b27acc" fill-opacity="0.6"'))
    parts.append("</g>")
    parts.append(_landmarks(site, size))
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def view_box(site: Site) -> tuple[float, float, float, float]:
    """The plan's extent in site metres (x0, y0, x1, y1), with a margin."""
    x0, y0, x1, y1 = site.boundary.bounds
    margin = MARGIN_FRACTION * max(x1 - x0, y1 - y0, 1.0)
    return x0 - margin, y0 - margin, x1 + margin, y1 + margin


def _landmarks(site: Site, size: float) -> str:
    marker = size / 150
    font = size / 90
    items = ['<g id="landmarks">']
    for lm in site.landmarks:
        x, y = lm.xy_m
        dx, dy = lm.facing_vector * marker * 1.6  # the label sits in front of the board
        items.append(
            f'<g class="landmark" data-id={quoteattr(lm.id)}>'
            f"<title>{escape(lm.id)}: {escape(lm.name)}</title>"
            f'<rect x="{x - marker / 2:.3f}" y="{-y - marker / 2:.3f}" width="{marker:.3f}" '
            f'height="{marker:.3f}" fill="#777777"/>'
            f'<text x="{x + dx:.3f}" y="{-(y + dy):.3f}" font-size="{font:.3f}" '
            f'text-anchor="middle" dominant-baseline="middle" fill="#444444">'
            f"{escape(lm.id)}</text></g>"
        )
    items.append("</g>")
    return "".join(items)


def _path(geometry: BaseGeometry, style: str) -> str:
    """One path element for a (Multi)Polygon, holes included (even-odd fill)."""
    rings = []
    for polygon in getattr(geometry, "geoms", [geometry]):
        if polygon.is_empty or polygon.geom_type != "Polygon":
            continue
        for ring in (polygon.exterior, *polygon.interiors):
            points = " L".join(f"{x:.3f},{-y:.3f}" for x, y, *_ in ring.coords)
            rings.append(f"M{points} Z")
    return f'<path d="{" ".join(rings)}" fill-rule="evenodd" {style}/>'
