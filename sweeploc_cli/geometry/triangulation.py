"""Bearing geometry shared by the locate stages (paper section 6): pure numpy, no I/O.

Conventions: map +x east, +y north; bearings in degrees clockwise from north, so the bearing
from p to z is atan2(z_x - p_x, z_y - p_y). An observed bearing theta is the compass reading
while facing a landmark; the paper's compass error is eps = theta - true bearing (eq. 24).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

# Two bearing lines closer than this to parallel do not define a usable intersection.
MIN_CROSSING_ANGLE_DEG = 2.0


def wrap_deg(angle_deg: ArrayLike) -> np.ndarray:
    """Angles wrapped to [-180, 180)."""
    return (np.asarray(angle_deg, float) + 180.0) % 360.0 - 180.0


def bearings_deg(xy: ArrayLike, landmark_xy: ArrayLike) -> np.ndarray:
    """Bearings (deg clockwise from north) from points xy (..., 2) to landmarks (N, 2): (..., N)."""
    xy = np.asarray(xy, float)[..., None, :]
    d = np.asarray(landmark_xy, float) - xy
    return np.degrees(np.arctan2(d[..., 0], d[..., 1]))


def bearing_gradient_rad(xy: ArrayLike, landmark_xy: ArrayLike) -> np.ndarray:
    """(N, 2): d(bearing_n)/d(x, y) at xy in radians per metre.

    d/dx = -(z_y - y) / d^2 and d/dy = (z_x - x) / d^2.
    """
    d = np.asarray(landmark_xy, float) - np.asarray(xy, float)
    dist2 = np.maximum(np.einsum("nd,nd->n", d, d), 1e-12)
    return np.stack([-d[:, 1] / dist2, d[:, 0] / dist2], axis=1)


def pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) with i < j for every unordered pair of n items, in row-major order."""
    return np.triu_indices(n, k=1)


