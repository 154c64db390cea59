"""`--plot out.png`: the floor plan with the bearing rays, their intersections and the estimate.

Imported only when a plot is asked for, so commands that draw nothing never load matplotlib.
It draws on an Agg canvas of its own instead of pyplot, so no global state is touched.
"""

from __future__ import annotations

import logging
import math
import os
import secrets
import textwrap
from pathlib import Path

import numpy as np
from shapely.geometry import LineString, box

from sweeploc_cli.errors import InputError
from sweeploc_cli.json_reader import read_json_file

log = logging.getLogger(__name__)

FIG_WIDTH_IN = 10.0
DPI = 120
MARGIN_FRACTION = 0.04  # of the site's larger side, around the plan
# Fixed margins (inches) instead of constrained layout, which draws the figure twice.
LEFT_IN, RIGHT_IN, TOP_IN, BOTTOM_IN = 0.75, 0.2, 0.6, 1.25
INLIER_COLOR = "tab:blue"
OUTLIER_COLOR = "tab:red"
NO_FIX_COLOR = "tab:purple"
# (colour, line style) of a used landmark and its bearing line, by how the fix treated it.
GROUP_STYLES = {
    "inlier": (INLIER_COLOR, "-"),
    "outlier": (OUTLIER_COLOR, "--"),
    "no fix": (NO_FIX_COLOR, "-"),
}
INTERSECTION_COLOR = "tab:orange"
ESTIMATE_COLOR = "tab:green"
TRUTH_COLOR = "gold"


def plot_location(ctx, artifacts: dict, location: dict, path) -> None:
    """Write a floor-plan image of `location` (location.json's dict) to `path`, atomically."""
    figure_cls, canvas_cls = _matplotlib()
    site = ctx.site
    location = location or {}
    truth = _read_truth(ctx.beside_query("truth.json"))
    estimate = _xy(location.get("xy_m")) if location.get("success") else None
    bounds = _view_bounds(site, [estimate, truth])

    height_in = _fig_height(bounds)
    fig = figure_cls(figsize=(FIG_WIDTH_IN, height_in), dpi=DPI)
    canvas_cls(fig)
    fig.subplots_adjust(
        left=LEFT_IN / FIG_WIDTH_IN,
        right=1 - RIGHT_IN / FIG_WIDTH_IN,
        top=1 - TOP_IN / height_in,
        bottom=BOTTOM_IN / height_in,
    )
    ax = fig.add_subplot()
    _draw_plan(ax, site)
    used = _used_landmarks(site, location)
    _draw_landmarks(ax, site, used, bool(location.get("success")), _relabelled_ids(artifacts))
    _draw_rays(ax, site, location, used, bounds)
    _draw_intersections(ax, location.get("intersections") or [])
    if estimate is not None:
        _draw_estimate(ax, estimate, location)
    if truth is not None:
        # Under the estimate: the bigger star still shows around it when the two nearly agree.
        ax.plot(
            *truth, "*", ms=14, color=TRUTH_COLOR, mec="black", mew=0.8, label="truth", zorder=6
        )
    _finish_axes(ax, bounds, _title(site, location, estimate, truth))
    save_figure_atomically(fig, Path(path))


# -- setup ---------------------------------------------------------------------------------


def _matplotlib():
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        missing = "plots need matplotlib, which is missing: pip install matplotlib"
        raise InputError(missing) from None
    return Figure, FigureCanvasAgg


def _xy(value) -> np.ndarray | None:
    """A finite (x, y) array, or None for anything else (missing, null, malformed)."""
    try:
        xy = np.asarray(value, float).reshape(2)
    except (TypeError, ValueError):
        return None
    return xy if np.isfinite(xy).all() else None


