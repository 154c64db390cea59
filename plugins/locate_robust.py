"""locate=robust: position and the compass's error, robust to mis-identified landmarks.

Model: observed bearing = true bearing(x, y) + compass error + noise (sigma), and some
observations are wrong (a mis-identified landmark). The compass error is a bias b ~ N(0,
bias_prior), plus a small drift and heading-dependent part (stagekit/compass_terms.py). A
phone compass indoors is off by a roughly constant bias during a 6-8 s sweep, so one bias
explains the bearings far better than the paper's free per-landmark errors, which can make
any position consistent.

1. Hypotheses on the site build's accessible grid: for each cell, the residuals r_n to every
   landmark and candidate biases b in {r_n} + {0}; score each (cell, b) by the truncated
   quadratic MSAC cost sum_n min(wrap(r_n - b)^2 - 2 sigma^2 ln v_n, T^2) / sigma^2
   + b^2 / sigma_b^2, where v_n is the build's likelihood that a detector in the cell reports
   landmark n (view angle, range, the share of the board in sight): a board seen edge-on or
   half hidden costs a little, one the cell cannot see at all is an outlier. Then the
   inliers' closed-form MAP bias and a rescore. All cells at once in numpy.
2. Refine (x, y) and the compass terms from the best cell with a Cauchy-loss least squares on
   the inliers plus the priors' residuals; re-check the inliers at the refined point.
3. Stay on the accessible floor: a refined point less than a grid step off it is moved onto
   it; farther off, or within NEAR_BOARD_M of one of its landmarks (where that landmark's
   bearing is singular: any residual is free), the previous estimate (at first the best
   cell) is kept.
4. Covariance s^2 (J^T J)^-1 at the solution, s the calibrated `uncertainty_sigma_deg`, cut
   to the floor (the Gaussian's part in walls and solids dropped); its 68% and 95% regions
   are those of a 2-D Student t with `region_prior_dof` + n - 2 degrees of freedom (n inliers
   and the bias prior, less x, y and b): a fix on few landmarks has heavier tails, since
   little checks its landmarks. CRB of the inliers at the estimate.
5. An inlier the filter is unsure of, whose removal moves the estimate out of that 95%
   region, makes the fix low-confidence (`fragile_label`).
6. A fix is refused when the filter's confidences in its inliers make it unlikely that at
   least two of them are named right (`min_two_right_probability`): two right labels are the
   least that fixes a position, and a sweep with no board in range can still give several
   detections (ceiling lights, far shop fronts) that identify names with a flat distribution
   and that happen to fit one compass bias.

location.json: compass_bias_deg is b, compass_model every term; compass_errors_deg is each
landmark's total error (observed minus predicted bearing: the compass error plus its
residual), which shows how far off an outlier was.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.core.settings import Setting
from sweeploc_cli.geometry.robust_least_squares import cauchy_least_squares
from sweeploc_cli.geometry.triangulation import (
    bearing_gradient_rad,
    bearings_deg,
    pair_indices,
    pair_weights,
    pairwise_intersections,
    weighted_centre,
    wrap_deg,
)
from sweeploc_cli.models.site_build import neighbourhood_max
from sweeploc_cli.stagekit.compass_terms import CompassModel, CompassPriors, reference_time
from sweeploc_cli.stagekit.floor import floor_cut_covariance, snap_to_accessible
from sweeploc_cli.stagekit.location_record import (
    crb_or_none,
    failure,
    intersection_records,
    location_result,
)
from sweeploc_cli.stagekit.locator import Locator
from sweeploc_cli.stagekit.sightings import Sightings

log = logging.getLogger(__name__)

UNSURE_CONFIDENCE = 0.5  # a label the filter gives less than this is checked for influence
REFINE_ROUNDS = 3  # refine, re-check inliers, refine again while the inlier set changes
# Nobody reads a board's bearing from under it: a refinement that ends this close to one of its
# landmarks has found the bearing's singularity there (any residual is free), not the user.
NEAR_BOARD_M = 1.0
BOUND_CHUNK = 2048  # cells scored at a time once the branch and bound passes the first set


@dataclass(frozen=True)
class RobustParams:
    sigma_deg: float
    bias_prior_deg: float
    threshold_deg: float
    min_inliers: int
    dilation_cells: int
    uncertainty_sigma_deg: float = 1.6
    region_prior_dof: float = 2.0
    drift_prior_deg_per_s: float = 0.5  # 0: no drift term
    heading_error_prior_deg: float = 2.0  # 0: no heading sinusoid
    min_two_right_probability: float = 0.5  # 0: never refuse for unsure labels
    time_offset_prior_s: float = 0.1  # 0: no video-compass clock offset term

    @classmethod
    def from_conf(cls, conf: dict) -> RobustParams:
        params = cls(
            float(conf["sigma_deg"]),
            float(conf["bias_prior_deg"]),
            float(conf["inlier_threshold_deg"]),
            int(conf["min_inliers"]),
            int(conf["visibility_dilation_cells"]),
            float(conf["uncertainty_sigma_deg"]),
            float(conf["region_prior_dof"]),
            float(conf["drift_prior_deg_per_s"]),
            float(conf["heading_error_prior_deg"]),
            float(conf["min_two_right_probability"]),
            float(conf["time_offset_prior_s"]),
        )
        if params.sigma_deg <= 0 or params.bias_prior_deg <= 0 or params.threshold_deg <= 0:
            raise ValueError("sigma_deg, bias_prior_deg and inlier_threshold_deg must be > 0")
        if params.min_inliers < 2:
            raise ValueError(f"min_inliers must be at least 2, got {params.min_inliers}")
        if params.dilation_cells < 0:
            raise ValueError("visibility_dilation_cells must not be negative")
        if not params.uncertainty_sigma_deg > 0 or not params.region_prior_dof > 0:
            raise ValueError("uncertainty_sigma_deg and region_prior_dof must be > 0")
        priors = (
            params.drift_prior_deg_per_s,
            params.heading_error_prior_deg,
            params.time_offset_prior_s,
        )
        if not min(priors) >= 0:
            raise ValueError(
                "drift_prior_deg_per_s, heading_error_prior_deg and time_offset_prior_s must "
                "be >= 0"
            )
        if not 0 <= params.min_two_right_probability < 1:
            raise ValueError("min_two_right_probability must be in [0, 1)")
        return params

    @property
    def compass_priors(self) -> CompassPriors:
        return CompassPriors(
            self.bias_prior_deg,
            self.drift_prior_deg_per_s,
            self.heading_error_prior_deg,
            self.time_offset_prior_s,
        )

    @property
    def shrink(self) -> float:
        """sigma^2 / sigma_b^2: how many observations' worth of pull the zero-bias prior has."""
        return (self.sigma_deg / self.bias_prior_deg) ** 2


