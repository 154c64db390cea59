"""locate=least-squares: position and one compass bias by robust nonlinear least squares.

Model: observed bearing = true bearing from (x, y) + a common compass bias b + noise. The
residuals are wrapped to [-180, 180) degrees; scipy's `least_squares` with a soft-L1 loss
down-weights a mis-identified landmark. The bias gets a Gaussian prior (`bias_prior_deg`),
so two landmarks still give an answer. It starts from the mean of the pairwise
intersections, and the estimate is kept on the floor.

This file is the whole plugin: a `Locator` subclass (the base class reads the filter's
observations and refuses fewer than two landmarks), its settings declared once, and the
hook that registers it.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from sweeploc_cli.core import Setting, hookimpl
from sweeploc_cli.geometry.triangulation import (
    bearings_deg,
    crb_position_covariance,
    pairwise_intersections,
    wrap_deg,
)
from sweeploc_cli.stagekit.floor import snap_to_accessible
from sweeploc_cli.stagekit.location_record import crb_or_none, failure, location_result
from sweeploc_cli.stagekit.locator import Locator


class LeastSquaresLocator(Locator):
    name = "least-squares"
    version = 1
    description = "position + compass bias by soft-L1 least squares (example plugin)"
    # Above the built-in default (locate=robust, 10): installing this package makes it the
    # default locate stage. Declare 0 to only offer it (`--stage locate=least-squares`).
    preference = 50
    settings = (
        Setting("sigma_deg", 4.0, "bearing noise std: the scale of the soft-L1 loss", range=">0"),
        Setting("bias_prior_deg", 10.0, "std of the compass bias prior", range=">0"),
    )

    def solve(self, site, build, sightings, prior):
        sigma = float(self.conf["sigma_deg"])
        bias_prior = float(self.conf["bias_prior_deg"])
        xy, valid = pairwise_intersections(sightings.xy, sightings.bearing_deg)
        if not valid.any():
            return failure(self.name, "no two bearing lines intersect", sightings)

        def residuals(params: np.ndarray) -> np.ndarray:
            predicted = bearings_deg(params[:2], sightings.xy) + params[2]
            misfit = wrap_deg(sightings.bearing_deg - predicted) / sigma
            return np.append(misfit, params[2] / bias_prior)

        start = np.append(xy[valid].mean(axis=0), 0.0)
        fit = least_squares(residuals, start, loss="soft_l1", f_scale=1.0)
        if not np.isfinite(fit.x).all():
            return failure(self.name, "the least-squares fit did not converge", sightings)
        estimate, _ = snap_to_accessible(site, fit.x[:2])
        bias = float(fit.x[2])
        residual = wrap_deg(sightings.bearing_deg - bias - bearings_deg(estimate, sightings.xy))
        return location_result(
            self.name,
            sightings,
            estimate,
            crb_position_covariance(estimate, sightings.xy, sigma, bias_prior),
            residual,
            np.abs(residual) <= 3 * sigma,
            crb_or_none(estimate, sightings, sigma, bias_prior),
            [],
            compass_bias_deg=bias,
        )


@hookimpl
def sweeploc_register_stages(register):
    register(LeastSquaresLocator)
