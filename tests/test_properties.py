"""Property tests (hypothesis) where they pay: the compass parser, the geometry, the HMM."""

import itertools
import math

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from sweeploc_cli.geometry.boxes import iou_matrix
from sweeploc_cli.geometry.triangulation import bearings_deg, pairwise_intersections, wrap_deg
from sweeploc_cli.models.compass import CompassTrack, read_compass
from sweeploc_cli.models.hmm import forward_backward, viterbi

finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
box = st.tuples(finite, finite, st.floats(0.5, 500), st.floats(0.5, 500))


@given(st.lists(box, min_size=1, max_size=6), st.lists(box, min_size=1, max_size=6))
def test_iou_is_symmetric_bounded_and_one_on_itself(a, b):
    ab, ba = iou_matrix(a, b), iou_matrix(b, a)
    np.testing.assert_allclose(ab, ba.T, atol=1e-12)
    assert ((ab >= 0) & (ab <= 1 + 1e-9)).all()  # float error at large coordinates
    np.testing.assert_allclose(np.diag(iou_matrix(a, a)), 1.0, atol=1e-9)


@given(st.floats(-1e6, 1e6, allow_nan=False))
def test_wrap_deg_is_in_the_half_open_circle_and_keeps_the_direction(angle):
    wrapped = float(wrap_deg(angle))
    assert -180.0 <= wrapped < 180.0
    assert math.isclose(
        math.cos(math.radians(wrapped)), math.cos(math.radians(angle)), abs_tol=1e-6
    )


point = st.tuples(st.floats(-50, 50), st.floats(-50, 50))


@given(point, st.lists(point, min_size=2, max_size=5, unique=True))
def test_exact_bearings_intersect_at_the_true_position(xy, landmarks):
    landmarks = np.array(landmarks)
    distances = np.linalg.norm(landmarks - np.array(xy), axis=1)
    assume(distances.min() > 1.0)
    found, valid = pairwise_intersections(landmarks, bearings_deg(xy, landmarks))
    assume(valid.any())
    np.testing.assert_allclose(found[valid], np.broadcast_to(xy, found[valid].shape), atol=1e-6)


@settings(suppress_health_check=[HealthCheck.function_scoped_fixture], max_examples=40)
@given(
    st.lists(st.floats(0.001, 5.0), min_size=1, max_size=40),
    st.lists(st.floats(-720, 720, allow_nan=False), min_size=41, max_size=41),
)
def test_a_simple_compass_log_reads_back_what_was_written(tmp_path, steps, headings):
    times = np.cumsum(steps)
    headings = np.array(headings[: len(times)])
    assume(len(times) >= 2 and (np.abs(headings) > 2 * math.pi).any())  # else it looks radian
    path = tmp_path / "compass.csv"
    rows = "".join(f"{float(t)!r},{float(h)!r}\n" for t, h in zip(times, headings, strict=True))
    path.write_text("t_s,heading_deg\n" + rows)
    track = read_compass(path)
    np.testing.assert_allclose(track.t_s, times)
    # headings are unwrapped: each reading is the written one up to whole turns
    np.testing.assert_allclose(
        np.cos(np.radians(track.heading_deg)), np.cos(np.radians(headings)), atol=1e-9
    )


@given(st.lists(st.floats(-1e4, 1e4), min_size=2, max_size=30))
def test_compass_interpolation_stays_on_the_short_arc_between_readings(values):
    values = np.array(values)
    t = np.arange(len(values), dtype=float)
    mid = CompassTrack(t, values).heading_at(t[:-1] + 0.5, smooth_s=0)
    turn = wrap_deg(values[1:] - values[:-1])  # the short way round, as the track unwraps
    assume((np.abs(turn) < 179.9).all())  # a half turn has no short way
    moved = wrap_deg(mid - values[:-1])
    low, high = np.minimum(turn, 0), np.maximum(turn, 0)
    assert ((moved >= low - 1e-6) & (moved <= high + 1e-6)).all()


def _random_model(seed: int, k: int, n: int):
    rng = np.random.default_rng(seed)
    pi = rng.dirichlet(np.ones(k))
    a = rng.dirichlet(np.ones(k), size=k)
    b = rng.dirichlet(np.ones(k), size=n)
    return np.log(pi), np.log(a), np.log(b)


@given(st.integers(0, 10_000), st.integers(1, 4), st.integers(1, 5))
def test_viterbi_finds_the_best_path_brute_force_would(seed, k, n):
    log_pi, log_a, log_b = _random_model(seed, k, n)
    path, score = viterbi(log_pi, log_a, log_b)

    def path_score(p):
        s = log_pi[p[0]] + log_b[0, p[0]]
        return s + sum(log_a[p[t - 1], p[t]] + log_b[t, p[t]] for t in range(1, n))

    best = max(path_score(p) for p in itertools.product(range(k), repeat=n))
    assert math.isclose(score, best, rel_tol=1e-9, abs_tol=1e-9)
    assert math.isclose(path_score(path), best, rel_tol=1e-9, abs_tol=1e-9)


@given(st.integers(0, 10_000), st.integers(1, 5), st.integers(1, 8))
def test_posteriors_are_distributions(seed, k, n):
    posterior = forward_backward(*_random_model(seed, k, n))
    assert posterior.shape == (n, k)
    assert (posterior >= 0).all()
    np.testing.assert_allclose(posterior.sum(axis=1), 1.0, atol=1e-9)