@dataclass
class Hypothesis:
    cell: int
    xy: np.ndarray
    bias_deg: float
    inlier: np.ndarray  # (N,) bool
    cost: float


def visibility_penalty(likelihood_255: np.ndarray, p: RobustParams) -> np.ndarray:
    """(C, N) float32 -2 sigma^2 ln v in deg^2 for likelihoods v stored in 1/255 (uint8): the
    MSAC cost a landmark adds before the cap T^2; infinite where v = 0 (always an outlier).
    A 256-entry table, looked up: cheaper than a logarithm per cell and landmark."""
    with np.errstate(divide="ignore"):
        table = (-2 * p.sigma_deg**2 * np.log(np.arange(256) / 255)).astype(np.float32)
    return table[likelihood_255]


def grid_hypothesis(
    grid_xy: np.ndarray, penalty: np.ndarray, sightings: Sightings, p: RobustParams
) -> Hypothesis:
    """The best (cell, bias) under the MSAC cost, with the inliers' MAP bias (step 1).

    grid_xy (C, 2); penalty (C, N): `visibility_penalty` of observation n's landmark from
    cell c. Whatever the bias, a cell costs at least sum_n min(penalty, T^2) / sigma^2.
    """
    t2 = p.threshold_deg**2
    floor = np.minimum(penalty, t2).sum(axis=1) / p.sigma_deg**2
    cell, b, cost = best_cells(
        floor,
        lambda cells: _score_cells(grid_xy[cells], penalty[cells], sightings, p),
        t2 / p.sigma_deg**2,
    )
    residual = wrap_deg(sightings.bearing_deg - bearings_deg(grid_xy[cell], sightings.xy) - b)
    inlier = residual**2 + penalty[cell] <= t2
    return Hypothesis(cell, np.array(grid_xy[cell], float), b, inlier, cost)


