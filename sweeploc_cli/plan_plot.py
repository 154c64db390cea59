"""`sweeploc plan SITE --out plan.png`: the site pack drawn for a person to check at a
glance (an import, above all): walls and obstacles by kind, the accessible area, magnetic
zones, and every landmark with its id and an arrow the way it faces, in orange when an
import guessed some of its values or it has no logo."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sweeploc_cli.plot import (
    DPI,
    FIG_WIDTH_IN,
    _draw_plan,
    _fig_height,
    _fill,
    _finish_axes,
    _matplotlib,
    _view_bounds,
    save_figure_atomically,
)

ZONE_COLOR = "tab:purple"
CHECK_COLOR = "tab:orange"
ARROW_M_FRACTION = 0.025  # of the plan's larger side


def plot_site_plan(site, path: Path, level=None) -> None:
    """site: one site pack; level: the `models.levels.Level` it is, named in the title."""
    figure_cls, canvas_cls = _matplotlib()
    bounds = _view_bounds(site, [])
    height_in = _fig_height(bounds)
    fig = figure_cls(figsize=(FIG_WIDTH_IN, height_in), dpi=DPI)
    canvas_cls(fig)
    fig.subplots_adjust(left=0.075, right=0.98, top=1 - 0.6 / height_in, bottom=1.25 / height_in)
    ax = fig.add_subplot()
    _draw_plan(ax, site)
    for zone in site.magnetic_zones:
        _fill(ax, zone.polygon, face="none", edge=ZONE_COLOR, lw=1.0, zorder=2)
        ax.annotate(zone.id, zone.polygon.centroid.coords[0], fontsize=6, color=ZONE_COLOR,
                    ha="center", va="center", zorder=7)  # fmt: skip
    if site.magnetic_zones:
        ax.plot([], [], color=ZONE_COLOR, lw=1.0, label="magnetic zone")
    reach = ARROW_M_FRACTION * max(bounds[2] - bounds[0], bounds[3] - bounds[1])
    for lm in site.landmarks:
        color = CHECK_COLOR if lm.defaults or lm.logo is None else "tab:blue"
        x, y = lm.xy_m
        dx, dy = reach * lm.facing_vector
        ax.annotate("", (x + dx, y + dy), (x, y), zorder=5,
                    arrowprops={"arrowstyle": "-|>", "color": color, "lw": 1.0})  # fmt: skip
        ax.annotate(lm.id, (x + 1.3 * dx, y + 1.3 * dy), fontsize=6, color=color,
                    ha="center", va="center", zorder=7)  # fmt: skip
    xy = np.array([lm.xy_m for lm in site.landmarks], float).reshape(-1, 2)
    checked = np.array([bool(lm.defaults or lm.logo is None) for lm in site.landmarks])
    for mask, color, label in ((~checked, "tab:blue", "landmark"),
                               (checked, CHECK_COLOR, "landmark to check")):  # fmt: skip
        if mask.any():
            ax.scatter(*xy[mask].T, s=14, marker="s", color=color, zorder=6, label=label)
    if site.geography is not None:
        _draw_norths(ax, site.geography, bounds, reach)
    stats = site.statistics()
    where = site.name if level is None else f"{site.name}, level {level.label}"
    title = (f"{where}: {stats['landmarks']} landmarks, floor {stats['floor_area_m2']:.0f} m2, "
             f"accessible {stats['accessible_area_m2']:.0f} m2")  # fmt: skip
    _finish_axes(ax, bounds, title)
    save_figure_atomically(fig, Path(path))


def _draw_norths(ax, geography, bounds, reach) -> None:
    """True and magnetic north as map bearings, in the plan's top right corner."""
    x0, y0, x1, y1 = bounds
    origin = np.array([x1 - 3 * reach, y1 - 3 * reach])
    norths = (("true N", -geography.map_rotation_deg, "black"),
              ("magnetic N", geography.magnetic_to_map_deg, ZONE_COLOR))  # fmt: skip
    for label, bearing, color in norths:
        direction = np.array([np.sin(np.radians(bearing)), np.cos(np.radians(bearing))])
        tip = origin + 2 * reach * direction
        ax.annotate("", tip, origin, zorder=8,
                    arrowprops={"arrowstyle": "-|>", "color": color, "lw": 1.2})  # fmt: skip
        ax.plot([], [], color=color, lw=1.2, label=f"{label} ({bearing % 360:.1f} deg on the map)")
