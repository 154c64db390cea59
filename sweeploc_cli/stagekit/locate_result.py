"""What every locate stage shares: its input sightings, the floor constraint, and location.json.

A locate stage reads the filter's observations, turns them into `Sightings` (known landmarks
only, repeated sightings merged), solves for a position, and returns `location_result(...)` or
`failure(...)`. A failed localization is a normal result (success False with a reason).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.ops import nearest_points

from sweeploc_cli.core.stage import Artifact, Stage
from sweeploc_cli.errors import InputError
from sweeploc_cli.geometry.triangulation import (
    bearings_deg,
    compass_error_objective,
    crb_position_covariance,
    crb_radius_m,
    merge_repeated,
    pair_indices,
    pair_weights,
    pairwise_intersections,
    weighted_centre,
    wrap_deg,
)

log = logging.getLogger(__name__)

DECIMALS = 4


@dataclass
class Sightings:
    """The usable landmarks of one query, one entry per landmark (first-seen order)."""

    ids: list[str]
    index: np.ndarray  # (N,) index into the site build's landmark order
    xy: np.ndarray  # (N, 2) landmark positions, m
    bearing_deg: np.ndarray  # (N,) observed bearings (merged), compass error included
    confidence: np.ndarray  # (N,) highest confidence among the landmark's sightings
    t_s: np.ndarray  # (N,) time of the landmark's most confident sighting

    def __len__(self) -> int:
        return len(self.ids)

    def subset(self, keep) -> Sightings:
        """The sightings selected by a boolean mask or an index array."""
        keep = np.arange(len(self.ids))[np.asarray(keep)]
        return Sightings(
            [self.ids[k] for k in keep],
            self.index[keep],
            self.xy[keep],
            self.bearing_deg[keep],
            self.confidence[keep],
            self.t_s[keep],
        )


class Locator(Stage):
    """Base of the locate stages: reads the filter's observations, merges repeated sightings,
    fails cleanly with too few landmarks, and hands the rest to `solve`."""

    kind = "locate"
    uses = ("site",)

    def run(self, ctx, upstream) -> Artifact:
        return Artifact(data=self.locate(ctx.site, ctx.build, observations_of(upstream), ctx.prior))

    def locate(self, site, build, observations: list[dict], prior=None) -> dict:
        """location.json's dict; callable without a context (tests, notebooks)."""
        sightings = usable_sightings(observations, build)
        too_few = too_few_landmarks(self.name, sightings, self.landmarks_needed())
        if too_few is not None:
            return too_few
        return self.solve(site, build, sightings, prior)

    def landmarks_needed(self) -> int:
        return 2

    def solve(self, site, build, sightings: Sightings, prior) -> dict:
        raise NotImplementedError


def observations_of(upstream: dict) -> list[dict]:
    """The filter stage's observation list (a clear error when the upstream lacks it)."""
    try:
        observations = upstream["filter"].data["observations"]
    except (KeyError, AttributeError, TypeError):
        raise InputError("the locate stage needs the filter artifact's 'observations'") from None
    if not isinstance(observations, list):
        raise InputError("filter 'observations' must be a list")
    return observations


def usable_sightings(observations: list[dict], build) -> Sightings:
    """Known landmarks of `observations`, repeated sightings merged (confidence-weighted).

    An unknown landmark id is skipped with a warning; a malformed observation is an error.
    """
    if build is None:
        raise InputError("locating needs the site build; run `sweeploc build-site SITE` first")
    position = {landmark: k for k, landmark in enumerate(build.landmark_ids)}
    ids, bearings, confidences, times = [], [], [], []
    for n, obs in enumerate(observations):
        landmark, bearing, conf, t = _parse_observation(obs, n)
        if landmark not in position:
            log.warning("observation %d: unknown landmark %r, skipped", n, landmark)
            continue
        ids.append(landmark)
        bearings.append(bearing)
        confidences.append(conf)
        times.append(t)
    confidences = np.array(confidences, float)
    unique, group, merged = merge_repeated(ids, np.array(bearings, float), confidences)
    best_conf = np.full(len(unique), -1.0)
    best_t = np.zeros(len(unique))
    for g, conf, t in zip(group, confidences, times, strict=True):
        if conf > best_conf[g]:
            best_conf[g], best_t[g] = conf, t
    index = np.array([position[landmark] for landmark in unique], dtype=int)
    return Sightings(
        ids=unique,
        index=index,
        xy=np.asarray(build.landmark_xy, float)[index].reshape(-1, 2),
        bearing_deg=merged,
        confidence=np.maximum(best_conf, 0.0),
        t_s=best_t,
    )