def best_cells(floor, score, outlier_cost) -> tuple[int, float, float]:
    """(cell, bias, cost) of the lowest cost `score(cells) -> (bias, cost)` finds, by branch and
    bound on each cell's lower bound `floor` (C,).

    The cells within half an outlier's cost of the smallest bound are scored first, the rest
    by their bound a BOUND_CHUNK at a time and only while their bound could beat the best
    score found: usually few, since most cells see only some of the observed boards.
    """
    near = floor <= floor.min() + 0.5 * outlier_cost
    first = np.flatnonzero(near)
    bias, cost = score(first)
    scored, biases, costs = [first], [bias], [cost]
    best_cost = float(cost.min())
    rest = np.flatnonzero(~near & (floor < best_cost))
    rest = rest[np.argsort(floor[rest], kind="stable")]
    # A chunk at a time: each chunk's best tightens the cut-off.
    for start in range(0, len(rest), BOUND_CHUNK):
        cells = rest[start : start + BOUND_CHUNK]
        cells = cells[floor[cells] < best_cost]
        if not len(cells):
            break
        bias, cost = score(cells)
        scored.append(cells), biases.append(bias), costs.append(cost)
        best_cost = min(best_cost, float(cost.min()))
    cells, bias, cost = np.concatenate(scored), np.concatenate(biases), np.concatenate(costs)
    best = int(np.argmin(cost))
    return int(cells[best]), float(bias[best]), float(cost[best])


def _score_cells(grid_xy, penalty, sightings: Sightings, p: RobustParams):
    """(bias (M,), cost (M,)): each cell's best candidate bias, then its inliers' MAP bias.

    Float32 is ample for ranking hypotheses (the refinement works in float64) and is faster.
    """
    grid = np.asarray(grid_xy, np.float32)
    predicted = bearings_deg(grid, sightings.xy.astype(np.float32))
    residual = wrap_deg(sightings.bearing_deg.astype(np.float32) - predicted).astype(np.float32)
    t2 = np.float32(p.threshold_deg**2)
    candidates = np.concatenate([residual, np.zeros((len(grid), 1), np.float32)], axis=1)
    cost = _msac_cost(residual[:, None, :], candidates[:, :, None], penalty[:, None, :], p, t2)
    rows = np.arange(len(grid))
    best = np.argmin(cost, axis=1)
    bias, cost = candidates[rows, best], cost[rows, best]
    # The inliers' closed-form MAP bias: their mean residual shrunk towards 0 by the prior.
    offset = wrap_deg(residual - bias[:, None])
    inlier = offset**2 + penalty <= t2
    refined = np.sum(inlier * (bias[:, None] + offset), axis=1) / (inlier.sum(axis=1) + p.shrink)
    refined = wrap_deg(refined).astype(np.float32)
    refined_cost = _msac_cost(residual, refined[:, None], penalty, p, t2)
    better = refined_cost < cost
    return np.where(better, refined, bias), np.where(better, refined_cost, cost)


