"""locate=mean: the plain mean of the pairwise bearing-line intersections (the paper's "w/o Opt").

No compass-error model: every valid intersection of eq. 23 with the raw bearings counts the
same. The estimate is moved onto the accessible floor if it falls off it.
"""

from __future__ import annotations

import logging

import numpy as np

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.core.settings import Setting
from sweeploc_cli.geometry.triangulation import (
    bearings_deg,
    crb_position_covariance,
    pair_indices,
    pairwise_intersections,
    wrap_deg,
)
from sweeploc_cli.stagekit.floor import snap_to_accessible
from sweeploc_cli.stagekit.location_record import (
    crb_or_none,
    failure,
    intersection_records,
    location_result,
    spread_covariance,
)
from sweeploc_cli.stagekit.locator import Locator

log = logging.getLogger(__name__)


class MeanIntersectionLocator(Locator):
    name = "mean"
    version = 2  # 2: states its regions and low_confidence
    description = "unweighted mean of the pairwise bearing-line intersections (paper: w/o Opt)"
    settings = (
        Setting("sigma_deg", 4.0, "per-bearing noise, for the reported CRB", range=">0"),
        Setting("bias_prior_deg", 10.0, "compass bias std, for the reported CRB", range=">0"),
    )

    def solve(self, site, build, sightings, prior) -> dict:
        pairs = pair_indices(len(sightings))
        xy, valid = pairwise_intersections(sightings.xy, sightings.bearing_deg, pairs)
        if not valid.any():
            return failure(self.name, "no two bearing lines intersect", sightings)
        estimate, _ = snap_to_accessible(site, xy[valid].mean(axis=0))
        sigma, bias_prior = float(self.conf["sigma_deg"]), float(self.conf["bias_prior_deg"])
        covariance = spread_covariance(xy[valid], np.ones(int(valid.sum())), estimate)
        crb_cov = crb_position_covariance(estimate, sightings.xy, sigma, bias_prior)
        if crb_cov is not None:
            covariance = covariance + crb_cov
        residual = wrap_deg(sightings.bearing_deg - bearings_deg(estimate, sightings.xy))
        return location_result(
            self.name,
            sightings,
            estimate,
            covariance,
            residual,
            np.ones(len(sightings), bool),
            crb_or_none(estimate, sightings, sigma, bias_prior),
            intersection_records(sightings.ids, pairs, xy, valid, valid.astype(float)),
        )


@hookimpl
def sweeploc_register_stages(register):
    register(MeanIntersectionLocator)