def _read_truth(truth_path: Path | None) -> np.ndarray | None:
    """The true position from truth.json beside the query (simulated sweeps), if there is one."""
    if truth_path is None or not truth_path.is_file():
        return None
    try:
        raw = read_json_file(truth_path)
    except (OSError, ValueError) as exc:
        # The truth only decorates the plot; a broken one must not cost the user the image.
        log.warning("plot: ignoring unreadable %s (%s)", truth_path, exc)
        return None
    return _xy(raw.get("position_xy_m")) if isinstance(raw, dict) else None


def _view_bounds(site, points) -> tuple[float, float, float, float]:
    """The plan's bounds plus a margin, grown to show the estimate and truth if they fall off it."""
    x0, y0, x1, y1 = site.boundary.bounds
    for p in points:
        if p is not None:
            x0, y0, x1, y1 = min(x0, p[0]), min(y0, p[1]), max(x1, p[0]), max(y1, p[1])
    pad = MARGIN_FRACTION * max(x1 - x0, y1 - y0, 1.0)
    return x0 - pad, y0 - pad, x1 + pad, y1 + pad


def _fig_height(bounds) -> float:
    # Follow the plan's aspect so a long mall is not a thin strip in a square of white, plus
    # room for the title and the legend underneath.
    x0, y0, x1, y1 = bounds
    plan_width_in = FIG_WIDTH_IN - LEFT_IN - RIGHT_IN
    plan_height_in = plan_width_in * (y1 - y0) / max(x1 - x0, 1e-9)
    return float(np.clip(plan_height_in + TOP_IN + BOTTOM_IN, 4.0, 14.0))


# -- the plan ------------------------------------------------------------------------------


def _draw_plan(ax, site) -> None:
    _fill(ax, site.boundary, face="white", edge="#333333", lw=1.6, zorder=0)
    for obstacle in site.obstacles:
        wall = obstacle.kind == "wall"
        face, edge = ("#555555", "#333333") if wall else ("#c8c8c8", "#8c8c8c")
        _fill(ax, obstacle.polygon, face=face, edge=edge, lw=0.6, zorder=1)


def _fill(ax, geometry, face, edge, lw, zorder) -> None:
    """Fill a shapely (Multi)Polygon, holes included."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    polygons = getattr(geometry, "geoms", [geometry])
    for poly in polygons:
        if poly.is_empty or poly.geom_type != "Polygon":
            continue
        rings = [poly.exterior, *poly.interiors]
        path = MplPath.make_compound_path(
            *[MplPath(np.asarray(ring.coords)[:, :2], closed=True) for ring in rings]
        )
        ax.add_patch(PathPatch(path, facecolor=face, edgecolor=edge, lw=lw, zorder=zorder))


def _used_landmarks(site, location: dict) -> dict[str, dict]:
    """The location's landmark records that name a landmark of this site, by id."""
    known = {lm.id for lm in site.landmarks}
    used = {}
    for record in location.get("landmarks") or []:
        if isinstance(record, dict) and record.get("id") in known:
            used.setdefault(record["id"], record)
    return used


def _relabelled_ids(artifacts) -> set[str]:
    """Landmarks the filter assigned to some key frame against the frame's own best guess."""
    artifact = (artifacts or {}).get("filter")
    data = getattr(artifact, "data", None)
    observations = data.get("observations") if isinstance(data, dict) else None
    return {
        obs["landmark"]
        for obs in observations or []
        if isinstance(obs, dict) and obs.get("argmax") not in (None, obs.get("landmark"))
    }