def _msac_cost(residual, bias, penalty, p: RobustParams, t2) -> np.ndarray:
    """sum_n min(wrap(r_n - b)^2 + penalty_n, T^2) / sigma^2 + b^2 / sigma_b^2 (last axis =
    observations).

    residual and bias lie in [-180, 180), so |wrap(r - b)| = min(|r - b|, 360 - |r - b|);
    computed in place because for every cell and candidate this is the hot loop.
    """
    error = residual - bias
    np.abs(error, out=error)
    np.minimum(error, 360 - error, out=error)
    np.square(error, out=error)
    error += penalty  # a landmark the cell cannot see (infinite penalty) becomes an outlier
    np.minimum(error, t2, out=error)
    bias_term = np.square(np.asarray(bias)[..., 0] / np.float32(p.bias_prior_deg))
    return error.sum(axis=-1) / np.float32(p.sigma_deg**2) + bias_term


def dilated_likelihood(build, landmarks: np.ndarray, cells: int) -> np.ndarray:
    """(C, N) uint8 in 1/255: the largest detection likelihood of each of `landmarks` over
    the cell and every cell within `cells` steps of it.

    A cell centre can be up to half a step from the user; near a doorway or a corner that
    half step decides whether a board is in sight, so the veto uses the neighbourhood.
    """
    likelihood = build.likelihood_table()[:, np.asarray(landmarks, int)]
    if cells == 0 or not len(likelihood):
        return likelihood
    return neighbourhood_max(likelihood, build.grid_neighbours(cells))


def refine(
    start: Hypothesis, sightings: Sightings, p: RobustParams
) -> tuple[np.ndarray, CompassModel]:
    """Cauchy-loss least squares over (x, y) and the compass terms on the inliers (step 2)."""
    used = sightings.subset(start.inlier)
    z, theta = used.xy, used.bearing_deg
    t_ref = reference_time(sightings.t_s)
    priors = p.compass_priors
    design = priors.design(used.t_s - t_ref, theta, used.turn_rate_deg_per_s)
    scales = priors.scales(p.sigma_deg)

    def residuals(v):
        r = wrap_deg(theta - bearings_deg(v[:2], z) - design @ v[2:])
        return np.concatenate([r, scales * v[2:]])

    x0 = np.concatenate([start.xy, CompassModel.bias_only(start.bias_deg, t_ref, priors).terms])
    x = cauchy_least_squares(residuals, lambda v: jacobian(v[:2], z, p, design), x0, p.sigma_deg)
    return x[:2], CompassModel(x[2:], t_ref, priors)


def point_cost(xy, compass: CompassModel, build, penalty, sightings: Sightings, p) -> float:
    """The MSAC cost of one estimate, as the grid search scores a cell: sum_n min(r_n^2 +
    penalty_n, T^2) / sigma^2 over every sighting, plus the compass terms' priors."""
    residual = wrap_deg(
        sightings.bearing_deg - bearings_deg(xy, sightings.xy) - error_of(compass, sightings)
    )
    capped = (
        np.minimum(residual**2 + penalty[nearest_cell(build, xy)], p.threshold_deg**2).sum()
        / p.sigma_deg**2
    )
    return float(
        capped + np.sum((compass.priors.scales(p.sigma_deg) * compass.terms) ** 2) / p.sigma_deg**2
    )


def nearest_cell(build, xy) -> int:
    """The build's grid cell whose centre is nearest xy."""
    return int(np.argmin(np.sum((build.grid_xy - xy) ** 2, axis=1)))


def error_of(compass: CompassModel, sightings: Sightings) -> np.ndarray:
    """(N,) the fitted compass error (deg) in each of the sightings' bearings."""
    return compass.at(sightings.t_s, sightings.bearing_deg, sightings.turn_rate_deg_per_s)


