"""The floor constraint of the locators: a person stands on the accessible area."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import shapely
from shapely.ops import nearest_points

from sweeploc_cli.stagekit.location_record import DECIMALS


def snap_to_accessible(site, xy) -> tuple[np.ndarray, bool]:
    """(point, moved): xy itself when a person can stand there, else the nearest such point.

    Checked after rounding to the reported precision, so a point just inside an edge does not
    land on it in location.json.
    """
    xy = np.round(np.asarray(xy, float), DECIMALS)
    if site.geometry.is_accessible(xy):
        return xy, False
    nearest, _ = nearest_points(site.accessible_area, shapely.Point(xy))
    # The nearest point lies on the boundary; nudge it inside by a centimetre.
    inside = _nudge_inside(site, np.array([nearest.x, nearest.y]), xy)
    return inside, True


def _nudge_inside(site, on_edge: np.ndarray, outside: np.ndarray) -> np.ndarray:
    """A point a centimetre or so inside the floor next to on_edge (away from `outside`)."""
    away = on_edge - outside
    angles = np.radians(np.arange(0, 360, 45))
    directions = np.stack([np.sin(angles), np.cos(angles)], axis=1)
    if np.linalg.norm(away) > 1e-9:
        directions = np.vstack([away / np.linalg.norm(away), directions])
    for step in (0.01, 0.05, 0.2):
        candidates = np.round(on_edge + step * directions, DECIMALS)
        inside = np.flatnonzero(site.geometry.is_accessible(candidates))
        if len(inside):
            return candidates[inside[0]]
    return on_edge


def outside_penalty(site, cost_per_m2: float) -> Callable[[np.ndarray], np.ndarray]:
    """Penalty (P,) for points (P, 2) off the floor: cost * (1 m + distance to it)^2.

    The fixed 1 m makes any outside point worse than every inside one; the distance term gives
    the optimiser a slope back towards the floor.
    """
    area = site.accessible_area
    shapely.prepare(area)

    def penalty(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, float).reshape(-1, 2)
        result = np.zeros(len(xy))
        outside = ~shapely.contains_xy(area, xy[:, 0], xy[:, 1])
        if outside.any():
            distance = shapely.distance(area, shapely.points(xy[outside]))
            result[outside] = cost_per_m2 * (1.0 + distance) ** 2
        return result

    return penalty


def site_extent_m(site) -> float:
    minx, miny, maxx, maxy = site.boundary.bounds
    return float(math.hypot(maxx - minx, maxy - miny))


# Draws of the position's Gaussian used to cut it to the floor: the covariance of what stays
# is good to a few percent, in about a millisecond.
FLOOR_CUT_DRAWS = 4000
FLOOR_CUT_MIN_KEPT = 200


def floor_cut_covariance(site, xy, covariance) -> np.ndarray:
    """The position covariance once the floor plan has its say: the Gaussian N(xy, C) without
    the part of it that lies in walls and solids, as its second moment about xy.

    Bearings alone cannot tell a position in a 12 m corridor from one 10 m into the shop
    beside it; the floor can. The draws are seeded, so the same fix states the same
    uncertainty. Where almost nothing of the Gaussian is on the floor, C is kept.
    """
    cov = np.asarray(covariance, float)
    rng = np.random.default_rng(0)
    draws = rng.multivariate_normal(np.asarray(xy, float), cov, FLOOR_CUT_DRAWS, method="cholesky")
    kept = draws[site.geometry.is_accessible(draws)]
    if len(kept) < FLOOR_CUT_MIN_KEPT:
        return cov
    offset = kept - np.asarray(xy, float)
    return offset.T @ offset / len(kept)