def _parse_observation(obs, n: int) -> tuple[str, float, float, float]:
    if not isinstance(obs, dict):
        raise InputError(f"observation {n} must be an object, got {type(obs).__name__}")
    landmark = obs.get("landmark")
    if not isinstance(landmark, str):
        raise InputError(f"observation {n}: 'landmark' must be a string id, got {landmark!r}")
    values = []
    for key, default in (("bearing_deg", None), ("confidence", 1.0), ("t_s", 0.0)):
        value = obs.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"observation {n}: {key!r} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise InputError(f"observation {n}: {key!r} must be finite, got {value!r}")
        values.append(float(value))
    bearing, conf, t = values
    if not 0.0 <= conf <= 1.0:
        raise InputError(f"observation {n}: 'confidence' must be within [0, 1], got {conf}")
    return landmark, bearing, conf, t


# -- the floor constraint ---------------------------------------------------------------------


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


# -- location.json ---------------------------------------------------------------------------


def _landmark_records(sightings: Sightings, residuals: list, inlier) -> list[dict]:
    """location.json's `landmarks`: one record per landmark used (or seen, on failure)."""
    return [
        {
            "id": sightings.ids[n],
            "bearing_deg": _num(sightings.bearing_deg[n]),
            "residual_deg": residuals[n],
            "inlier": bool(inlier[n]),
            "t_s": _num(sightings.t_s[n]),
            "confidence": _num(sightings.confidence[n]),
        }
        for n in range(len(sightings))
    ]


def failure(method: str, reason: str, sightings: Sightings | None = None) -> dict:
    """A failed localization: success False with a reason; the landmarks that were seen."""
    log.info("locate=%s failed: %s", method, reason)
    landmarks = []
    if sightings is not None:
        n = len(sightings)
        landmarks = _landmark_records(sightings, [None] * n, np.zeros(n, bool))
    return {
        "success": False,
        "reason": reason,
        "xy_m": None,
        "uncertainty_m": None,
        "covariance_m2": None,
        "crb_m": None,
        "compass_bias_deg": None,
        "compass_errors_deg": None,
        "landmarks": landmarks,
        "intersections": [],
        "method": method,
    }


def too_few_landmarks(method: str, sightings: Sightings, needed: int = 2) -> dict | None:
    """The failure for fewer than `needed` usable landmarks, or None when there are enough."""
    if len(sightings) >= needed:
        return None
    if not len(sightings):
        return failure(method, "no landmark was recognised in the video", sightings)
    return failure(
        method, f"fewer than {needed} usable landmarks (got {len(sightings)})", sightings
    )


def location_result(
    method: str,
    sightings: Sightings,
    xy,
    covariance,
    residual_deg,
    inlier,
    crb_m: float | None,
    intersections: list[dict],
    compass_bias_deg: float | None = None,
    compass_errors_deg: np.ndarray | None = None,
) -> dict:
    """A successful localization as location.json's dict (finite, rounded numbers)."""
    xy = np.asarray(xy, float)
    if xy.shape != (2,) or not np.isfinite(xy).all():
        raise ValueError(f"the estimated position must be a finite (x, y), got {xy!r}")
    cov = None if covariance is None else np.asarray(covariance, float)
    if cov is not None and (cov.shape != (2, 2) or not np.isfinite(cov).all()):
        cov = None
    uncertainty = None if cov is None else math.sqrt(max(float(np.trace(cov)), 0.0))
    errors = None
    if compass_errors_deg is not None:
        errors = {
            landmark: _num(e) for landmark, e in zip(sightings.ids, compass_errors_deg, strict=True)
        }
    landmarks = _landmark_records(sightings, [_num(r) for r in residual_deg], inlier)
    return {
        "success": True,
        "reason": None,
        "xy_m": [_num(xy[0]), _num(xy[1])],
        "uncertainty_m": _num(uncertainty),
        "covariance_m2": None if cov is None else [[_num(v, 6) for v in row] for row in cov],
        "crb_m": _num(crb_m),
        "compass_bias_deg": _num(compass_bias_deg),
        "compass_errors_deg": errors,
        "landmarks": landmarks,
        "intersections": intersections,
        "method": method,
    }


def intersection_records(ids: list[str], pairs, xy, valid, weights) -> list[dict]:
    """The valid pairwise intersections as JSON records."""
    i, j = pairs
    return [
        {
            "pair": [ids[i[m]], ids[j[m]]],
            "xy_m": [_num(xy[m, 0]), _num(xy[m, 1])],
            "weight": _num(weights[m], 6),
        }
        for m in np.flatnonzero(valid)
        if np.isfinite(xy[m]).all()
    ]


