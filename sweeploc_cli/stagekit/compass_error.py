"""The compass-error problem of eq. 28, shared by locate=ga and locate=de."""

from __future__ import annotations

import logging

import numpy as np

from sweeploc_cli.geometry.triangulation import (
    bearings_deg,
    compass_error_objective,
    crb_position_covariance,
    pair_indices,
    pair_weights,
    pairwise_intersections,
    weighted_centre,
    wrap_deg,
)
from sweeploc_cli.stagekit.floor import outside_penalty, site_extent_m, snap_to_accessible
from sweeploc_cli.stagekit.location_record import (
    crb_or_none,
    failure,
    intersection_records,
    location_result,
    spread_covariance,
)
from sweeploc_cli.stagekit.sightings import Sightings

log = logging.getLogger(__name__)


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
