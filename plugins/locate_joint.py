"""locate=joint: position, compass bias and each sighting's landmark, chosen together.

locate=robust takes one label per key frame from the filter and can only drop a wrong one as
an outlier. joint scores positions against identify's probabilities eta directly, so the
floor plan picks each sighting's label:

1. Sightings: key frames, with a fragmented track's consecutive key frames (one top label,
   within REPEAT_GAP_DEG) merged. Candidates: each sighting's labels with
   p(l) >= exp(-T^2 / 2 sigma^2), at most `max_labels` (a less likely label can never beat an
   outlier); p is eta normalised per sighting.
2. Grid hypotheses as in robust, with the label a third unknown: at cell c and bias b, a
   sighting costs the least of T^2 (an outlier: a false detection, or a board identify does
   not know) and, over its candidates l,
       wrap(theta - bearing(c, l) - b)^2 - 2 sigma^2 ln v(c, l) - 2 sigma^2 ln p(l)
   so a label pays for being unlikely, a sighting identify is unsure of is cheap to call an
   outlier, and a landmark the cell cannot see (v = 0) is never chosen there: the visibility
   table says which landmarks could be seen from where, the bearings say in which order.
   A cell also pays -2 ln(1 - rate v) for each board it would have seen inside the swept arc
   that no sighting is (`detection_rate`). Branch and bound over the cells by the cost's
   bias-free lower bound.
3. The best cell's labels: each sighting's cheapest candidate below T^2; one board cannot be
   at two bearings more than REPEAT_GAP_DEG apart, so the costlier claim takes its next label.
4. From there robust's steps and settings: Cauchy refinement on the inliers (with the
   compass's drift and heading error), staying on the floor, the calibrated covariance and
   regions, and the check of labels the filter doubts.

location.json's `landmarks` hold the labels joint chose; `key_frame_labels` gives each key
frame's (null for an outlier), and eval scores identification on them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.core.settings import Setting
from sweeploc_cli.core.stage import Artifact
from sweeploc_cli.errors import InputError
from sweeploc_cli.geometry.triangulation import bearings_deg, merge_repeated, wrap_deg
from sweeploc_cli.models.site_build import GridBlocks, neighbourhood_max
from sweeploc_cli.stagekit.filter_input import eta_in_build_order
from sweeploc_cli.stagekit.location_record import failure, too_few_landmarks, with_confidence
from sweeploc_cli.stagekit.sightings import Sightings, observations_of, usable_sightings
from sweeploc_plugins.locate_robust import (
    Hypothesis,
    RobustLocator,
    RobustParams,
    visibility_penalty,
)

log = logging.getLogger(__name__)

REPEAT_GAP_DEG = 10.0  # two key frames this close may be one board's fragmented track
ARC_MARGIN_DEG = 5.0  # an unseen board this close to the swept arc's ends may just be outside
BLOCK_CELLS = 4  # the search's blocks: 4 x 4 cells
BLOCKS_AT_A_TIME = 128  # blocks whose cells are bounded together (about 2,000 cells)
CHUNK_ELEMENTS = 4_000_000  # cells x biases x candidates scored at a time (about 16 MB)


@dataclass(frozen=True)
class Candidates:
    """The possible labels of each sighting (a key frame, or a fragmented track's consecutive
    key frames merged), padded to G per sighting: K sightings."""

    row_of_frame: np.ndarray  # (key frames,) each key frame's sighting, -1 for none
    bearing_deg: np.ndarray  # (K,) observed bearing (fragments: their weighted circular mean)
    t_s: np.ndarray  # (K,) time of the sighting's most confident key frame
    turn_rate_deg_per_s: np.ndarray  # (K,) the compass's turn rate then
    landmark: np.ndarray  # (K, G) landmark index in build order (0 in padding)
    label_cost: np.ndarray  # (K, G) -2 sigma^2 ln p in deg^2; inf in padding
    probability: np.ndarray  # (K, G) the label's probability (0 in padding)

    @property
    def shape(self) -> tuple[int, int]:
        return self.landmark.shape


def candidate_labels(
    probabilities: np.ndarray, observations: list[dict], p: RobustParams, max_labels: int
) -> Candidates:
    """Step 1: the labels each sighting could have; key frames with no probability are left
    out. Consecutive key frames with one top label within REPEAT_GAP_DEG are one fragmented
    track: merged (as robust merges repeats), so a board is not counted once per fragment."""
    probabilities = np.asarray(probabilities, float)
    total = probabilities.sum(axis=1, keepdims=True)
    probabilities = np.divide(
        probabilities, total, out=np.zeros_like(probabilities), where=total > 0
    )
    bearings = np.array([float(o["bearing_deg"]) for o in observations])
    times = np.array([float(o.get("t_s", 0.0)) for o in observations])
    rates = np.array([float(o.get("turn_rate_deg_per_s", 0.0)) for o in observations])
    frames = np.flatnonzero(probabilities.max(axis=1, initial=0.0) > 0)
    top = np.argmax(probabilities[frames], axis=1)
    weight = probabilities[frames].max(axis=1)
    group = _fragments(top, bearings[frames])
    _, _, merged_bearing = merge_repeated([str(g) for g in group], bearings[frames], weight)
    rows = group.max(initial=-1) + 1
    merged = np.zeros((rows, probabilities.shape[1]))
    np.add.at(merged, group, probabilities[frames] * weight[:, None])
    merged /= np.bincount(group, weight, minlength=rows)[:, None]
    best_frame = [frames[group == g][np.argmax(weight[group == g])] for g in range(rows)]
    least = np.exp(-(p.threshold_deg**2) / (2 * p.sigma_deg**2))
    orders = []
    for row in merged:
        order = np.argsort(-row, kind="stable")[:max_labels]
        orders.append(order[row[order] >= least])
    g = max((len(o) for o in orders), default=0)
    landmark = np.zeros((rows, g), int)
    cost = np.full((rows, g), np.inf)
    prob = np.zeros((rows, g))
    for i, order in enumerate(orders):
        landmark[i, : len(order)] = order
        prob[i, : len(order)] = merged[i, order]
        cost[i, : len(order)] = -2 * p.sigma_deg**2 * np.log(merged[i, order])
    row_of_frame = np.full(len(probabilities), -1)
    row_of_frame[frames] = group
    return Candidates(
        row_of_frame, merged_bearing, times[best_frame], rates[best_frame], landmark, cost, prob
    )


def _fragments(top: np.ndarray, bearings: np.ndarray) -> np.ndarray:
    """(N,) group of each key frame: a new group unless it continues the previous key frame's
    top label within REPEAT_GAP_DEG."""
    group = np.zeros(len(top), int)
    for n in range(1, len(top)):
        same = (
            top[n] == top[n - 1] and abs(wrap_deg(bearings[n] - bearings[n - 1])) <= REPEAT_GAP_DEG
        )
        group[n] = group[n - 1] + (0 if same else 1)
    return group


@dataclass(frozen=True)
class Unseen:
    """What the missed-board cost needs: the landmarks a cell that sees some candidate could
    see (those co-visible with a candidate), and the arc the sweep looked over."""

    considered: np.ndarray  # (U,) the landmarks considered
    position: np.ndarray  # (L,) each landmark's place in `considered`, -1 if not there
    xy: np.ndarray  # (U, 2) float32 their positions
    likelihood: np.ndarray  # (C, L) uint8 the build's detection likelihood in 1/255
    arc_start_deg: float  # the swept arc's first bearing (observed frame, compass bias included)
    arc_deg: float  # its extent; 360 when the sweep went all round
    cost: np.ndarray  # (256,) float32 -2 ln(1 - rate * v) for v = i / 255 (cost units)

    def at(self, cells, xy, bias, explained) -> np.ndarray:
        """(M,) the cost of the boards cells (M,) at xy (M, 2) with bias (M,) would have seen
        inside the swept arc, ARC_MARGIN_DEG clear of its ends, that no sighting is: explained
        (M, K) holds each cell's sightings' landmarks, -1 for an outlier."""
        cost = self.cost[self.likelihood[cells][:, self.considered]]
        rows = np.repeat(np.arange(len(cells)), explained.shape[1])
        seen = np.where(explained >= 0, self.position[explained], -1).ravel()
        cost[rows[seen >= 0], seen[seen >= 0]] = 0
        if self.arc_deg < 360:
            # Only where there is a cost: a cell sees a few of the landmarks considered.
            row, col = np.nonzero(cost)
            d = self.xy[col] - np.asarray(xy, np.float32)[row]
            observed = np.degrees(np.arctan2(d[:, 0], d[:, 1])) + bias[row]
            into = np.mod(observed - self.arc_start_deg, 360)
            outside = (into < ARC_MARGIN_DEG) | (into > self.arc_deg - ARC_MARGIN_DEG)
            cost[row[outside], col[outside]] = 0
        return cost.sum(axis=1)


def unseen_landmarks(build, cand: Candidates, detection_rate: float) -> Unseen:
    """The missed-board cost's inputs; the swept arc is the unwrapped span of the sightings'
    bearings (the camera turned continuously between them)."""
    unwrapped = np.degrees(np.unwrap(np.radians(cand.bearing_deg)))
    start, extent = float(unwrapped.min()), float(np.ptp(unwrapped))
    v = np.arange(256) / 255
    cost = (-2 * np.log1p(-np.minimum(detection_rate * v, 1 - 1e-6))).astype(np.float32)
    # A cell seeing none of the candidates has every sighting an outlier and never wins.
    considered = np.flatnonzero(np.asarray(build.covisible, bool)[np.unique(cand.landmark)].any(0))
    position = np.full(len(build.landmark_ids), -1)
    position[considered] = np.arange(len(considered))
    return Unseen(
        considered,
        position,
        np.asarray(build.landmark_xy, np.float32)[considered].reshape(-1, 2),
        build.likelihood_table(),
        start,
        360.0 if extent >= 360 - 2 * ARC_MARGIN_DEG else extent,
        cost,
    )


@dataclass(frozen=True)
class Visibility:
    """The detection likelihoods of the candidates' distinct landmarks, each cell's the
    largest over its neighbourhood (as robust's `dilated_likelihood`), found only for the
    cells the search looks at: growing every candidate landmark's likelihood over the whole
    grid took most of a query's time at the airport."""

    landmark: np.ndarray  # (U,) the distinct candidate landmarks, ascending
    likelihood: np.ndarray  # (C, L) uint8 in 1/255: the build's table (every landmark)
    block_most: np.ndarray  # (B, L) uint8: its largest in each block and the blocks around
    neighbours: np.ndarray  # (C, S) each cell and the cells around it (itself for none)
    blocks: GridBlocks  # the grid in blocks, each with the blocks around it
    column: np.ndarray  # (K, G) each candidate's column in `likelihood[:, landmark]`
    blocked: np.ndarray | None  # (C,) cells outside the prior's disk: they see nothing
    table: np.ndarray  # (256,) float32 the visibility penalty of v = i / 255, deg^2

    def grown(self, cells, landmarks=None) -> np.ndarray:
        """(M, U) uint8: the largest likelihood around each of cells (M,) of the candidates'
        landmarks (or of `landmarks`)."""
        columns = self.landmark if landmarks is None else landmarks
        out = neighbourhood_max(self.likelihood, self.neighbours[cells])[:, columns]
        if self.blocked is not None:
            out[self.blocked[cells]] = 0
        return out

    def of_candidates(self, cells, cand: Candidates) -> np.ndarray:
        """(M, K, G) float32: each candidate's visibility penalty plus its label cost."""
        return self.table[self.grown(cells)][:, self.column] + cand.label_cost.astype(np.float32)

    def least_cost(self, cells, cand: Candidates, p: RobustParams) -> np.ndarray:
        """(M,) each of cells' lower bound, whatever the bias: the sum over sightings of
        min(cheapest candidate's cost, T^2) / sigma^2."""
        return _least_cost(self.grown(cells), self.column, cand, p)

    def block_least_cost(self, cand: Candidates, p: RobustParams) -> np.ndarray:
        """(B,) a lower bound of every cell's cost in each block: `least_cost` of the largest
        likelihood over the block and the blocks around it (which hold every cell's
        neighbourhood)."""
        return _least_cost(self.block_most[:, self.landmark], self.column, cand, p)

    def at_cell(self, landmarks) -> CellPenalty:
        """The penalty of `landmarks` at any one cell, worked out when asked for."""
        return CellPenalty(self, np.asarray(landmarks))


@dataclass(frozen=True)
class CellPenalty:
    """`penalty[cell]` (N,) float32 for robust's refinement, which looks at a cell or two:
    growing its landmarks over the whole grid would take longer than the search."""

    visibility: Visibility
    landmarks: np.ndarray  # (N,)

    def __getitem__(self, cell: int) -> np.ndarray:
        return self.visibility.table[self.visibility.grown([cell], self.landmarks)[0]]


def _least_cost(likelihood, column, cand: Candidates, p: RobustParams) -> np.ndarray:
    """(M,) sum over sightings of min(-2 sigma^2 ln(v p) of the cheapest candidate, T^2) /
    sigma^2, for likelihoods (M, U) in 1/255."""
    best = np.zeros((len(likelihood), cand.shape[0]), np.float32)
    for k, g in zip(*np.nonzero(np.isfinite(cand.label_cost)), strict=True):
        vp = likelihood[:, column[k, g]] * np.float32(cand.probability[k, g] / 255)
        np.maximum(best[:, k], vp, out=best[:, k])
    with np.errstate(divide="ignore"):
        cost = -2 * p.sigma_deg**2 * np.log(best)
    return np.minimum(cost, p.threshold_deg**2).sum(axis=1) / p.sigma_deg**2


def candidate_visibility(build, cand: Candidates, p: RobustParams, prior) -> Visibility:
    """The candidates' `Visibility` (a prior's disk: nothing seen from the cells outside it)."""
    distinct, column = np.unique(cand.landmark, return_inverse=True)
    blocked = None
    if prior is not None:
        far = np.hypot(*(np.asarray(build.grid_xy, float) - (prior.x, prior.y)).T)
        blocked = far > prior.radius_m + build.grid_step_m
    reach = max(1, -(-p.dilation_cells // BLOCK_CELLS))  # blocks holding every neighbourhood
    return Visibility(
        distinct,
        build.likelihood_table(),
        build.block_likelihood(BLOCK_CELLS, reach),
        build.grid_neighbours(p.dilation_cells),
        build.grid_blocks(BLOCK_CELLS, reach),
        column.reshape(cand.shape),
        blocked,
        visibility_penalty(np.arange(256, dtype=np.uint8), p),
    )


def best_cell(visibility: Visibility, cand: Candidates, p: RobustParams, score, chunk: int):
    """(cell, bias, cost) of the lowest cost `score(cells) -> (bias, cost)` finds: branch and
    bound in two levels, blocks by their bound, then their cells by theirs, each only while
    its bound could beat the best score so far (exact: a bound never exceeds a cost)."""
    block_floor = visibility.block_least_cost(cand, p)
    order = np.argsort(block_floor, kind="stable")
    best_cost, best, best_bias = np.inf, -1, 0.0
    for start in range(0, len(order), BLOCKS_AT_A_TIME):
        blocks = order[start : start + BLOCKS_AT_A_TIME]
        blocks = blocks[block_floor[blocks] < best_cost]
        if not len(blocks):
            break
        cells = visibility.blocks.cells_of(blocks)
        floor = visibility.least_cost(cells, cand, p)
        ranked = np.argsort(floor, kind="stable")
        cells, floor = cells[ranked], floor[ranked]
        for first in range(0, len(cells), chunk):
            if floor[first] >= best_cost:
                break
            part = cells[first : first + chunk]
            bias, cost = score(part)
            i = int(np.argmin(cost))
            if cost[i] < best_cost:
                best_cost, best, best_bias = float(cost[i]), int(part[i]), float(bias[i])
    return best, best_bias, best_cost


def _bearings32(xy, landmark_xy) -> np.ndarray:
    """float32 `bearings_deg` (M, 2) x (N, 2) -> (M, N): the scoring's hot path; float32 is
    ample for ranking hypotheses (the refinement works in float64)."""
    d = np.asarray(landmark_xy, np.float32)[None] - np.asarray(xy, np.float32)[:, None]
    return np.degrees(np.arctan2(d[..., 0], d[..., 1]))


def _wrap32(angle) -> np.ndarray:
    """float32 `wrap_deg`: angles to [-180, 180)."""
    angle = np.asarray(angle, np.float32) + np.float32(180)
    angle -= np.float32(360) * np.floor(angle / np.float32(360))
    return angle - np.float32(180)


def _frame_errors(residual, bias, penalty, t2) -> np.ndarray:
    """min over each sighting's candidates of min(wrap(r - b)^2 + penalty, T^2): (..., K).

    residual and penalty (..., K, G), bias broadcastable to (..., 1). One candidate column at
    a time: numpy reduces a short last axis slowly, and this is the hot loop."""
    best = None
    for g in range(residual.shape[-1]):
        error = residual[..., g] - bias
        np.abs(error, out=error)
        np.minimum(error, 360 - error, out=error)
        np.square(error, out=error)
        error += penalty[..., g]
        best = error if best is None else np.minimum(best, error, out=best)
    return np.minimum(best, t2, out=best)


def _score_cells(cells, grid_xy, penalty, landmark_xy, cand: Candidates, unseen, p: RobustParams):
    """(bias (M,), cost (M,)) of cells: the best candidate bias, then the inliers' MAP bias;
    plus the cost of the boards the cell would have seen and no sighting is."""
    grid = np.asarray(grid_xy, np.float32)
    k, g = cand.shape
    predicted = _bearings32(grid, landmark_xy.reshape(-1, 2)).reshape(-1, k, g)
    residual = _wrap32(cand.bearing_deg[:, None].astype(np.float32) - predicted)
    t2 = np.float32(p.threshold_deg**2)
    # Candidate biases: each frame's top label's residual, and 0 (the MAP step refines it).
    biases = np.concatenate([residual[:, :, 0], np.zeros((len(grid), 1), np.float32)], axis=1)
    error = _frame_errors(residual[:, None], biases[:, :, None], penalty[:, None], t2)
    cost = error.sum(axis=-1) / np.float32(p.sigma_deg**2) + np.square(biases / p.bias_prior_deg)
    rows = np.arange(len(grid))
    best = np.argmin(cost, axis=1)
    bias, cost = biases[rows, best], cost[rows, best]
    refined = _map_bias(residual, bias, penalty, p)
    refined_error = _frame_errors(residual, refined[:, None], penalty, t2)
    refined_cost = refined_error.sum(axis=-1) / np.float32(p.sigma_deg**2) + np.square(
        refined / p.bias_prior_deg
    )
    better = refined_cost < cost
    bias, cost = np.where(better, refined, bias), np.where(better, refined_cost, cost)
    if unseen is None:
        return bias, cost
    choice, inlier, _ = _cheapest_labels(residual, bias, penalty, p)
    explained = np.where(inlier, np.take_along_axis(cand.landmark[None], choice, -1)[..., 0], -1)
    return bias, cost + unseen.at(cells, grid, bias, explained)


def _cheapest_labels(residual, bias, penalty, p: RobustParams):
    """Each sighting's cheapest candidate at each cell and bias: (choice (M, K, 1) column,
    inlier (M, K), its offset from the bias (M, K))."""
    offset = _wrap32(residual - bias[:, None, None])
    error = offset**2 + penalty
    choice = np.argmin(error, axis=-1)[..., None]
    inlier = np.take_along_axis(error, choice, -1)[..., 0] <= p.threshold_deg**2
    return choice, inlier, np.take_along_axis(offset, choice, -1)[..., 0]


def _map_bias(residual, bias, penalty, p: RobustParams) -> np.ndarray:
    """The inliers' closed-form MAP bias at each cell, each sighting on its cheapest label."""
    _, inlier, chosen = _cheapest_labels(residual, bias, penalty, p)
    total = np.sum(inlier * (bias[:, None] + chosen), axis=1)
    return _wrap32(total / (inlier.sum(axis=1) + p.shrink))


def frame_labels(xy, bias, penalty_at_cell, landmark_xy, cand: Candidates, p: RobustParams):
    """Step 3 at one point: each frame's chosen candidate column, or -1 for an outlier.

    Frames claim labels cheapest first; one board cannot be at two bearings more than
    REPEAT_GAP_DEG apart, so a later claim on a taken board takes its next label."""
    predicted = bearings_deg(xy, landmark_xy.reshape(-1, 2)).reshape(cand.shape)
    error = wrap_deg(cand.bearing_deg[:, None] - predicted - bias) ** 2 + penalty_at_cell
    choice = np.full(len(error), -1)
    claimed: dict[int, list[float]] = {}
    for k in np.argsort(error.min(axis=1), kind="stable"):
        for column in np.argsort(error[k], kind="stable"):
            if error[k, column] > p.threshold_deg**2:
                break
            landmark, bearing = int(cand.landmark[k, column]), float(cand.bearing_deg[k])
            taken = claimed.get(landmark, [])
            if any(abs(wrap_deg(bearing - other)) > REPEAT_GAP_DEG for other in taken):
                continue
            choice[k] = column
            claimed.setdefault(landmark, []).append(bearing)
            break
    return choice


class JointLocator(RobustLocator):
    name = "joint"
    preference = 20  # the default: more accurate than robust on both fresh sets (docs/results.md)
    # 6: robust's version 8 (refines again without a landmark it was drawn onto, regions)
    # 5: robust's video-compass clock offset term (its version 7)
    # 4: robust's refusal of doubted labels and its landmark-singularity guard (its version 6)
    # 3: robust's compass drift and heading error, regions, unsure-label check (its version 5)
    # 2: a label's confidence is the filter's posterior (level_choice reads it)
    version = 6
    description = "position, compass bias and each key frame's label together, on the floor plan"
    settings = (
        *RobustLocator.settings,
        Setting(
            "max_labels",
            4,
            "labels kept per key frame (the most probable; fewer when the rest are too unlikely "
            "ever to beat an outlier)",
            range="1..20",
        ),
        Setting(
            "detection_rate",
            0.8,
            "how often a board in full view is reported (key-frame recall was 0.93-0.95 on the "
            "tuning sets; set lower, since the build's likelihood is approximate): a cell that "
            "would have seen a board inside the swept arc that no sighting is pays "
            "-2 ln(1 - rate v); 0 ignores the boards not seen",
            range="0..0.99",
        ),
    )

    def run(self, ctx, upstream):
        source = "the video" if ctx.video is not None else "the observations"
        observations = observations_of(upstream)
        probabilities = label_probabilities(upstream, observations, ctx.build)
        posterior = upstream["filter"].arrays.get("posterior")
        if posterior is not None and np.shape(posterior) != np.shape(probabilities):
            posterior = None
        location = self.locate(
            ctx.site, ctx.build, observations, ctx.prior, source, probabilities, posterior
        )
        return Artifact(data=location)

    def locate(
        self,
        site,
        build,
        observations,
        prior=None,
        source="the video",
        probabilities=None,
        confidences=None,
    ):
        """location.json's dict. probabilities: identify's eta (key frames, landmarks in
        build order), by default the filter's labels taken as certain; confidences: what
        each chosen label's `confidence` reports, the filter's posterior of that key frame and
        landmark (what level_choice's score expects), by default its probability."""
        if build is None:
            return super().locate(site, build, observations, prior, source)
        if probabilities is None:
            probabilities = _one_hot(observations, build)
        if np.shape(probabilities) != (len(observations), len(build.landmark_ids)):
            raise InputError(
                f"locate=joint: probabilities have shape {np.shape(probabilities)}, expected "
                f"({len(observations)} key frames, {len(build.landmark_ids)} landmarks)"
            )
        p = RobustParams.from_conf(self.conf)
        max_labels = int(self.conf["max_labels"])
        if not 1 <= max_labels <= 20:
            raise InputError(f"locate.max_labels must be in 1..20, got {max_labels}")
        cand = candidate_labels(probabilities, observations, p, max_labels)
        filtered = usable_sightings(observations, build)
        # As every locator: too few of the filter's landmarks is a failure, unless joint's own
        # labels give enough sightings; fewer than two sightings never localize.
        needed = self.landmarks_needed()
        seen = len(cand.bearing_deg)
        fail = too_few_landmarks(self.name, filtered, needed, source)
        if fail is not None and seen < needed:
            return with_confidence(fail)
        if seen < 2:  # e.g. two key frames of one track, which the filter labelled apart
            reason = f"fewer than 2 sightings that identify can name (got {seen})"
            return with_confidence(failure(self.name, reason, filtered))
        if not len(build.grid_xy):
            return with_confidence(
                failure(self.name, "the site build has no accessible grid cell", filtered)
            )
        return with_confidence(self._solve_joint(site, build, cand, prior, p, confidences))

    def _solve_joint(self, site, build, cand, prior, p, confidences) -> dict:
        landmark_xy = np.asarray(build.landmark_xy, float)[cand.landmark]
        visibility = candidate_visibility(build, cand, p, prior)
        rate = float(self.conf["detection_rate"])
        unseen = unseen_landmarks(build, cand, rate) if rate > 0 else None
        grid_xy = np.asarray(build.grid_xy, float)
        k, g = cand.shape
        chunk = max(1, CHUNK_ELEMENTS // ((k + 1) * k * g))
        cell, bias, cost = best_cell(
            visibility,
            cand,
            p,
            lambda cells: _score_cells(
                cells,
                grid_xy[cells],
                visibility.of_candidates(cells, cand),
                landmark_xy,
                cand,
                unseen,
                p,
            ),
            chunk,
        )
        at_cell = visibility.of_candidates([cell], cand)[0]
        choice = frame_labels(grid_xy[cell], bias, at_cell, landmark_xy, cand, p)
        sightings, inlier = _labelled_sightings(cand, choice, build, confidences)
        if inlier.sum() < p.min_inliers:
            best = Hypothesis(cell, grid_xy[cell], bias, inlier, cost)
            return self._too_few_inliers(best, sightings, p)
        penalty = visibility.at_cell(sightings.index)
        start = Hypothesis(cell, np.array(grid_xy[cell], float), bias, inlier, cost)
        xy, compass, inlier = self._refine_on_floor(site, build, start, penalty, sightings, p)
        result = self._result(site, xy, compass, inlier, sightings, build, p)
        result["key_frame_labels"] = [
            None
            if row < 0 or choice[row] < 0
            else build.landmark_ids[cand.landmark[row, choice[row]]]
            for row in cand.row_of_frame
        ]
        return result


def _labelled_sightings(
    cand: Candidates, choice, build, confidences=None
) -> tuple[Sightings, np.ndarray]:
    """The chosen labels as sightings (repeats merged), then the outlier sightings under their
    top label where it is not already used: (sightings, inlier mask). A sighting's confidence
    is its label's probability, or the largest of `confidences` (key frames, landmarks) over
    its key frames."""
    ids = list(build.landmark_ids)
    chosen, rejected = [], []
    for row, column in enumerate(choice):
        record = {
            "bearing_deg": float(cand.bearing_deg[row]),
            "t_s": float(cand.t_s[row]),
            "turn_rate_deg_per_s": float(cand.turn_rate_deg_per_s[row]),
        }
        column = max(column, 0)  # an outlier is shown under its top label
        landmark = cand.landmark[row, column]
        record["landmark"] = ids[landmark]
        record["confidence"] = float(cand.probability[row, column])  # weighs repeats' merge
        if confidences is not None:
            frames = np.flatnonzero(cand.row_of_frame == row)
            record["shown"] = float(np.max(confidences[frames, landmark]))
        (chosen if choice[row] >= 0 else rejected).append(record)
    used = {o["landmark"] for o in chosen}
    rejected = [o for o in rejected if o["landmark"] not in used]
    inliers, outliers = usable_sightings(chosen, build), usable_sightings(rejected, build)
    sightings = Sightings(
        inliers.ids + outliers.ids,
        np.concatenate([inliers.index, outliers.index]),
        np.concatenate([inliers.xy, outliers.xy]).reshape(-1, 2),
        np.concatenate([inliers.bearing_deg, outliers.bearing_deg]),
        np.concatenate([inliers.confidence, outliers.confidence]),
        np.concatenate([inliers.t_s, outliers.t_s]),
        np.concatenate([inliers.turn_rate_deg_per_s, outliers.turn_rate_deg_per_s]),
    )
    if confidences is not None:
        reported: dict[str, float] = {}
        for record in chosen + rejected:
            landmark = record["landmark"]
            reported[landmark] = max(reported.get(landmark, 0.0), record["shown"])
        sightings.confidence = np.array([reported[i] for i in sightings.ids], float)
    inlier = np.arange(len(sightings)) < len(inliers)
    return sightings, inlier


def label_probabilities(upstream, observations, build) -> np.ndarray | None:
    """(key frames, landmarks in build order): identify's eta; None when there is none for the
    filter's key frames (then `locate` falls back to the filter's labels)."""
    identify = upstream.get("identify")
    if build is None or identify is None or identify.arrays.get("eta") is None:
        return None
    eta = np.asarray(identify.arrays["eta"], float)
    if eta.shape[0] != len(observations):
        return None
    ids = [str(i) for i in identify.data.get("landmarks") or []]
    return eta_in_build_order(eta, ids, list(build.landmark_ids))


def _one_hot(observations, build) -> np.ndarray:
    column = {lm: i for i, lm in enumerate(build.landmark_ids)}
    one_hot = np.zeros((len(observations), len(column)))
    for n, obs in enumerate(observations):
        if obs.get("landmark") in column:
            one_hot[n, column[obs["landmark"]]] = 1.0
    return one_hot


@hookimpl
def sweeploc_register_stages(register):
    register(JointLocator)