def crb_or_none(xy, sightings: Sightings, sigma_deg: float, bias_prior_deg: float) -> float | None:
    """The position CRB radius (m) for these landmarks, None when undetermined."""
    if len(sightings) == 0:
        return None
    value = crb_radius_m(xy, sightings.xy, sigma_deg, bias_prior_deg)
    return value if math.isfinite(value) else None


def spread_covariance(points, weights, centre) -> np.ndarray | None:
    """Weighted covariance (2, 2) of points about centre; None without positive weight."""
    points = np.asarray(points, float).reshape(-1, 2)
    weights = np.asarray(weights, float)
    if not len(points) or weights.sum() <= 0:
        return None
    d = points - np.asarray(centre, float)
    return np.einsum("m,mi,mj->ij", weights, d, d) / weights.sum()


def _num(value, decimals: int = DECIMALS):
    """A rounded finite float, or None for None (non-finite values are a bug upstream)."""
    if value is None:
        return None
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"non-finite number in a location result: {value}")
    rounded = round(value, decimals)
    return 0.0 if rounded == 0 else rounded


# -- the compass-error problem of eq. 28 (shared by locate=ga and locate=de) --------------------


class CompassErrorProblem:
    """J(E) of eq. 28 for one query's sightings, and the location result of a chosen E.

    Pair weights follow eq. 27 (equal weights when no pair is co-visible); a pair without an
    intersection costs as much as a disagreement across the whole site; an estimate off the
    floor costs (1 m + its distance to the floor)^2 per pair, so every optimiser sees the same
    constrained objective.
    """

    def __init__(self, site, build, sightings: Sightings, alpha_m2_per_deg2: float):
        if alpha_m2_per_deg2 < 0:
            raise ValueError(f"alpha must not be negative, got {alpha_m2_per_deg2}")
        self.site = site
        self.sightings = sightings
        self.alpha = float(alpha_m2_per_deg2)
        self.pairs = pair_indices(len(sightings))
        covisible = np.asarray(build.covisible, bool)[np.ix_(sightings.index, sightings.index)]
        self.weights = pair_weights(sightings.xy, covisible, self.pairs)
        if not (self.weights > 0).any():
            log.info("no two of %s are co-visible; weighting all pairs equally", sightings.ids)
            self.weights = np.ones_like(self.weights)
        self.invalid_pair_cost_m2 = site_extent_m(site) ** 2
        self.outside_cost = outside_penalty(site, cost_per_m2=max(1.0, len(self.weights)))

    def cost(self, errors_deg) -> np.ndarray:
        """J (P,) for error vectors (P, N) (or one vector (N,) -> (1,))."""
        cost, _ = compass_error_objective(
            errors_deg,
            self.sightings.xy,
            self.sightings.bearing_deg,
            self.weights,
            self.alpha,
            self.invalid_pair_cost_m2,
            self.outside_cost,
        )
        return cost

    def result(self, method: str, errors_deg, sigma_deg: float, bias_prior_deg: float) -> dict:
        """location.json for the optimised errors E: x_hat (eq. 26) kept on the floor.

        Covariance: the eq. 27-weighted spread of the raw (uncorrected) intersections about the
        estimate, which reflects how much the compass actually disagreed, plus the CRB as a
        floor (with two landmarks the spread of one intersection is zero).
        """
        s = self.sightings
        errors = np.asarray(errors_deg, float).reshape(len(s))
        xy, valid = pairwise_intersections(s.xy, s.bearing_deg - errors, self.pairs)
        centre, weights = weighted_centre(xy, valid, self.weights)
        if not np.isfinite(centre).all():
            return failure(method, "no two bearing lines intersect", s)
        estimate, moved = snap_to_accessible(self.site, centre)
        if moved:
            log.info("locate=%s: estimate moved onto the accessible floor", method)
        raw_xy, raw_valid = pairwise_intersections(s.xy, s.bearing_deg, self.pairs)
        _, raw_weights = weighted_centre(raw_xy, raw_valid, self.weights)
        covariance = spread_covariance(raw_xy[raw_valid], raw_weights[raw_valid], estimate)
        crb_cov = crb_position_covariance(estimate, s.xy, sigma_deg, bias_prior_deg)
        if crb_cov is not None:
            covariance = crb_cov if covariance is None else covariance + crb_cov
        residual = wrap_deg(s.bearing_deg - errors - bearings_deg(estimate, s.xy))
        return location_result(
            method,
            s,
            estimate,
            covariance,
            residual,
            np.ones(len(s), bool),
            crb_or_none(estimate, s, sigma_deg, bias_prior_deg),
            intersection_records(s.ids, self.pairs, xy, valid, weights),
            compass_bias_deg=float(np.mean(errors)),
            compass_errors_deg=errors,
        )
