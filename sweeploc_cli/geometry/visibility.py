"""Geometry queries on a site: where one can stand, what blocks the view, which boards are seen.

Built on shapely 2's vectorised predicates and an STRtree of the obstacles, so later stages can
ask thousands of line-of-sight questions at once (HMM transition estimation, visibility tables).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import shapely
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from sweeploc_cli.models.site import Site

DEFAULT_RANGE_M = 30.0
DEFAULT_MAX_VIEW_ANGLE_DEG = 75.0
# A board hangs on a wall: test sight to a point just in front of it, not inside the wall.
BOARD_STANDOFF_M = 0.05

# How likely a detector is to report a board it has a line of sight to (`detection_likelihood`,
# issue 17). Real signs are read at grazing angles and far away, only less often, so this
# falls off smoothly instead of stopping at a cut-off: the projected width goes as cos(angle),
# so full up to FULL_VIEW_ANGLE_DEG and zero only edge-on; full up to FULL_RANGE_M and zero
# at ZERO_RANGE_M (a 0.6 m board is ~9 px tall at 50 m in an 800x600 sweep).
FULL_VIEW_ANGLE_DEG = 70.0
FULL_RANGE_M = 30.0
ZERO_RANGE_M = 60.0
# Sight lines go to the board's centre and to points this far out towards each edge (as a
# fraction of the half width): the share that is clear is how much of the board can be seen.
SIGHT_LINE_SPREAD = 0.8
# Below this a board counts as not seen at all: the build's table stores likelihoods in 1/255.
MIN_LIKELIHOOD = 1 / 255


class SiteGeometry:
    def __init__(self, site: Site):
        self.site = site
        self.accessible = site.accessible_area
        shapely.prepare(self.accessible)
        self.boundary = site.boundary
        shapely.prepare(self.boundary)
        self.obstacle_polygons = np.array([o.polygon for o in site.obstacles], dtype=object)
        self.tree = shapely.STRtree(self.obstacle_polygons)
        self.landmark_xy = np.array([lm.xy_m for lm in site.landmarks], float).reshape(-1, 2)
        self.landmark_facing = np.array([lm.facing_vector for lm in site.landmarks], float).reshape(
            -1, 2
        )
        self.board_points = self.landmark_xy + BOARD_STANDOFF_M * self.landmark_facing
        tangent = np.stack([self.landmark_facing[:, 1], -self.landmark_facing[:, 0]], axis=1)
        half_width = np.array([lm.width_m for lm in site.landmarks], float) / 2
        spread = (SIGHT_LINE_SPREAD * half_width)[:, None] * tangent
        # (3, K, 2): the board's left, centre and right sight-line targets
        self.board_sight_points = np.stack(
            [self.board_points - spread, self.board_points, self.board_points + spread]
        )

    def is_accessible(self, xy: ArrayLike) -> np.ndarray | bool:
        """True where a person can stand (inside the boundary, outside every obstacle)."""
        xy = np.asarray(xy, float)
        inside = shapely.contains_xy(self.accessible, xy[..., 0], xy[..., 1])
        return bool(inside) if inside.ndim == 0 else inside

    def line_of_sight(self, a: ArrayLike, b: ArrayLike) -> np.ndarray | bool:
        """True where the straight segment a-b crosses no obstacle and stays inside the walls.

        a, b: (2,) or (N, 2) arrays (broadcast against each other).
        """
        a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
        flat_a, flat_b = a.reshape(-1, 2), b.reshape(-1, 2)
        coords = np.stack([flat_a, flat_b], axis=1)
        lines = shapely.linestrings(coords)
        clear = shapely.covered_by(lines, self.boundary)
        if len(self.obstacle_polygons):
            hit_lines, _ = self.tree.query(lines, predicate="intersects")
            clear[np.unique(hit_lines)] = False
        result = clear.reshape(a.shape[:-1])
        return bool(result) if result.ndim == 0 else result

    def visible_landmarks(
        self,
        xy: ArrayLike,
        max_range_m: float = DEFAULT_RANGE_M,
        max_view_angle_deg: float = DEFAULT_MAX_VIEW_ANGLE_DEG,
    ) -> np.ndarray:
        """Indices of landmarks a viewer at xy can see: in range, facing the viewer, unoccluded."""
        xy = np.asarray(xy, float)
        to_viewer = xy[None, :] - self.landmark_xy
        distance = np.linalg.norm(to_viewer, axis=1)
        cos_angle = np.einsum("ij,ij->i", to_viewer, self.landmark_facing) / np.maximum(
            distance, 1e-9
        )
        candidates = np.flatnonzero(
            (distance <= max_range_m)
            & (distance > 0.1)
            & (cos_angle >= np.cos(np.radians(max_view_angle_deg)))
        )
        if not len(candidates):
            return candidates
        seen = self.line_of_sight(
            np.broadcast_to(xy, (len(candidates), 2)), self.board_points[candidates]
        )
        return candidates[np.atleast_1d(seen)]

    def visibility_matrix(
        self,
        points: ArrayLike,
        max_range_m: float = DEFAULT_RANGE_M,
        max_view_angle_deg: float = DEFAULT_MAX_VIEW_ANGLE_DEG,
        batch: int = 20000,
        progress: Callable[[int], None] | None = None,
    ) -> np.ndarray:
        """(P, K) bool: landmark k is visible from point p (as `visible_landmarks`, for many).

        The cheap range and facing tests run on all pairs in numpy; only the surviving pairs
        go to the (vectorised) line-of-sight test, in batches to bound memory.
        """
        points = np.asarray(points, float).reshape(-1, 2)
        result = np.zeros((len(points), len(self.landmark_xy)), bool)
        cos_min = np.cos(np.radians(max_view_angle_deg))
        rows_per_batch = max(1, batch // max(1, len(self.landmark_xy)))
        for start in range(0, len(points), rows_per_batch):
            chunk = points[start : start + rows_per_batch]
            distance, cos_angle = self._distance_and_facing(chunk)
            candidate = (distance <= max_range_m) & (distance > 0.1) & (cos_angle >= cos_min)
            p_idx, k_idx = np.nonzero(candidate)
            if len(p_idx):
                seen = np.atleast_1d(self.line_of_sight(chunk[p_idx], self.board_points[k_idx]))
                result[start + p_idx[seen], k_idx[seen]] = True
            if progress is not None:
                progress(len(chunk))
        return result

    def detection_likelihood(
        self,
        points: ArrayLike,
        batch: int = 20000,
        progress: Callable[[int], None] | None = None,
    ) -> np.ndarray:
        """(P, K) float32 in [0, 1]: how likely a detector at point p is to report landmark k.

        The product of three factors: the view angle off the board's normal (`angle_factor`),
        the range (`range_factor`) and the share of the board's three sight lines (left edge,
        centre, right edge) that no wall or obstacle blocks. Zero behind the board, beyond
        ZERO_RANGE_M or with every sight line blocked. The build tabulates it on the grid; the
        HMM's simulated sweeps draw what they see from it and locate=robust weighs positions
        by it, so both treat a grazing or half-hidden board the same way.
        """
        points = np.asarray(points, float).reshape(-1, 2)
        result = np.zeros((len(points), len(self.landmark_xy)), np.float32)
        rows_per_batch = max(1, batch // max(1, len(self.landmark_xy)))
        for start in range(0, len(points), rows_per_batch):
            chunk = points[start : start + rows_per_batch]
            distance, cos_angle = self._distance_and_facing(chunk)
            prior = angle_factor(cos_angle) * range_factor(distance) * (distance > 0.1)
            p_idx, k_idx = np.nonzero(prior >= MIN_LIKELIHOOD)
            if len(p_idx):
                clear = np.zeros(len(p_idx))
                for targets in self.board_sight_points:
                    clear += np.atleast_1d(self.line_of_sight(chunk[p_idx], targets[k_idx]))
                likelihood = prior[p_idx, k_idx] * clear / 3
                result[start + p_idx, k_idx] = np.where(likelihood >= MIN_LIKELIHOOD, likelihood, 0)
            if progress is not None:
                progress(len(chunk))
        return result

    def _distance_and_facing(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P, K) distances from each point to each board, and the cosine of the angle
        between the board's normal and the direction to the point."""
        to_viewer = points[:, None, :] - self.landmark_xy[None, :, :]
        distance = np.linalg.norm(to_viewer, axis=-1)
        cos_angle = np.einsum("pkd,kd->pk", to_viewer, self.landmark_facing) / np.maximum(
            distance, 1e-9
        )
        return distance, cos_angle

    def random_accessible_points(
        self, rng: np.random.Generator, n: int, margin_m: float = 0.5
    ) -> np.ndarray:
        """n uniform random points in the accessible area, at least margin_m from any wall."""
        area = self.accessible.buffer(-margin_m) if margin_m > 0 else self.accessible
        if area.is_empty:
            area = self.accessible
        shapely.prepare(area)
        minx, miny, maxx, maxy = area.bounds
        points: list[np.ndarray] = []
        while len(points) < n:
            batch = rng.uniform([minx, miny], [maxx, maxy], size=(max(64, 4 * n), 2))
            keep = shapely.contains_xy(area, batch[:, 0], batch[:, 1])
            points.extend(batch[keep])
        return np.array(points[:n])


def smoothstep(x: ArrayLike) -> np.ndarray:
    """0 below 0, 1 above 1, 3x^2 - 2x^3 between: a ramp with flat ends."""
    t = np.clip(np.asarray(x, float), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def angle_factor(cos_angle: ArrayLike) -> np.ndarray:
    """1 up to FULL_VIEW_ANGLE_DEG off the board's normal, 0 edge-on and behind (0.51 at 80
    degrees, 0.22 at 84): the board's projected width goes as the cosine."""
    return smoothstep(np.asarray(cos_angle, float) / np.cos(np.radians(FULL_VIEW_ANGLE_DEG)))


def range_factor(distance_m: ArrayLike) -> np.ndarray:
    """1 up to FULL_RANGE_M, 0 from ZERO_RANGE_M on (0.26 at 50 m)."""
    d = np.asarray(distance_m, float)
    return smoothstep((ZERO_RANGE_M - d) / (ZERO_RANGE_M - FULL_RANGE_M))