def jacobian(xy, landmark_xy, p: RobustParams, design: np.ndarray) -> np.ndarray:
    """(N + k, 2 + k) Jacobian of the refinement residuals (deg) over (x m, y m) and the k
    compass terms; design: the N observations' `CompassPriors.design`."""
    scales = p.compass_priors.scales(p.sigma_deg)
    k, n = len(scales), len(landmark_xy)
    jac = np.zeros((n + k, 2 + k))
    jac[:n, :2] = -np.degrees(bearing_gradient_rad(xy, landmark_xy))
    jac[:n, 2:] = -design
    jac[n:, 2:] = np.diag(scales)
    return jac


def chance_two_right(confidences) -> float:
    """P(at least two of these labels are right), each right with its confidence, independently
    (the Poisson-binomial distribution: no library has it, and it is a running convolution)."""
    counts = np.array([1.0])  # counts[k]: P(k right so far)
    for c in np.clip(np.asarray(confidences, float), 0.0, 1.0):
        counts = np.convolve(counts, [1.0 - c, c])
    return float(counts[2:].sum())


def fragile_label(xy, compass, inlier, sightings, covariance, d2_95, p) -> str | None:
    """Why the fix rests on a landmark the filter is unsure of, or None: for each inlier
    whose confidence is below UNSURE_CONFIDENCE, the estimate refitted without it; if that
    lands outside the fix's own 95% region, the region does not hold."""
    information = np.linalg.inv(covariance)
    for n in np.flatnonzero(inlier & (sightings.confidence < UNSURE_CONFIDENCE)):
        keep = inlier.copy()
        keep[n] = False
        if keep.sum() < 3:  # two bearings always meet: nothing to compare with
            continue
        moved, _ = refine(Hypothesis(-1, xy, compass.bias_deg, keep, float("nan")), sightings, p)
        shift = moved - xy
        if shift @ information @ shift > d2_95:
            return (
                f"it rests on {sightings.ids[n]}, which the filter names with only "
                f"{sightings.confidence[n]:.0%} confidence: without it the estimate moves "
                f"{np.hypot(*shift):.1f} m, outside its 95% region"
            )
    return None


