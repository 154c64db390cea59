import itertools
import json

import numpy as np
import pytest

from sweeploc_cli.core.context import Prior, StageContext
from sweeploc_cli.core.stage import Artifact
from sweeploc_cli.errors import InputError
from sweeploc_cli.models import hmm
from sweeploc_cli.models.site_build import SiteBuild
from sweeploc_plugins.filter_argmax import ArgmaxFilter
from sweeploc_plugins.filter_hmm import HmmFilter

# -- decoding against brute force ------------------------------------------------------------


def random_model(rng, k, n, per_step=False):
    """A random HMM in log space with some exact zeros (-inf) in every part."""

    def with_zeros(shape, rate):
        p = rng.random(shape)
        p[rng.random(shape) < rate] = 0.0
        return p

    pi = with_zeros(k, 0.3)
    pi[rng.integers(k)] = 0.5  # at least one possible start
    a_shape = (max(n - 1, 0), k, k) if per_step else (k, k)
    a = with_zeros(a_shape, 0.3)
    b = with_zeros((n, k), 0.2)
    with np.errstate(divide="ignore"):
        return np.log(pi), np.log(a), np.log(b)


def path_score(log_pi, log_a, log_b, path):
    score = log_pi[path[0]] + log_b[0, path[0]]
    for t in range(1, len(path)):
        step = log_a if log_a.ndim == 2 else log_a[t - 1]
        score += step[path[t - 1], path[t]] + log_b[t, path[t]]
    return score


def all_paths(log_pi, log_a, log_b):
    k, n = len(log_pi), len(log_b)
    paths = list(itertools.product(range(k), repeat=n))
    return paths, np.array([path_score(log_pi, log_a, log_b, p) for p in paths])


MODELS = [
    (seed, k, n, per_step)
    for seed in range(4)
    for k in (3, 4)
    for n in range(1, 6)
    for per_step in (False, True)
]


@pytest.mark.parametrize("seed, k, n, per_step", MODELS)
def test_viterbi_matches_brute_force(seed, k, n, per_step):
    log_pi, log_a, log_b = random_model(np.random.default_rng(seed), k, n, per_step)
    _, scores = all_paths(log_pi, log_a, log_b)
    path, log_prob = hmm.viterbi(log_pi, log_a, log_b)
    assert path.shape == (n,)
    best = scores.max()
    if np.isfinite(best):
        assert log_prob == pytest.approx(best)
        assert path_score(log_pi, log_a, log_b, path) == pytest.approx(best)
    else:
        assert log_prob == -np.inf


@pytest.mark.parametrize("seed, k, n, per_step", MODELS)
def test_forward_backward_matches_brute_force_marginals(seed, k, n, per_step):
    log_pi, log_a, log_b = random_model(np.random.default_rng(seed), k, n, per_step)
    paths, scores = all_paths(log_pi, log_a, log_b)
    if not np.isfinite(scores.max()):
        with pytest.raises(ValueError, match="zero probability"):
            hmm.forward_backward(log_pi, log_a, log_b)
        return
    weights = np.exp(scores - scores.max())
    marginals = np.zeros((n, k))
    for p, w in zip(paths, weights, strict=True):
        marginals[np.arange(n), p] += w
    marginals /= weights.sum()
    posterior = hmm.forward_backward(log_pi, log_a, log_b)
    np.testing.assert_allclose(posterior.sum(axis=1), 1.0)
    np.testing.assert_allclose(posterior, marginals, atol=1e-12)


def test_decoding_empty_and_single_observation():
    log_pi = np.log([0.5, 0.5, 0.0 + 1e-300])
    log_a = np.log(np.full((3, 3), 1 / 3))
    path, log_prob = hmm.viterbi(log_pi, log_a, np.zeros((0, 3)))
    assert path.shape == (0,) and log_prob == 0.0
    assert hmm.forward_backward(log_pi, log_a, np.zeros((0, 3))).shape == (0, 3)
    path, log_prob = hmm.viterbi(log_pi, log_a, np.log([[0.1, 0.7, 0.2]]))
    assert path.tolist() == [1] and log_prob == pytest.approx(np.log(0.5 * 0.7))