def line_coefficients(
    landmark_xy: ArrayLike, bearing_deg: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, B, C of the line A x + B y + C = 0 through each landmark along its bearing (eq. 21-22).

    [-B, A] = R(theta) n with n = (0, 1) north gives A = cos(theta), B = -sin(theta): the line's
    direction (-B, A) = (sin, cos) is the bearing itself. bearing_deg may carry leading
    (population) axes: (..., N) -> each output (..., N).
    """
    z = np.asarray(landmark_xy, float)
    theta = np.radians(np.asarray(bearing_deg, float))
    a, b = np.cos(theta), -np.sin(theta)
    c = -(a * z[:, 0] + b * z[:, 1])
    return a, b, c


def pairwise_intersections(
    landmark_xy: ArrayLike,
    bearing_deg: ArrayLike,
    pairs: tuple[np.ndarray, np.ndarray] | None = None,
    min_crossing_deg: float = MIN_CROSSING_ANGLE_DEG,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 23 for every pair: (xy (..., M, 2), valid (..., M)).

    The denominator A_i B_j - B_i A_j equals sin(theta_i - theta_j); pairs whose lines cross at
    less than min_crossing_deg are marked invalid (their xy is set to 0 so sums stay finite).
    """
    landmark_xy = np.asarray(landmark_xy, float)
    a, b, c = line_coefficients(landmark_xy, bearing_deg)
    i, j = pair_indices(landmark_xy.shape[0]) if pairs is None else pairs
    ai, bi, ci, aj, bj, cj = a[..., i], b[..., i], c[..., i], a[..., j], b[..., j], c[..., j]
    den = ai * bj - bi * aj
    valid = np.abs(den) >= np.sin(np.radians(min_crossing_deg))
    safe = np.where(valid, den, 1.0)
    x = (bi * cj - ci * bj) / safe
    y = (ci * aj - ai * cj) / safe
    xy = np.stack([x, y], axis=-1)
    valid &= np.isfinite(xy).all(axis=-1)
    xy = np.where(valid[..., None], xy, 0.0)
    return xy, valid


def pair_weights(
    landmark_xy: ArrayLike, covisible: ArrayLike, pairs: tuple[np.ndarray, np.ndarray] | None = None
) -> np.ndarray:
    """Eq. 27: 1 / |z_i - z_j|^2 for co-visible pairs, else 0. covisible: (N, N) bool."""
    landmark_xy = np.asarray(landmark_xy, float)
    i, j = pair_indices(landmark_xy.shape[0]) if pairs is None else pairs
    dist2 = np.sum((landmark_xy[i] - landmark_xy[j]) ** 2, axis=1)
    seen_together = np.asarray(covisible, bool)[i, j]
    return np.where(seen_together & (dist2 > 1e-12), 1.0 / np.maximum(dist2, 1e-12), 0.0)


def weighted_centre(
    xy: np.ndarray, valid: np.ndarray, weights: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 26 over the valid pairs: (x_hat (..., 2), effective weights (..., M)).

    Where no valid pair has a positive weight (no co-visible pair), every valid pair counts
    equally; where no pair is valid at all, x_hat is NaN.
    """
    w = np.where(valid, weights, 0.0)
    total = w.sum(axis=-1, keepdims=True)
    equal = valid.astype(float)
    w = np.where(total > 0, w, equal)
    total = w.sum(axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        centre = np.einsum("...m,...md->...d", w, xy) / total
    return centre, w


def compass_error_objective(
    errors_deg: ArrayLike,
    landmark_xy: ArrayLike,
    bearing_deg: ArrayLike,
    weights: ArrayLike,
    alpha: float,
    invalid_pair_cost_m2: float,
    outside_cost: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """J(E) of eq. 28 for a population of error vectors: (J (P,), x_hat (P, 2)).

    errors_deg: (P, N) candidate compass errors E; the corrected bearings are theta - E
    (eq. 24). J = sum over pairs |x_ij - x_hat|^2 + alpha sum eps^2, where a pair that has no
    intersection (near-parallel lines) costs invalid_pair_cost_m2 instead, so the optimiser
    cannot lower J by making lines parallel. outside_cost(x_hat (P, 2)) -> (P,) m^2 adds a
    penalty for estimates off the accessible floor.
    """
    errors = np.atleast_2d(np.asarray(errors_deg, float))
    xy, valid = pairwise_intersections(landmark_xy, np.asarray(bearing_deg, float) - errors)
    centre, _ = weighted_centre(xy, valid, weights)
    no_centre = ~np.isfinite(centre).all(axis=1)
    centre_safe = np.where(no_centre[:, None], 0.0, centre)
    spread = np.sum(valid * np.sum((xy - centre_safe[:, None, :]) ** 2, axis=-1), axis=1)
    cost = spread + invalid_pair_cost_m2 * np.sum(~valid, axis=1)
    cost = cost + alpha * np.sum(errors**2, axis=1)
    if outside_cost is not None:
        cost = cost + np.where(no_centre, 0.0, outside_cost(centre_safe))
    return cost, centre


def merge_repeated(
    ids: Sequence[str], bearing_deg: ArrayLike, weights: ArrayLike
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Merge repeated sightings of one landmark: (unique ids, group of each input, bearings).

    Unique ids keep first-seen order; a landmark's bearing is the circular mean of its
    sightings weighted by `weights` (equal weights where they are all zero).
    """
    bearing = np.asarray(bearing_deg, float)
    weights = np.asarray(weights, float)
    if bearing.shape != (len(ids),) or weights.shape != (len(ids),):
        raise ValueError("ids, bearing_deg and weights must have the same length")
    unique: list[str] = []
    position: dict[str, int] = {}
    for landmark in ids:
        if landmark not in position:
            position[landmark] = len(unique)
            unique.append(landmark)
    group = np.array([position[landmark] for landmark in ids], dtype=int)
    u = len(unique)
    group_total = np.bincount(group, weights, minlength=u)
    w = np.where(group_total[group] > 0, weights, 1.0)
    rad = np.radians(bearing)
    s = np.bincount(group, w * np.sin(rad), minlength=u)
    c = np.bincount(group, w * np.cos(rad), minlength=u)
    return unique, group, np.mod(np.degrees(np.arctan2(s, c)), 360.0)


def crb_position_covariance(
    xy: ArrayLike, landmark_xy: ArrayLike, sigma_deg: float, bias_prior_deg: float | None = None
) -> np.ndarray | None:
    """Cramer-Rao bound (2, 2, m^2) of the position from bearings to landmark_xy seen from xy.

    Each bearing has i.i.d. Gaussian noise sigma_deg; with bias_prior_deg, all bearings also
    share one unknown bias with a zero-mean Gaussian prior of that std, estimated jointly
    (Fisher information over x, y, bias). None when the information is singular.
    """
    if sigma_deg <= 0:
        raise ValueError(f"sigma_deg must be positive, got {sigma_deg}")
    gradient = bearing_gradient_rad(xy, landmark_xy)
    if bias_prior_deg is not None:
        if bias_prior_deg <= 0:
            raise ValueError(f"bias_prior_deg must be positive, got {bias_prior_deg}")
        gradient = np.hstack([gradient, np.ones((len(gradient), 1))])
    fisher = gradient.T @ gradient / np.radians(sigma_deg) ** 2
    if bias_prior_deg is not None:
        fisher[2, 2] += 1.0 / np.radians(bias_prior_deg) ** 2
    if np.linalg.cond(fisher) > 1e12:
        return None
    return np.linalg.inv(fisher)[:2, :2]


def crb_radius_m(
    xy: ArrayLike, landmark_xy: ArrayLike, sigma_deg: float, bias_prior_deg: float | None = None
) -> float:
    """sqrt(trace) of the position CRB in metres; inf when the position is not determined."""
    cov = crb_position_covariance(xy, landmark_xy, sigma_deg, bias_prior_deg)
    return float("inf") if cov is None else float(np.sqrt(max(np.trace(cov), 0.0)))