class RobustLocator(Locator):
    name = "robust"
    preference = 10  # the default before locate=joint (issue 17)
    # 8: refines again without a landmark the refinement was drawn onto; regions recalibrated
    # (uncertainty_sigma_deg 1.6, region_prior_dof 2); 7: the video-compass clock offset term;
    # 6: refuses fixes on doubted labels, keeps the grid estimate at a landmark's singularity;
    # 5: compass drift and heading error, recalibrated regions, the unsure-label check;
    # 4: soft visibility (detection likelihoods); 3: calibrated covariance, regions,
    # low_confidence; 2: own Cauchy least squares
    version = 8
    description = (
        "position + the compass's bias (and drift, heading error, clock offset): grid MSAC "
        "hypotheses, robust refinement"
    )
    uses = ("site", "prior")
    settings = (
        Setting(
            "sigma_deg",
            4.0,
            "per-observation bearing noise (compass noise + key-frame timing)",
            range=">0",
        ),
        Setting(
            "bias_prior_deg", 10.0, "std of the common bias of an indoor phone compass", range=">0"
        ),
        Setting(
            "inlier_threshold_deg",
            12.0,
            "T, about 3 sigma: beyond it a bearing is an outlier",
            range=">0",
        ),
        Setting("min_inliers", 2, range=">=2"),
        Setting(
            "visibility_dilation_cells",
            1,
            "line-of-sight veto looks this many cells around",
            range="0..20",
        ),
        Setting(
            "drift_prior_deg_per_s",
            0.5,
            "std of the compass's drift during the sweep (a fused heading follows the gyro, "
            "whose bias turns it by a fraction of a degree a second); the refinement fits it; "
            "0 fits none",
            range=">=0",
        ),
        Setting(
            "heading_error_prior_deg",
            2.0,
            "std of each of the sine and cosine of the phone's heading-dependent error (a "
            "magnetometer's calibration residual, once per turn); the refinement fits it; 0 "
            "fits none",
            range=">=0",
        ),
        Setting(
            "uncertainty_sigma_deg",
            1.6,
            "the bearing noise the reported covariance assumes: calibrated so that its 68% "
            "region holds the truth 68% of the time on the tuning sets (docs/results.md)",
            range=">0",
        ),
        Setting(
            "region_prior_dof",
            2.0,
            "degrees of freedom of the regions' error model before the fix's own redundancy "
            "(inliers - 2) is added: small, so a two- or three-landmark fix states a wide 95% "
            "region (calibrated with uncertainty_sigma_deg)",
            range=">0",
        ),
        Setting(
            "min_two_right_probability",
            0.5,
            "refuse a fix unless the filter's confidences in its inliers give at least this "
            "probability that two of them are named right (0: never refuse for this)",
            range="0..0.999",
        ),
        Setting(
            "time_offset_prior_s",
            0.1,
            "std of the offset between the heading log's clock and the video's (a browser's "
            "or an app's start latency, a fusion filter's lag): its bearing error is the turn "
            "rate times the offset, which a hand sweep's changing speed makes more than a "
            "bias; the refinement fits it; 0 fits none",
            range=">=0",
        ),
    )

    def landmarks_needed(self) -> int:
        return max(2, RobustParams.from_conf(self.conf).min_inliers)

    def solve(self, site, build, sightings, prior) -> dict:
        p = RobustParams.from_conf(self.conf)
        if not len(build.grid_xy):
            return failure(self.name, "the site build has no accessible grid cell", sightings)
        likelihood = dilated_likelihood(build, sightings.index, p.dilation_cells)
        if prior is not None:
            # Cells outside the prior's disk see nothing, so the estimate comes from inside it
            # (or, if nothing inside fits two landmarks, the query is not localized).
            far = np.hypot(*(np.asarray(build.grid_xy, float) - (prior.x, prior.y)).T)
            likelihood[far > prior.radius_m + build.grid_step_m] = 0
        penalty = visibility_penalty(likelihood, p)
        best = grid_hypothesis(np.asarray(build.grid_xy, float), penalty, sightings, p)
        if best.inlier.sum() < p.min_inliers:
            return self._too_few_inliers(best, sightings, p)
        xy, compass, inlier = self._refine_on_floor(site, build, best, penalty, sightings, p)
        return self._result(site, xy, compass, inlier, sightings, build, p)

    def _refine_on_floor(self, site, build, best, penalty, sightings, p):
        """Steps 2-3: refine, re-check the inliers, keep the estimate on the floor.

        Returns (xy, CompassModel, inliers the estimate was fitted to): the last round's
        refinement that stayed on the floor and off the landmarks, or the best cell's. A
        refinement drawn onto one of its landmarks is tried again without it, and kept when
        it scores better than the estimate before (a user can stand at a board, too).
        """
        hypothesis = best
        compass = CompassModel.bias_only(
            best.bias_deg, reference_time(sightings.t_s), p.compass_priors
        )
        accepted = (best.xy, compass, best.inlier)
        before_drop = None
        for _ in range(REFINE_ROUNDS):
            xy, refined = refine(hypothesis, sightings, p)
            if not site.geometry.is_accessible(xy):
                snapped, _ = snap_to_accessible(site, xy)
                if np.hypot(*(snapped - xy)) > build.grid_step_m:
                    log.info("locate=robust: refinement left the floor; keeping %s", hypothesis.xy)
                    break
                xy = snapped
            distance = np.where(hypothesis.inlier, np.hypot(*(sightings.xy - xy).T), np.inf)
            if distance.min() < NEAR_BOARD_M:
                # Drawn onto a landmark (its bearing's singularity: any residual is free
                # there): refine again without it, from where this round started.
                drop = int(np.argmin(distance))
                log.info("locate=robust: refinement reached %s; without it", sightings.ids[drop])
                keep = hypothesis.inlier.copy()
                keep[drop] = False
                if keep.sum() < p.min_inliers:
                    break
                if before_drop is None:
                    before_drop = accepted
                hypothesis = Hypothesis(hypothesis.cell, hypothesis.xy, hypothesis.bias_deg,
                                        keep, float("nan"))  # fmt: skip
                continue
            accepted = (xy, refined, hypothesis.inlier)
            cell = nearest_cell(build, xy)
            residual = wrap_deg(
                sightings.bearing_deg
                - bearings_deg(xy, sightings.xy)
                - error_of(refined, sightings)
            )
            inlier = residual**2 + penalty[cell] <= p.threshold_deg**2
            if np.array_equal(inlier, hypothesis.inlier) or inlier.sum() < p.min_inliers:
                break
            hypothesis = Hypothesis(cell, xy, refined.bias_deg, inlier, float("nan"))
        if before_drop is not None and before_drop is not accepted:
            costs = [point_cost(xy, model, build, penalty, sightings, p)
                     for xy, model, _ in (before_drop, accepted)]  # fmt: skip
            if costs[0] <= costs[1]:
                return before_drop
        return accepted

    def _too_few_inliers(self, best, sightings, p) -> dict:
        return failure(
            self.name,
            f"fewer than {p.min_inliers} consistent landmarks (got {int(best.inlier.sum())} of "
            f"{len(sightings)}; the others disagree or cannot be seen from anywhere that fits)",
            sightings,
        )

    def _result(self, site, xy, compass, inlier, sightings, build, p) -> dict:
        used = sightings.subset(inlier)
        chance = chance_two_right(used.confidence)
        if chance < p.min_two_right_probability:
            names = ", ".join(
                f"{i} {c:.0%}" for i, c in zip(used.ids, used.confidence, strict=True)
            )
            return failure(
                self.name,
                "the landmarks that fit one position are ones the filter doubts: the chance "
                f"that at least two of them are named right is {chance:.0%} ({names})",
                sightings,
            )
        covariance = None
        design = compass.priors.design(
            used.t_s - compass.t_ref_s, used.bearing_deg, used.turn_rate_deg_per_s
        )
        jac = jacobian(xy, used.xy, p, design)
        information = jac.T @ jac
        if np.linalg.cond(information) < 1e12:
            covariance = p.uncertainty_sigma_deg**2 * np.linalg.inv(information)[:2, :2]
            covariance = floor_cut_covariance(site, xy, covariance)
        crb = crb_or_none(xy, sightings.subset(inlier), p.sigma_deg, p.bias_prior_deg)
        if covariance is None or crb is None:
            # e.g. two landmarks in line with the user: any point on that line fits.
            return failure(
                self.name, "the landmarks' geometry does not determine the position", sightings
            )
        error = wrap_deg(sightings.bearing_deg - bearings_deg(xy, sightings.xy))
        pairs = pair_indices(len(used))
        covisible = np.asarray(build.covisible, bool)[np.ix_(used.index, used.index)]
        corrected = used.bearing_deg - error_of(compass, used)
        points, valid = pairwise_intersections(used.xy, corrected, pairs)
        _, weights = weighted_centre(points, valid, pair_weights(used.xy, covisible, pairs))
        dof = p.region_prior_dof + max(int(inlier.sum()) - 2, 0)
        result = location_result(
            self.name,
            sightings,
            xy,
            covariance,
            wrap_deg(error - error_of(compass, sightings)),
            inlier,
            crb,
            intersection_records(used.ids, pairs, points, valid, weights),
            compass_bias_deg=compass.bias_deg,
            compass_errors_deg=error,
            region_dof=dof,
            compass_model=compass.record(),
        )
        d2_95 = result["regions"]["95"]["d2"]
        result["low_confidence_reason"] = fragile_label(
            xy, compass, inlier, sightings, covariance, d2_95, p
        )
        return result


@hookimpl
def sweeploc_register_stages(register):
    register(RobustLocator)
