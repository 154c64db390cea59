"""Uncertainty regions of a 2-D position: the ellipses of a covariance that hold the truth
with a stated probability, for Gaussian errors or heavier-tailed (Student t) ones."""

from __future__ import annotations

import math


def region_d2(p: float, dof: float | None = None) -> float:
    """The squared Mahalanobis radius d2 of the ellipse of covariance C that holds the truth
    with probability p: x is inside when (x - xy)^T C^-1 (x - xy) <= d2.

    Gaussian errors (dof None): the chi-square quantile -2 ln(1 - p) (2.28 for 68%, 5.99 for
    95%). Errors that are Student t in 2-D with `dof` degrees of freedom, d2 / 2 ~ F(2, dof):
    dof ((1 - p)^(-2 / dof) - 1), which grows to the Gaussian's as dof grows.
    """
    if not 0.0 < p < 1.0:
        raise ValueError(f"a coverage is between 0 and 1, not {p!r}")
    if dof is None:
        return -2.0 * math.log(1.0 - p)
    if not dof > 0:
        raise ValueError(f"degrees of freedom must be positive, not {dof!r}")
    return dof * ((1.0 - p) ** (-2.0 / dof) - 1.0)
