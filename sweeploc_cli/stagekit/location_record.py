"""location.json's dict as every locate stage writes it: rounded, finite, one shape.

Successful (`location_result`) or failed (`failure`, with a reason and the landmarks seen).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from sweeploc_cli.geometry.regions import region_d2
from sweeploc_cli.geometry.triangulation import crb_radius_m
from sweeploc_cli.stagekit.sightings import Sightings

log = logging.getLogger(__name__)

DECIMALS = 4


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
        "regions": None,
        "crb_m": None,
        "compass_bias_deg": None,
        "compass_errors_deg": None,
        "compass_model": None,
        "landmarks": landmarks,
        "intersections": [],
        "method": method,
    }


def too_few_landmarks(
    method: str, sightings: Sightings, needed: int = 2, source: str = "the video"
) -> dict | None:
    """The failure for fewer than `needed` usable landmarks, or None when there are enough.

    source: where the landmarks were looked for ("the video", or the observations given to
    `triangulate`), for the reason.
    """
    if len(sightings) >= needed:
        return None
    if not len(sightings):
        return failure(method, f"no landmark was recognised in {source}", sightings)
    return failure(
        method, f"fewer than {needed} usable landmarks (got {len(sightings)})", sightings
    )


REGION_LEVELS = (0.68, 0.95)  # the stated coverages a locator's `regions` give


def regions(dof: float | None) -> dict:
    """location.json's `regions`: per stated coverage, the d2 bound of its ellipse of
    `covariance_m2` (the truth x lies in it when (x - xy)^T C^-1 (x - xy) <= d2)."""
    return {
        "dof": None if dof is None else _num(dof),
        **{f"{100 * p:g}": {"d2": _num(region_d2(p, dof))} for p in REGION_LEVELS},
    }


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
    region_dof: float | None = None,
    compass_model: dict | None = None,
) -> dict:
    """A successful localization as location.json's dict (finite, rounded numbers);
    region_dof: the degrees of freedom of its error model's regions (None: Gaussian)."""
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
        "regions": None if cov is None else regions(region_dof),
        "crb_m": _num(crb_m),
        "compass_bias_deg": _num(compass_bias_deg),
        "compass_errors_deg": errors,
        "compass_model": None
        if compass_model is None
        else {k: None if v is None else _num(v) for k, v in compass_model.items()},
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


# A fix whose 95% region reaches farther than this from the estimate is not a confident one:
# on the tuning sets every error above 5 m had a 95% region reaching past 13 m.
LOW_CONFIDENCE_REACH_M = 5.0


def with_confidence(location: dict) -> dict:
    """location.json's dict with `low_confidence` and its reason: a fix that rests on two
    landmarks only (nothing cross-checks them), on three when it also fitted a compass bias
    (three bearings fix x, y and the bias exactly), that states no uncertainty, or whose 95%
    region reaches farther than LOW_CONFIDENCE_REACH_M; else the locator's own reason, if it
    gave one in `low_confidence_reason` (None for a failed localization)."""
    reason = None
    if location.get("success"):
        inliers = sum(1 for lm in location.get("landmarks", []) if lm.get("inlier", True))
        cov, bounds = location.get("covariance_m2"), location.get("regions") or {}
        reach = None
        if cov is not None:
            d2 = (bounds.get("95") or {}).get("d2") or region_d2(0.95)
            reach = math.sqrt(max(float(np.linalg.eigvalsh(np.asarray(cov, float)).max()), 0) * d2)
        if inliers <= 2:
            reason = "it rests on two landmarks only: nothing cross-checks them"
        elif inliers == 3 and location.get("compass_bias_deg") is not None:
            # On the tuning and test sets of issue 17 such fixes had median errors of 8-20 m.
            reason = (
                "it rests on three landmarks, whose bearings a position and a compass bias "
                "always fit: nothing cross-checks them"
            )
        elif reach is None:
            reason = "it states no uncertainty"
        elif reach > LOW_CONFIDENCE_REACH_M:
            reason = f"its 95% region reaches {reach:.1f} m from the estimate"
        else:
            reason = location.get("low_confidence_reason")
    low = None if not location.get("success") else reason is not None
    return {**location, "low_confidence": low, "low_confidence_reason": reason}