def test_decoding_rejects_bad_models():
    log_pi, log_a = np.zeros(3), np.zeros((3, 3))
    with pytest.raises(ValueError, match="log_B"):
        hmm.viterbi(log_pi, log_a, np.zeros((2, 4)))
    with pytest.raises(ValueError, match="log_A"):
        hmm.viterbi(log_pi, np.zeros((3, 2)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="NaN"):
        hmm.forward_backward(log_pi, log_a, np.full((2, 3), np.nan))


# -- model parts -----------------------------------------------------------------------------


def test_sweep_direction_from_the_wrapped_trend():
    assert hmm.sweep_direction([340, 355, 10, 40]) == "cw"  # crosses north clockwise
    assert hmm.sweep_direction([340, 355, 370, 400]) == "cw"  # same, unwrapped
    assert hmm.sweep_direction([20, 5, 350, 300]) == "ccw"
    assert hmm.sweep_direction([10]) == "cw"
    assert hmm.sweep_direction([], default="ccw") == "ccw"
    with pytest.raises(ValueError):
        hmm.sweep_direction([1.0, np.nan])


def test_initial_distribution_per_eq_18():
    np.testing.assert_allclose(hmm.initial_distribution(4), 0.25)
    pi = hmm.initial_distribution(4, np.array([True, False, True, False]))
    np.testing.assert_allclose(pi, [0.5, 0, 0.5, 0])
    np.testing.assert_allclose(hmm.initial_distribution(4, np.zeros(4, bool)), 0.25)
    with pytest.raises(ValueError):
        hmm.initial_distribution(4, np.ones(3, bool))


def test_log_emission_floors_eta_and_keeps_the_argmax():
    eta = np.array([[0.0, 0.9, 0.1], [0.5, 0.5, 0.0]])
    log_b = hmm.log_emission(eta, floor=1e-3)
    assert np.all(np.isfinite(log_b))
    assert np.argmax(log_b[0]) == 1
    # Up to the constant K/N, B is the (floored) eta.
    np.testing.assert_allclose(np.exp(log_b).sum(axis=1), 3 / 2)
    assert hmm.log_emission(np.zeros((0, 3))).shape == (0, 3)
    with pytest.raises(ValueError):
        hmm.log_emission(np.array([0.2, 0.8]))
    with pytest.raises(ValueError):
        hmm.log_emission(np.array([[-0.1, 1.1]]))


# -- transitions from simulated sweeps -------------------------------------------------------


def site_build(site, counts):
    k = len(counts)
    return SiteBuild(
        site=site,
        site_hash="test",
        landmark_ids=[lm.id for lm in site.landmarks] if site else [f"L{i}" for i in range(k)],
        landmark_xy=np.zeros((k, 2)),
        transition_counts_cw=np.asarray(counts, np.int64),
        covisible=np.ones((k, k), bool),
        grid_xy=np.array([[0.0, 0.0], [10.0, 0.0]]),
        grid_visible=np.array([[True] * k, [True] + [False] * (k - 1)]),
        grid_step_m=0.5,
        sweeps=1,
    )


def test_simulated_counts_on_the_tiny_site(tiny_site):
    done = []
    counts = hmm.simulate_sweep_counts(
        tiny_site.geometry, 500, np.random.default_rng(3), progress=done.append, batch=128
    )
    assert counts.shape == (4, 4) and counts.dtype == np.int64
    assert sum(done) == 500 and len(done) == 4
    assert counts.sum() > 0
    assert np.trace(counts) == 0  # a sweep meets each landmark once
    same = hmm.simulate_sweep_counts(tiny_site.geometry, 500, np.random.default_rng(3))
    np.testing.assert_array_equal(counts, same)  # reproducible, batching does not matter


def test_ccw_transitions_are_the_transposed_cw_counts(tiny_site):
    geometry = tiny_site.geometry
    cw = hmm.simulate_sweep_counts(geometry, 400, np.random.default_rng(7))
    # The same sweeps (same seed) sorted counter-clockwise meet every pair in reverse.
    ccw = hmm.simulate_sweep_counts(geometry, 400, np.random.default_rng(7), direction="ccw")
    np.testing.assert_array_equal(ccw, cw.T)
    assert not np.array_equal(cw, cw.T)  # the test would be empty for a symmetric site
    build = site_build(tiny_site, cw)
    for smoothing in (0.0, 1.0):
        expected = cw.T + smoothing
        expected = expected / expected.sum(axis=1, keepdims=True)
        np.testing.assert_allclose(build.transitions("ccw", smoothing), expected)


def test_vectorised_visibility_agrees_with_visible_landmarks(tiny_site):
    geometry = tiny_site.geometry
    points = geometry.random_accessible_points(np.random.default_rng(0), 200, margin_m=0.3)
    mask = geometry.visibility_matrix(points, batch=333)
    for p, row in zip(points, mask, strict=True):
        assert np.flatnonzero(row).tolist() == geometry.visible_landmarks(p).tolist()


def test_simulate_rejects_bad_arguments(tiny_site):
    with pytest.raises(ValueError, match="direction"):
        hmm.simulate_sweep_counts(tiny_site.geometry, 10, np.random.default_rng(), direction="up")
    with pytest.raises(ValueError, match="n_sweeps"):
        hmm.simulate_sweep_counts(tiny_site.geometry, -1, np.random.default_rng())


# -- the filter stages -----------------------------------------------------------------------

# Five landmarks round the user, 72 degrees apart; a clockwise sweep meets i then i+1
# (sometimes i+2 when i+1 was not seen). Rows hold ~3,000 counts, as in a real build.
RING = 5
RING_COUNTS = [
    [2500 if j == (i + 1) % RING else 500 if j == (i + 2) % RING else 0 for j in range(RING)]
    for i in range(RING)
]


def identify_artifact(eta, bearings, direction="cw", landmarks=None):
    eta = np.asarray(eta, float)
    observations = [
        {"sequence": n, "key_frame": 10 * n, "t_s": 0.5 * n, "heading_deg": b, "bearing_deg": b}
        for n, b in enumerate(bearings)
    ]
    data = {"observations": observations, "landmarks": landmarks or [f"L{i}" for i in range(RING)]}
    if direction is not None:
        data["direction"] = direction
    return {"identify": Artifact(data=data, arrays={"eta": eta})}


def confident(k, p=0.9):
    row = np.full(RING, (1 - p) / (RING - 1))
    row[k] = p
    return row


def ring_context(prior=None):
    return StageContext(site=None, build=site_build(None, RING_COUNTS), prior=prior)


MISIDENTIFIED = np.array(
    [confident(0), confident(1), [0.02, 0.03, 0.30, 0.05, 0.60], confident(3)]
)  # the third key frame is landmark 2, but identify prefers 4


def test_hmm_corrects_a_misidentification_that_argmax_keeps():
    upstream = identify_artifact(MISIDENTIFIED, [0, 72, 144, 216])
    plain = ArgmaxFilter().run(ring_context(), upstream)
    assert [o["landmark"] for o in plain.data["observations"]] == ["L0", "L1", "L4", "L3"]
    fixed = HmmFilter().run(ring_context(), upstream)
    assert [o["landmark"] for o in fixed.data["observations"]] == ["L0", "L1", "L2", "L3"]
    third = fixed.data["observations"][2]
    assert third["argmax"] == "L4" and third["eta_max"] == pytest.approx(0.6)
    assert third["confidence"] > 0.9


def test_counter_clockwise_sweeps_use_the_transposed_transitions():
    eta = MISIDENTIFIED[::-1]
    upstream = identify_artifact(eta, [216, 144, 72, 0], direction=None)  # derived: ccw
    out = HmmFilter().run(ring_context(), upstream).data
    assert out["direction"] == "ccw"
    assert [o["landmark"] for o in out["observations"]] == ["L3", "L2", "L1", "L0"]


def test_a_fragmented_track_keeps_its_landmark_twice():
    # Landmark 1's track broke in two: two key frames a degree apart, both clearly L1.
    eta = [confident(0), confident(1, 0.7), confident(1, 0.7), confident(2)]
    out = HmmFilter().run(ring_context(), identify_artifact(eta, [0, 72, 73, 144])).data
    assert [o["landmark"] for o in out["observations"]] == ["L0", "L1", "L1", "L2"]
    assert [o["repeat"] for o in out["observations"]] == [False, False, True, False]
    # 72 degrees apart two key frames cannot be one landmark: the third is relabelled.
    eta[3] = confident(3)
    out = HmmFilter().run(ring_context(), identify_artifact(eta, [0, 72, 144, 216])).data
    assert [o["landmark"] for o in out["observations"]] == ["L0", "L1", "L2", "L3"]
    assert not any(o["repeat"] for o in out["observations"])


def test_a_prior_restricts_the_first_landmark():
    eta = [[0.5, 0.0, 0.0, 0.0, 0.5], confident(1, 0.5)]
    # The hand-built grid: only L0 is visible from the cell at (10, 0).
    out = HmmFilter().run(ring_context(Prior(10.0, 0.0, 1.0)), identify_artifact(eta, [0, 72]))
    assert out.data["observations"][0]["landmark"] == "L0"
    assert out.arrays["posterior"][0, 4] == pytest.approx(0.0)


@pytest.mark.parametrize("stage", [HmmFilter, ArgmaxFilter])
def test_stage_output_format(stage):
    upstream = identify_artifact(MISIDENTIFIED, [0, 72, 144, 216])
    out = stage().run(ring_context(), upstream)
    assert set(out.data) == {"direction", "method", "log_prob", "observations"}
    assert out.data["method"] == stage.name and out.data["direction"] == "cw"
    keys = {"index", "landmark", "confidence", "argmax", "eta_max", "repeat"}
    keys |= {"bearing_deg", "t_s", "turn_rate_deg_per_s", "key_frame", "sequence"}
    for n, obs in enumerate(out.data["observations"]):
        assert set(obs) == keys and obs["index"] == n and 0 <= obs["confidence"] <= 1
    json.dumps(out.data, allow_nan=False)
    if stage is HmmFilter:
        assert out.arrays["posterior"].shape == (4, RING)
        assert isinstance(out.data["log_prob"], float)
    else:
        assert out.data["log_prob"] is None


@pytest.mark.parametrize("stage", [HmmFilter, ArgmaxFilter])
def test_no_observations_is_an_empty_sequence(stage):
    upstream = identify_artifact(np.zeros((0, RING)), [])
    out = stage().run(ring_context(), upstream)
    assert out.data["observations"] == []
    json.dumps(out.data, allow_nan=False)


def test_hmm_stage_reports_bad_input_clearly():
    upstream = identify_artifact(MISIDENTIFIED, [0, 72, 144, 216])
    with pytest.raises(InputError, match="build-site"):
        HmmFilter().run(StageContext(site=None), upstream)
    with pytest.raises(InputError, match="smoothing"):
        HmmFilter({"smoothing": 0}).run(ring_context(), upstream)
    bad = identify_artifact(MISIDENTIFIED, [0, 72, 144, 216], landmarks=list("ABCDE"))
    with pytest.raises(InputError, match="do not match"):
        HmmFilter().run(ring_context(), bad)
    with pytest.raises(InputError, match="eta has shape"):
        ArgmaxFilter().run(ring_context(), identify_artifact(MISIDENTIFIED[:2], [0, 72, 144]))


def test_identify_columns_in_another_order_are_matched_by_id():
    order = [4, 3, 2, 1, 0]
    upstream = identify_artifact(
        MISIDENTIFIED[:, order], [0, 72, 144, 216], landmarks=[f"L{i}" for i in order]
    )
    out = HmmFilter().run(ring_context(), upstream).data
    assert [o["landmark"] for o in out["observations"]] == ["L0", "L1", "L2", "L3"]


def test_stages_register_through_the_hook():
    from sweeploc_plugins import filter_argmax, filter_hmm

    registered = []
    filter_hmm.sweeploc_register_stages(registered.append)
    filter_argmax.sweeploc_register_stages(registered.append)
    assert [(s.kind, s.name) for s in registered] == [("filter", "hmm"), ("filter", "argmax")]


@pytest.mark.parametrize(
    "seed, k, n", [(s, k, n) for s in range(6) for k in (3, 5) for n in (1, 2, 5)]
)
def test_repeat_steps_decode_as_the_matrices_they_stand_for(seed, k, n):
    """RepeatSteps (filter=hmm's transitions, never built as N-1 matrices) gives the same
    path, score and posterior as the explicit (1 - r) A + r I per step, zeros included."""
    rng = np.random.default_rng(seed)
    log_pi, _, log_b = random_model(rng, k, n)
    a = rng.random((k, k))
    a[rng.random((k, k)) < 0.3] = 0.0
    a[np.arange(k), rng.integers(k, size=k)] += 0.1  # every row can go somewhere
    a /= a.sum(axis=1, keepdims=True)
    repeat = rng.choice([0.0, 0.5, 0.9, 1.0], size=max(n - 1, 0))
    explicit = (1 - repeat)[:, None, None] * a + repeat[:, None, None] * np.eye(k)
    with np.errstate(divide="ignore"):
        log_explicit = np.log(explicit)
    steps = hmm.RepeatSteps(a, repeat)
    try:
        expected = hmm.forward_backward(log_pi, log_explicit, log_b)
    except ValueError:  # every path impossible: both must say so
        with pytest.raises(ValueError):
            hmm.forward_backward(log_pi, steps, log_b)
        return
    path, score = hmm.viterbi(log_pi, steps, log_b)
    want_path, want_score = hmm.viterbi(log_pi, log_explicit, log_b)
    assert score == pytest.approx(want_score)
    assert path_score(log_pi, log_explicit, log_b, path) == pytest.approx(want_score)
    np.testing.assert_allclose(hmm.forward_backward(log_pi, steps, log_b), expected, atol=1e-12)


def test_repeat_steps_are_checked():
    with pytest.raises(ValueError, match="square"):
        hmm.RepeatSteps(np.ones((2, 3)), np.zeros(1))
    with pytest.raises(ValueError, match="repeat must be"):
        hmm.RepeatSteps(np.eye(2), np.array([1.5]))
    with pytest.raises(ValueError, match="log_A must have shape"):
        hmm.viterbi(np.log([0.5, 0.5]), hmm.RepeatSteps(np.eye(2), np.zeros(3)), np.zeros((2, 2)))