def _draw_landmarks(ax, site, used: dict, success: bool, relabelled: set[str]) -> None:
    if not site.landmarks:
        return
    xy = np.array([lm.xy_m for lm in site.landmarks], float)
    ax.scatter(*xy.T, s=10, marker="s", color="#777777", zorder=3, label="landmark")
    for lm in site.landmarks:
        # Nudge the label into the room, in front of the board, so it does not sit on the wall.
        dx, dy = 5 * lm.facing_vector
        ax.annotate(
            lm.id,
            lm.xy_m,
            xytext=(dx, dy),
            textcoords="offset points",
            fontsize=6,
            ha=_align(dx, "left", "right"),
            va=_align(dy, "bottom", "top"),
            color="#444444",
            zorder=7,
        )
    for group, (color, _) in GROUP_STYLES.items():
        ids = [i for i, r in used.items() if _group(r, success) == group]
        if ids:
            pts = np.array([site.landmarks[site.landmark_index(i)].xy_m for i in ids], float)
            ax.scatter(
                *pts.T,
                s=40,
                marker="s",
                color=color,
                ec="black",
                lw=0.5,
                zorder=4,
                label=f"used ({group})",
            )
    ringed = [lm.xy_m for lm in site.landmarks if lm.id in relabelled and lm.id in used]
    if ringed:
        ax.scatter(
            *np.array(ringed, float).T,
            s=150,
            marker="o",
            facecolor="none",
            ec="black",
            lw=0.8,
            zorder=4,
            label="relabelled by filter",
        )


def _align(offset: float, positive: str, negative: str) -> str:
    # Anchor the text on the side facing its marker, so the text never covers the marker.
    if abs(offset) < 1.5:
        return "center"
    return positive if offset > 0 else negative


# -- the geometry of the fix ---------------------------------------------------------------


def _draw_rays(ax, site, location: dict, used: dict, bounds) -> None:
    """Each used landmark's bearing line, from the board back toward the viewer."""
    success = bool(location.get("success"))
    errors = location.get("compass_errors_deg")
    bias = _finite(location.get("compass_bias_deg"), 0.0)
    clip = box(*bounds)
    reach = 2.0 * math.hypot(bounds[2] - bounds[0], bounds[3] - bounds[1])
    labelled = set()
    for lm_id, record in used.items():
        bearing = _finite(record.get("bearing_deg"), None)
        if bearing is None:
            continue
        # Remove the estimated compass error (per landmark when the method gives one) so the
        # rays meet where the estimate was computed.
        correction = bias
        if isinstance(errors, dict):
            correction = _finite(errors.get(lm_id), bias)
        segment = _ray(
            site.landmarks[site.landmark_index(lm_id)].xy_m, bearing - correction, reach, clip
        )
        if segment is None:
            continue
        group = _group(record, success)
        color, style = GROUP_STYLES[group]
        label = f"bearing line ({group})"
        ax.plot(
            *segment,
            style,
            color=color,
            lw=0.9,
            alpha=0.8,
            zorder=2,
            label=None if label in labelled else label,
        )
        labelled.add(label)


def _group(record: dict, success: bool) -> str:
    # Without a fix nothing was judged, so "outlier" would be a false accusation.
    if not success:
        return "no fix"
    return "inlier" if record.get("inlier") else "outlier"


def _ray(origin, bearing_deg: float, reach: float, clip):
    """(xs, ys) of the ray from `origin` in direction bearing + 180 deg, clipped to `clip`."""
    # The viewer saw the board at `bearing`, so the viewer stands behind it on the reverse ray.
    rad = math.radians(bearing_deg + 180.0)
    end = (origin[0] + reach * math.sin(rad), origin[1] + reach * math.cos(rad))
    part = LineString([origin, end]).intersection(clip)
    if part.is_empty or part.geom_type != "LineString":
        return None
    xs, ys = np.asarray(part.coords).T
    return xs, ys


def _draw_intersections(ax, intersections: list) -> None:
    pts, weights = [], []
    for record in intersections:
        xy = _xy(record.get("xy_m")) if isinstance(record, dict) else None
        if xy is not None:
            pts.append(xy)
            weights.append(max(_finite(record.get("weight"), 1.0), 0.0))
    if not pts:
        return
    weights = np.asarray(weights)
    top = weights.max() if weights.max() > 0 else 1.0
    ax.scatter(
        *np.array(pts).T,
        s=6 + 40 * weights / top,
        color=INTERSECTION_COLOR,
        alpha=0.7,
        lw=0,
        zorder=3,
        label="pair intersection (size = weight)",
    )


