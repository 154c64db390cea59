"""Landmark-sequence HMM (paper section 5): transition counts from simulated sweeps, decoding.

Hidden states are the K landmarks of a site, observations are the N key frames of a query in
time order. Evidence is soft: each key frame comes with a probability vector eta over the K
landmarks (eq. 5), so the emission term is a full (N, K) matrix rather than a discrete symbol.
That is why the decoder is written here in numpy: hmmlearn's categorical models only take
discrete observation symbols.

All decoding works in log space so long sweeps and zero probabilities (-inf) are safe. The
transition matrix may be one (K, K) matrix or one per step, (N-1, K, K), so a caller can make a
step's transitions depend on what it knows about that step (e.g. the bearing gap).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

DIRECTIONS = ("cw", "ccw")
DEFAULT_BATCH = 2000
DEFAULT_ETA_FLOOR = 1e-3
SWEEP_MARGIN_M = 0.3


# -- offline: transition counts from simulated sweeps (eq. 12-13) ----------------------------


def simulate_sweep_counts(
    geometry,
    n_sweeps: int,
    rng: np.random.Generator,
    progress: Callable[[int], None] | None = None,
    batch: int = DEFAULT_BATCH,
    direction: str = "cw",
) -> np.ndarray:
    """(K, K) int64 counts phi[i, j]: landmark j came right after landmark i in a simulated sweep.

    Each sweep stands at a uniform accessible point and sees each landmark with its detection
    likelihood from there (geometry.detection_likelihood: view angle, range, the share of the
    board in sight; the paper used a hard line-of-sight test). It starts at a landmark drawn
    uniformly from the seen ones (the reference, at distance d_hat), keeps every other seen
    landmark i with probability xi_i = min(1, d_hat / d_i) (eq. 12), and orders the kept ones
    by their clockwise rotation from the reference.

    direction="ccw" walks the very same sweeps backwards (same random draws, sorted by
    decreasing clockwise angle, so the reference comes last): the time reversal that paper
    eq. 14 assumes, which makes the result exactly the transpose of the "cw" counts.
    progress(k) is called with the number of sweeps finished since the previous call.
    """
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be 'cw' or 'ccw', not {direction!r}")
    if int(n_sweeps) != n_sweeps or n_sweeps < 0:
        raise ValueError(f"n_sweeps must be a non-negative integer, not {n_sweeps!r}")
    if int(batch) != batch or batch < 1:
        raise ValueError(f"batch must be a positive integer, not {batch!r}")
    n_sweeps, batch = int(n_sweeps), int(batch)
    k = len(geometry.landmark_xy)
    counts = np.zeros(k * k, np.int64)
    if n_sweeps == 0 or k == 0:
        return counts.reshape(k, k)

    # Every random number is drawn up front (12 * n_sweeps * K bytes, 11 MB for the food plaza's
    # 16,000 x 55), so the counts depend on the seed only, not on the batch size.
    points = geometry.random_accessible_points(rng, n_sweeps, margin_m=SWEEP_MARGIN_M)
    reference_draw = rng.random(n_sweeps)
    keep_draw = rng.random((n_sweeps, k))
    seen_draw = rng.random((n_sweeps, k)).astype(np.float32)
    empty = 0
    for start in range(0, n_sweeps, batch):
        part = slice(start, start + batch)
        earlier, later, n_empty = _sweep_transitions(
            geometry,
            points[part],
            reference_draw[part],
            keep_draw[part],
            seen_draw[part],
            direction,
        )
        counts += np.bincount(earlier * k + later, minlength=k * k)
        empty += n_empty
        if progress is not None:
            progress(len(points[part]))
    if empty:
        log.debug("%d of %d simulated sweep positions saw no landmark", empty, n_sweeps)
    return counts.reshape(k, k)


def _sweep_transitions(geometry, points, reference_draw, keep_draw, seen_draw, direction):
    """(earlier, later, n_empty): the consecutive landmark pairs of one sweep per point.

    reference_draw (P,), keep_draw (P, K) and seen_draw (P, K) are uniform [0, 1) numbers for
    the reference choice, the xi thinning and which landmarks the sweep sees.
    """
    n_points = len(points)
    offset = geometry.landmark_xy[None, :, :] - points[:, None, :]  # viewer -> landmark
    distance = np.linalg.norm(offset, axis=-1)
    visible = seen_draw < geometry.detection_likelihood(points)
    n_visible = visible.sum(axis=1)

    # The reference: uniform among the visible landmarks (points seeing none get no sweep).
    pick = np.floor(reference_draw * np.maximum(n_visible, 1)).astype(np.int64)
    pick = np.minimum(pick, np.maximum(n_visible - 1, 0))
    reference = np.argmax(np.cumsum(visible, axis=1) > pick[:, None], axis=1)
    rows = np.arange(n_points)
    d_hat = distance[rows, reference]

    xi = np.minimum(1.0, d_hat[:, None] / np.maximum(distance, 1e-9))
    keep = visible & (keep_draw < xi)
    keep[rows, reference] |= n_visible > 0

    # Clockwise rotation from the reference: bearings clockwise from north (map +y = north).
    bearing = np.degrees(np.arctan2(offset[..., 0], offset[..., 1]))
    turn = np.mod(bearing - bearing[rows, reference][:, None], 360.0)
    turn[rows, reference] = 0.0  # exactly first, whatever the rounding
    sort_key = turn if direction == "cw" else -turn
    order = np.argsort(np.where(keep, sort_key, np.inf), axis=1, kind="stable")
    # Kept landmarks sort first (finite keys), so a pair is real when its second one is kept.
    kept_sorted = np.take_along_axis(keep, order, axis=1)
    is_pair = kept_sorted[:, 1:]
    return order[:, :-1][is_pair], order[:, 1:][is_pair], int(np.sum(n_visible == 0))


# -- online: model parts (eq. 15-18) ---------------------------------------------------------


def initial_distribution(k: int, allowed=None) -> np.ndarray:
    """pi of eq. 18: uniform over the allowed landmarks, or over all when none is known."""
    if int(k) != k or k < 1:
        raise ValueError(f"the number of landmarks must be a positive integer, not {k!r}")
    k = int(k)
    if allowed is None:
        return np.full(k, 1.0 / k)
    allowed = np.asarray(allowed)
    if allowed.shape != (k,) or allowed.dtype != bool:
        raise ValueError(f"allowed must be a bool array of shape ({k},), got {allowed.shape}")
    if not allowed.any():
        log.warning("no landmark is visible near the prior position; starting anywhere")
        return np.full(k, 1.0 / k)
    return allowed / allowed.sum()


def log_emission(eta, floor: float = DEFAULT_ETA_FLOOR) -> np.ndarray:
    """log B of eq. 16-17, B[n, k] = K/N * eta[n, k], with eta floored (then renormalised).

    The floor keeps a landmark the identifier found unlikely possible, so the sequence model
    can still pick it; the constant K/N does not change the decoded path.
    """
    eta = np.asarray(eta, float)
    if eta.ndim != 2:
        raise ValueError(f"eta must be an (N, K) array, got shape {eta.shape}")
    if not np.all(np.isfinite(eta)) or np.any(eta < 0):
        raise ValueError("eta must be finite and non-negative")
    if not 0 <= floor < 1:
        raise ValueError(f"the eta floor must be in [0, 1), not {floor!r}")
    n, k = eta.shape
    if n == 0:
        return np.zeros((0, k))
    eta = np.maximum(eta, floor)
    totals = eta.sum(axis=1, keepdims=True)
    if np.any(totals <= 0):
        raise ValueError("every row of eta needs some probability mass (or a positive floor)")
    with np.errstate(divide="ignore"):
        return np.log(k / n) + np.log(eta / totals)


def sweep_direction(headings_deg, default: str = "cw") -> str:
    """'cw' or 'ccw' from the overall trend of headings (clockwise = increasing heading).

    Sums the successive differences wrapped to [-180, 180), so unwrapped and circular input
    agree. With fewer than two headings, or no net turn, `default` is returned.
    """
    if default not in DIRECTIONS:
        raise ValueError(f"default must be 'cw' or 'ccw', not {default!r}")
    headings = np.asarray(headings_deg, float).ravel()
    if not np.all(np.isfinite(headings)):
        raise ValueError("headings must be finite numbers (degrees)")
    if len(headings) < 2:
        return default
    steps = np.mod(np.diff(headings) + 180.0, 360.0) - 180.0
    total = float(steps.sum())
    if abs(total) < 1e-9:
        return default
    return "cw" if total > 0 else "ccw"


# -- online: decoding --------------------------------------------------------------------------


@dataclass(frozen=True)
class RepeatSteps:
    """Transitions that mix one (K, K) matrix with staying put, per step: into observation t
    the matrix is (1 - repeat[t-1]) * A + repeat[t-1] * I. The decoders use it as it is, so
    N-1 matrices of K x K are never built (at the airport's 496 landmarks that was 6 million
    logarithms a query, most of filter=hmm's time)."""

    A: np.ndarray  # (K, K) probabilities, A[i, j] = P(next j | i)
    repeat: np.ndarray  # (N-1,) in [0, 1]

    def __post_init__(self) -> None:
        a, repeat = np.asarray(self.A, float), np.asarray(self.repeat, float)
        if a.ndim != 2 or a.shape[0] != a.shape[1]:
            raise ValueError(f"A must be a square (K, K) matrix, got {a.shape}")
        if not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ValueError("A must hold finite, non-negative probabilities")
        if repeat.ndim != 1 or not np.all((repeat >= 0) & (repeat <= 1)):
            raise ValueError("repeat must be a 1-D array of probabilities")
        object.__setattr__(self, "A", a)
        object.__setattr__(self, "repeat", repeat)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (len(self.repeat), *self.A.shape)

    def log_step_to(
        self, log_base_to: np.ndarray, score: np.ndarray, t: int, out: np.ndarray | None = None
    ) -> np.ndarray:
        """score + log of the matrix into observation t, laid out [to, from] (so that the
        best predecessor of each landmark is a scan along a row), into `out` if given;
        `log_base_to` is log(A).T, contiguous, computed once. One K x K addition: the
        staying-put factor 1 - r is added to the score first, the diagonal set after."""
        r = self.repeat[t - 1]
        with np.errstate(divide="ignore"):
            moving = score + np.log1p(-r) if r else score
            candidates = np.add(moving[None, :], log_base_to, out=out)
            diagonal = np.arange(len(score))
            candidates[diagonal, diagonal] = score + np.log((1 - r) * np.diag(self.A) + r)
        return candidates

    def forward(self, alpha: np.ndarray, t: int) -> np.ndarray:
        """alpha @ (the matrix into observation t)."""
        r = self.repeat[t - 1]
        return (1 - r) * (alpha @ self.A) + r * alpha

    def backward(self, beta: np.ndarray, t: int) -> np.ndarray:
        """(the matrix into observation t) @ beta."""
        r = self.repeat[t - 1]
        return (1 - r) * (self.A @ beta) + r * beta


def viterbi(log_pi, log_A, log_B) -> tuple[np.ndarray, float]:
    """Most likely landmark path (eq. 8) and its log score; vectorised over states.

    log_pi (K,), log_A (K, K) or per step (N-1, K, K) with log_A[i, j] = log P(next j | i),
    or a `RepeatSteps` (probabilities, not logs); log_B (N, K). Entries may be -inf. Ties go to
    the lowest landmark index. When every path is impossible the score is -inf. N = 0 gives an
    empty path with score 0.
    """
    log_pi, log_A, log_B = _check_model(log_pi, log_A, log_B)
    n, k = log_B.shape
    if n == 0:
        return np.zeros(0, np.int64), 0.0
    if isinstance(log_A, RepeatSteps):
        with np.errstate(divide="ignore"):
            log_base_to = np.ascontiguousarray(np.log(log_A.A).T)
        buffer = np.empty((k, k))
    back = np.zeros((n, k), np.int64)
    score = log_pi + log_B[0]
    rows = np.arange(k)
    for t in range(1, n):
        if isinstance(log_A, RepeatSteps):
            candidates = log_A.log_step_to(log_base_to, score, t, out=buffer)  # [to, from]
        else:
            candidates = (score[:, None] + _step(log_A, t)).T  # [to, from]
        back[t] = np.argmax(candidates, axis=1)
        score = candidates[rows, back[t]] + log_B[t]
    path = np.zeros(n, np.int64)
    path[-1] = int(np.argmax(score))
    for t in range(n - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path, float(score[path[-1]])


def forward_backward(log_pi, log_A, log_B) -> np.ndarray:
    """(N, K) posterior P(x_n = k | all observations); rows sum to 1.

    Same inputs as `viterbi`. Raises ValueError when every path is impossible. Runs in
    probability space with each step rescaled to sum 1 (Rabiner's scaling): a few matrix-vector
    products instead of K x K log-sum-exps, and no underflow, since each emission row is
    divided by its largest entry first (a per-observation constant the posterior ignores).
    """
    log_pi, log_A, log_B = _check_model(log_pi, log_A, log_B)
    n, k = log_B.shape
    if n == 0:
        return np.zeros((0, k))
    top = np.max(log_B, axis=1, keepdims=True)
    with np.errstate(invalid="ignore"):
        emission = np.exp(log_B - np.where(np.isfinite(top), top, 0.0))
    steps = log_A if isinstance(log_A, RepeatSteps) else _MatrixSteps(np.exp(log_A))
    alpha = np.empty((n, k))
    alpha[0] = np.exp(log_pi) * emission[0]
    for t in range(n):
        if t:
            alpha[t] = steps.forward(alpha[t - 1], t) * emission[t]
        total = alpha[t].sum()
        if not total > 0:
            raise ValueError("every landmark path has zero probability under this model")
        alpha[t] /= total
    beta = np.ones((n, k))
    for t in range(n - 2, -1, -1):
        beta[t] = steps.backward(emission[t + 1] * beta[t + 1], t + 1)
        beta[t] /= beta[t].sum()
    posterior = alpha * beta
    return posterior / posterior.sum(axis=1, keepdims=True)


def _step(log_A: np.ndarray, t: int) -> np.ndarray:
    """The transition log matrix into observation t (t >= 1)."""
    return log_A if log_A.ndim == 2 else log_A[t - 1]


@dataclass(frozen=True)
class _MatrixSteps:
    """A (K, K) or per-step (N-1, K, K) probability matrix, as RepeatSteps is used."""

    matrix: np.ndarray

    def forward(self, alpha: np.ndarray, t: int) -> np.ndarray:
        return alpha @ _step(self.matrix, t)

    def backward(self, beta: np.ndarray, t: int) -> np.ndarray:
        return _step(self.matrix, t) @ beta


def _check_model(log_pi, log_A, log_B):
    log_pi = np.asarray(log_pi, float)
    log_B = np.asarray(log_B, float)
    if isinstance(log_A, RepeatSteps):
        _check_shapes(log_pi, log_B, log_A.shape)
        for name, arr in (("log_pi", log_pi), ("log_B", log_B)):
            if np.any(np.isnan(arr)) or np.any(arr == np.inf):
                raise ValueError(f"{name} must not contain NaN or +inf (log probabilities)")
        return log_pi, log_A, log_B
    log_A = np.asarray(log_A, float)
    _check_shapes(log_pi, log_B, log_A.shape)
    for name, arr in (("log_pi", log_pi), ("log_A", log_A), ("log_B", log_B)):
        if np.any(np.isnan(arr)) or np.any(arr == np.inf):
            raise ValueError(f"{name} must not contain NaN or +inf (log probabilities)")
    return log_pi, log_A, log_B


def _check_shapes(log_pi, log_B, a_shape) -> None:
    if log_pi.ndim != 1:
        raise ValueError(f"log_pi must have shape (K,), got {log_pi.shape}")
    k = len(log_pi)
    if log_B.ndim != 2 or log_B.shape[1] != k:
        raise ValueError(f"log_B must have shape (N, {k}), got {log_B.shape}")
    n = len(log_B)
    if tuple(a_shape) not in ((k, k), (max(n - 1, 0), k, k)):
        raise ValueError(
            f"log_A must have shape ({k}, {k}) or ({n - 1}, {k}, {k}), got {tuple(a_shape)}"
        )