def _draw_estimate(ax, xy: np.ndarray, location: dict) -> None:
    from matplotlib.patches import Circle, Ellipse

    shape = _ellipse(location.get("covariance_m2"))
    if shape is not None:
        width, height, angle = shape
        # the 68% region the locator states (its d2 bound), else a Gaussian's
        d2 = _finite(((location.get("regions") or {}).get("68") or {}).get("d2"), 2.2789)
        scale = math.sqrt(d2)
        patch = Ellipse(xy, scale * width, scale * height, angle=angle, label="68% region")
    else:
        radius = _finite(location.get("uncertainty_m"), None)
        patch = Circle(xy, radius, label="uncertainty") if radius and radius > 0 else None
    if patch is not None:
        patch.set(facecolor=ESTIMATE_COLOR, alpha=0.2, edgecolor=ESTIMATE_COLOR, lw=1.2, zorder=5)
        ax.add_patch(patch)
    ax.plot(*xy, "o", ms=8, color=ESTIMATE_COLOR, mec="black", mew=0.8, label="estimate", zorder=7)


def _ellipse(covariance) -> tuple[float, float, float] | None:
    """(width, height, angle deg) of the 1-sigma ellipse of a 2x2 covariance, None if unusable."""
    try:
        cov = np.asarray(covariance, float).reshape(2, 2)
    except (TypeError, ValueError):
        return None
    if not np.isfinite(cov).all():
        return None
    values, vectors = np.linalg.eigh((cov + cov.T) / 2)
    if values.max() <= 0:
        return None
    values = np.clip(values, 0.0, None)
    angle = math.degrees(math.atan2(vectors[1, 1], vectors[0, 1]))
    return 2 * math.sqrt(values[1]), 2 * math.sqrt(values[0]), angle


def _finite(value, default):
    try:
        value = float(value)
    except (TypeError, ValueError):
        return default
    return value if math.isfinite(value) else default


# -- labels and output ---------------------------------------------------------------------


def _title(site, location: dict, estimate, truth) -> str:
    method = location.get("method") or "?"
    head = f"{site.name} - locate={method}"
    if not location.get("success"):
        reason = location.get("reason") or "unknown reason"
        return textwrap.fill(f"{head}: no fix ({reason})", 110)
    parts = [head]
    if estimate is not None:
        parts.append(f"estimate ({estimate[0]:.2f}, {estimate[1]:.2f}) m")
    bias = _finite(location.get("compass_bias_deg"), None)
    if bias is not None:
        parts.append(f"compass bias {bias:+.1f} deg")
    if estimate is not None and truth is not None:
        parts.append(f"error {float(np.linalg.norm(estimate - truth)):.2f} m")
    return textwrap.fill(", ".join(parts), 110)


def _finish_axes(ax, bounds, title: str) -> None:
    x0, y0, x1, y1 = bounds
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.tick_params(labelsize=8)
    ax.set_title(title, fontsize=10)
    # Below the plan, not on it: any spot inside could hide the part of the map that matters.
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.figure.legend(
            handles,
            labels,
            loc="lower center",
            bbox_to_anchor=(0.5, 0.01),
            ncol=5,
            fontsize=8,
            frameon=False,
        )


def save_figure_atomically(fig, path: Path) -> None:
    """Render to a temp file beside `path`, then rename, so no half-written image is left."""
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in fig.canvas.get_supported_filetypes():
        fmt = "png"
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # "xb" honours the umask (unlike mkstemp's 0600), so the result has normal permissions.
        with open(tmp, "xb") as out:
            fig.savefig(out, format=fmt, dpi=DPI)
        os.replace(tmp, path)
    except OSError as exc:
        _discard(tmp)
        raise InputError(f"cannot write plot {path}: {exc.strerror or exc}") from None
    except BaseException:
        _discard(tmp)
        raise


def _discard(tmp: Path) -> None:
    # The temp file may never have existed (e.g. the folder could not be made): nothing to do.
    try:
        tmp.unlink()
    except OSError:
        pass
