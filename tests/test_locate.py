"""Locate stages and their shared bearing geometry (paper section 6)."""

import json
import logging
import math

import numpy as np
import pytest
from helpers import TINY_SITE, write_site

from sweeploc_cli.core.stage import Artifact
from sweeploc_cli.errors import InputError
from sweeploc_cli.geometry.triangulation import (
    bearing_gradient_rad,
    bearings_deg,
    compass_error_objective,
    crb_radius_m,
    line_coefficients,
    merge_repeated,
    pair_indices,
    pair_weights,
    pairwise_intersections,
    wrap_deg,
)
from sweeploc_cli.models.site import load_site
from sweeploc_cli.models.site_build import SiteBuild
from sweeploc_cli.sitebuild.tables import quantize_likelihood
from sweeploc_plugins.locate_de import DifferentialEvolutionLocator
from sweeploc_plugins.locate_ga import GeneticLocator
from sweeploc_plugins.locate_joint import JointLocator, candidate_labels, unseen_landmarks
from sweeploc_plugins.locate_mean import MeanIntersectionLocator
from sweeploc_plugins.locate_robust import RobustLocator, RobustParams

LOCATORS = (
    MeanIntersectionLocator,
    GeneticLocator,
    DifferentialEvolutionLocator,
    RobustLocator,
    JointLocator,
)
SLUGS = ("starbucks", "ikea", "kfc", "burgerking", "mcdonalds", "nike", "adidas", "apple")
# Eight boards on the walls of an open 20 x 20 m hall, two per wall, facing inwards.
SQUARE_BOARDS = (
    ((6, 0), 0),
    ((15, 0), 0),
    ((20, 5), 270),
    ((20, 13), 270),
    ((14, 20), 180),
    ((4, 20), 180),
    ((0, 16), 90),
    ((0, 8), 90),
)


def make_build(site, step_m=0.5, soft=True) -> SiteBuild:
    """A SiteBuild by hand: accessible grid, per-cell visibility, co-visibility; soft: with
    the detection likelihoods build-site stores (else 1 wherever a board is in view)."""
    geometry = site.geometry
    minx, miny, maxx, maxy = site.accessible_area.bounds
    gx, gy = np.meshgrid(
        np.arange(minx + step_m / 2, maxx, step_m), np.arange(miny + step_m / 2, maxy, step_m)
    )
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    grid = grid[geometry.is_accessible(grid)]
    k = len(site.landmarks)
    visible = np.zeros((len(grid), k), bool)
    for c, xy in enumerate(grid):
        visible[c, geometry.visible_landmarks(xy)] = True
    likelihood = None
    if soft:
        likelihood = quantize_likelihood(geometry.detection_likelihood(grid))
        visible = likelihood > 0
    covisible = (visible.T.astype(int) @ visible.astype(int)) > 0
    return SiteBuild(
        site=site,
        site_hash="test",
        landmark_ids=[lm.id for lm in site.landmarks],
        landmark_xy=geometry.landmark_xy.copy(),
        transition_counts_cw=np.zeros((k, k), np.int64),
        covisible=covisible,
        grid_xy=grid,
        grid_visible=visible,
        grid_step_m=step_m,
        sweeps=0,
        grid_likelihood=likelihood,
    )


@pytest.fixture(scope="module")
def tiny():
    site = load_site(TINY_SITE)
    return site, make_build(site)


@pytest.fixture(scope="module")
def square(tmp_path_factory):
    raw = {
        "schema": "sweeploc.site",
        "schema_version": 1,
        "name": "square",
        "ceiling_height_m": 4.0,
        "boundary": [[0, 0], [20, 0], [20, 20], [0, 20]],
        "obstacles": [],
        "landmarks": [
            {
                "id": f"b{n}",
                "xy_m": list(xy),
                "facing_deg": facing,
                "width_m": 1.5,
                "height_m": 0.8,
                "elevation_m": 2.5,
                "logo": {"source": "simple-icons", "slug": SLUGS[n]},
            }
            for n, (xy, facing) in enumerate(SQUARE_BOARDS)
        ],
    }
    site = load_site(write_site(tmp_path_factory.mktemp("square") / "square", raw))
    return site, make_build(site)


def observe(build, truth, ids, bias=0.0, noise=0.0, rng=None, point_at=None):
    """Observations of `ids` from `truth`; point_at {id: other id} mis-identifies a landmark."""
    point_at = point_at or {}
    observations = []
    for n, landmark in enumerate(ids):
        target = build.landmark_xy[build.index_of(point_at.get(landmark, landmark))]
        bearing = bearings_deg(np.asarray(truth, float), target[None])[0] + bias
        if noise:
            bearing += rng.normal(0.0, noise)
        observations.append(
            {"landmark": landmark, "bearing_deg": float(bearing), "t_s": 0.5 * n, "confidence": 0.9}
        )
    return observations


def error_m(result, truth) -> float:
    return float(np.hypot(*(np.asarray(result["xy_m"]) - truth)))


# -- geometry -----------------------------------------------------------------------------------


def test_wrap_deg_is_half_open():
    assert wrap_deg([180, -180, 190, 359, 0, -190]).tolist() == [-180, -180, -170, -1, 0, 170]


def test_bearings_are_clockwise_from_north():
    landmarks = np.array([[0, 5], [5, 0], [0, -5], [-5, 0]], float)
    assert wrap_deg(bearings_deg([0, 0], landmarks)).tolist() == [0, 90, -180, -90]
    assert bearings_deg(np.zeros((3, 2)), landmarks).shape == (3, 4)


def test_bearing_gradient_matches_finite_differences():
    xy, landmarks, h = np.array([3.0, 2.0]), np.array([[7.0, 9.0], [-2.0, 4.0]]), 1e-6
    numeric = np.stack(
        [
            (bearings_deg(xy + [h, 0], landmarks) - bearings_deg(xy - [h, 0], landmarks)) / 2 / h,
            (bearings_deg(xy + [0, h], landmarks) - bearings_deg(xy - [0, h], landmarks)) / 2 / h,
        ],
        axis=1,
    )
    assert np.allclose(np.degrees(bearing_gradient_rad(xy, landmarks)), numeric, atol=1e-5)


def test_line_coefficients_pass_through_the_landmark_along_the_bearing():
    z, theta = np.array([[3.0, 4.0]]), np.array([30.0])
    a, b, c = line_coefficients(z, theta)
    assert a[0] * 3 + b[0] * 4 + c[0] == pytest.approx(0)
    # The direction (-B, A) is the bearing's unit vector (sin, cos).
    assert (-b[0], a[0]) == pytest.approx((math.sin(math.radians(30)), math.cos(math.radians(30))))


def test_intersection_hand_examples():
    # Landmarks north (0, 10) and east (10, 0) seen from the origin: bearings 0 and 90.
    xy, valid = pairwise_intersections([[0, 10], [10, 0]], [0.0, 90.0])
    assert valid.tolist() == [True]
    assert xy[0] == pytest.approx([0, 0], abs=1e-12)
    # z1 = (0, 0) at bearing 315 and z2 = (4, 0) at bearing 45 (seen from (2, -2)).
    # Eq. 21-22: A = cos, B = -sin: A1 = B1 = r, C1 = 0; A2 = r, B2 = -r, C2 = -4r, r = sqrt(2)/2.
    # Eq. 23: den = A1 B2 - B1 A2 = -1; x = (B1 C2 - C1 B2) / den = (-2) / (-1) = 2;
    # y = (C1 A2 - A1 C2) / den = 2 / (-1) = -2.
    xy, valid = pairwise_intersections([[0, 0], [4, 0]], [315.0, 45.0])
    assert valid.tolist() == [True]
    assert xy[0] == pytest.approx([2, -2], abs=1e-12)


def test_near_parallel_pairs_are_invalid_and_population_axes_broadcast():
    landmarks = np.array([[0, 10], [10, 0], [5, 10]], float)
    bearings = np.array([[0.0, 90.0, 0.5], [10.0, 80.0, 40.0]])  # (2 members, 3 landmarks)
    xy, valid = pairwise_intersections(landmarks, bearings)
    assert xy.shape == (2, 3, 2) and valid.shape == (2, 3)
    # Pairs (0, 1), (0, 2), (1, 2): bearings 0 and 0.5 cross at half a degree.
    assert valid[0].tolist() == [True, False, True]
    assert valid[1].all() and np.isfinite(xy).all()


def test_pair_weights_follow_eq_27():
    landmarks = np.array([[0, 0], [3, 4], [0, 10]], float)
    covisible = np.array([[1, 1, 0], [1, 1, 1], [0, 1, 1]], bool)
    i, j = pair_indices(3)
    assert list(zip(i.tolist(), j.tolist(), strict=True)) == [(0, 1), (0, 2), (1, 2)]
    assert pair_weights(landmarks, covisible) == pytest.approx([1 / 25, 0.0, 1 / 45])


def test_merge_repeated_uses_a_weighted_circular_mean():
    ids, group, merged = merge_repeated(
        ["a", "b", "a", "c", "c"], [359.0, 20.0, 3.0, 10.0, 40.0], [1.0, 1.0, 1.0, 3.0, 1.0]
    )
    assert ids == ["a", "b", "c"]
    assert group.tolist() == [0, 1, 0, 2, 2]
    assert merged[0] == pytest.approx(1.0, abs=1e-9)
    assert merged[1] == pytest.approx(20.0)
    assert 10.0 < merged[2] < 25.0  # pulled towards the confident sighting


def test_objective_is_eq_28_and_vectorised():
    landmarks = np.array([[0, 10], [10, 0], [10, 10], [0, 0]], float)
    truth = np.array([4.0, 3.0])
    bearings = bearings_deg(truth, landmarks)
    weights = np.array([1.0, 0.5, 2.0, 1.0, 0.0, 1.0])
    rng = np.random.default_rng(0)
    errors = np.vstack([np.zeros(4), rng.normal(0, 5, (3, 4))])
    cost, centre = compass_error_objective(errors, landmarks, bearings, weights, 0.01, 1e4)
    assert cost.shape == (4,) and cost[0] == pytest.approx(0, abs=1e-18)
    assert centre[0] == pytest.approx(truth)
    # Member 1 by an explicit loop over pairs.
    e = errors[1]
    xy, valid = pairwise_intersections(landmarks, bearings - e)
    assert valid.all()
    x_hat = np.sum(weights[:, None] * xy, axis=0) / weights.sum()
    expected = sum(np.sum((p - x_hat) ** 2) for p in xy) + 0.01 * np.sum(e**2)
    assert cost[1] == pytest.approx(expected)
    assert centre[1] == pytest.approx(x_hat)


def test_crb_is_positive_finite_and_shrinks_with_more_landmarks():
    landmarks = np.array([[0, 10], [10, 0], [10, 10], [0, 0]], float)
    xy = np.array([4.0, 3.0])
    values = [crb_radius_m(xy, landmarks[:n], 4.0, 10.0) for n in (2, 3, 4)]
    assert all(0 < v < math.inf for v in values)
    assert values[0] > values[1] > values[2]
    # A free bias costs information; one landmark alone does not fix a position.
    assert crb_radius_m(xy, landmarks, 4.0, 10.0) > crb_radius_m(xy, landmarks, 4.0)
    assert crb_radius_m(xy, landmarks[:1], 4.0, 10.0) == math.inf


# -- robust -------------------------------------------------------------------------------------


def test_robust_recovers_position_and_bias_from_exact_bearings(square):
    site, build = square
    truth = np.array([7.3, 11.6])
    ids = ["b0", "b1", "b2", "b3", "b4", "b6"]
    # Exact bearings: tell the locator its noise is small so the bias prior does not pull.
    locator = RobustLocator({"sigma_deg": 0.2})
    result = locator.locate(site, build, observe(build, truth, ids, bias=10.0))
    assert result["success"] and result["method"] == "robust"
    assert error_m(result, truth) < 0.05
    assert result["compass_bias_deg"] == pytest.approx(10.0, abs=0.1)
    assert all(lm["inlier"] for lm in result["landmarks"])
    assert all(abs(lm["residual_deg"]) < 0.1 for lm in result["landmarks"])
    assert 0 < result["crb_m"] < result["uncertainty_m"] * 1.01


def test_robust_rejects_a_misidentified_landmark_under_noise(square):
    site, build = square
    truth = np.array([12.2, 8.4])
    ids = ["b0", "b1", "b2", "b3", "b4", "b5", "b7"]
    rng = np.random.default_rng(3)
    # The board labelled b4 is really b6: its bearing points at the wrong board.
    observations = observe(build, truth, ids, 10.0, 2.0, rng, point_at={"b4": "b6"})
    result = RobustLocator({"sigma_deg": 2.0}).locate(site, build, observations)
    assert result["success"]
    assert error_m(result, truth) < 1.0
    assert result["compass_bias_deg"] == pytest.approx(10.0, abs=4.0)
    inlier = {lm["id"]: lm["inlier"] for lm in result["landmarks"]}
    assert inlier.pop("b4") is False
    assert all(inlier.values())
    # The plain mean is dragged away by the wrong bearing.
    mean = MeanIntersectionLocator().locate(site, build, observations)
    assert error_m(mean, truth) > 2 * error_m(result, truth)


def test_robust_with_two_landmarks_stays_sensible(tiny):
    site, build = tiny
    truth = np.array([4.5, 2.0])
    result = RobustLocator().locate(site, build, observe(build, truth, ["north", "east"]))
    assert result["success"]
    # Bearings alone leave a circle of positions; the bias prior picks the zero-bias one.
    assert error_m(result, truth) < 0.3
    assert abs(result["compass_bias_deg"]) < 1.0


def test_robust_fails_without_two_consistent_landmarks(tiny):
    site, build = tiny
    observations = observe(build, [3.0, 2.0], ["north", "south"])
    observations[1]["bearing_deg"] = observations[0]["bearing_deg"] + 1.0  # impossible pair
    result = RobustLocator().locate(site, build, observations)
    assert result["success"] is False
    assert "consistent landmarks" in result["reason"]


def test_robust_beats_ga_by_30_percent(square):
    """A sweep sees the nearest boards in sight; the compass has a bias and noise (as in sim).

    48 sweeps: with 24, one sweep with poor geometry decided the ratio (0.67 with hard
    visibility, 0.71 with soft; 0.63 for both over 96)."""
    site, build = square
    rng = np.random.default_rng(20)
    robust, ga = RobustLocator(), GeneticLocator()
    errors = {"robust": [], "ga": []}
    for _ in range(48):
        truth = rng.uniform(1.0, 19.0, 2)
        seen = site.geometry.visible_landmarks(truth)
        nearest = seen[np.argsort(np.hypot(*(build.landmark_xy[seen] - truth).T))][:5]
        ids = [build.landmark_ids[k] for k in nearest]
        observations = observe(build, truth, ids, rng.normal(0.0, 8.0), 3.0, rng)
        errors["robust"].append(error_m(robust.locate(site, build, observations), truth))
        errors["ga"].append(error_m(ga.locate(site, build, observations), truth))
    assert np.mean(errors["robust"]) < 0.7 * np.mean(errors["ga"])


# -- the paper's locators -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "locator", [MeanIntersectionLocator, GeneticLocator, DifferentialEvolutionLocator]
)
def test_paper_locators_find_the_truth_from_exact_bearings(tiny, locator):
    site, build = tiny
    truth = np.array([3.0, 2.5])
    result = locator().locate(site, build, observe(build, truth, ["north", "east", "south"]))
    assert result["success"] and result["method"] == locator.name
    assert error_m(result, truth) < 0.05
    assert len(result["intersections"]) == 3


@pytest.mark.parametrize("locator", [GeneticLocator, DifferentialEvolutionLocator])
def test_ga_and_de_are_deterministic_and_correct_the_compass(square, locator):
    site, build = square
    truth = np.array([9.0, 6.0])
    rng = np.random.default_rng(5)
    observations = observe(build, truth, ["b0", "b1", "b2", "b3", "b5"], 0.0, 4.0, rng)
    first = locator({"seed": 7}).locate(site, build, observations)
    second = locator({"seed": 7}).locate(site, build, observations)
    assert first == second
    errors = first["compass_errors_deg"]
    assert set(errors) == {"b0", "b1", "b2", "b3", "b5"}
    assert max(abs(e) for e in errors.values()) <= 30.0
    assert first["compass_bias_deg"] == pytest.approx(np.mean(list(errors.values())), abs=1e-3)
    # The corrected intersections agree better than the raw ones do.
    raw = MeanIntersectionLocator().locate(site, build, observations)
    spread = lambda r: np.ptp([i["xy_m"] for i in r["intersections"]], axis=0).max()  # noqa: E731
    assert spread(first) < spread(raw)


@pytest.mark.parametrize(
    "locator", [MeanIntersectionLocator, GeneticLocator, DifferentialEvolutionLocator]
)
def test_estimates_stay_on_the_accessible_floor(tiny, locator):
    site, build = tiny
    # Bearings as seen from inside the pillar (6, 5), which nobody can stand in.
    observations = observe(build, [6.0, 5.0], ["north", "south", "east"])
    result = locator().locate(site, build, observations)
    assert result["success"]
    assert site.geometry.is_accessible(np.array(result["xy_m"]))
    assert error_m(result, [6.0, 5.0]) < 1.0


# -- the contract shared by all locators ---------------------------------------------------------


@pytest.mark.parametrize("locator", LOCATORS)
def test_fewer_than_two_usable_landmarks_is_a_failure_not_an_exception(tiny, locator, caplog):
    site, build = tiny
    observations = observe(build, [3.0, 2.0], ["north"])
    observations.append({"landmark": "nowhere", "bearing_deg": 12.0, "t_s": 2.0, "confidence": 1})
    with caplog.at_level(logging.WARNING):
        result = locator().locate(site, build, observations)
    assert result["success"] is False
    assert result["reason"] == "fewer than 2 usable landmarks (got 1)"
    assert result["xy_m"] is None and result["method"] == locator.name
    assert "nowhere" in caplog.text
    json.dumps(result, allow_nan=False)


@pytest.mark.parametrize("locator", LOCATORS)
def test_result_contract(tiny, locator):
    site, build = tiny
    truth = np.array([2.5, 3.0])
    observations = observe(build, truth, ["north", "east", "south", "north"], bias=3.0)
    observations.insert(1, {"landmark": "ghost", "bearing_deg": 50.0, "t_s": 0.1})
    result = locator().locate(site, build, observations)
    text = json.dumps(result, allow_nan=False)
    own = {"key_frame_labels"} if locator is JointLocator else set()
    assert set(json.loads(text)) == {
        "success", "reason", "xy_m", "uncertainty_m", "covariance_m2", "regions", "crb_m",
        "compass_bias_deg", "compass_errors_deg", "compass_model", "landmarks", "intersections",
        "method", "low_confidence", "low_confidence_reason", *own,
    }  # fmt: skip
    assert result["success"] and result["reason"] is None
    assert isinstance(result["low_confidence"], bool)
    assert [lm["id"] for lm in result["landmarks"]] == ["north", "east", "south"]  # merged
    assert set(result["landmarks"][0]) == {
        "id", "bearing_deg", "residual_deg", "inlier", "t_s", "confidence",
    }  # fmt: skip
    cov = np.array(result["covariance_m2"])
    assert cov.shape == (2, 2) and np.allclose(cov, cov.T)
    assert result["uncertainty_m"] == pytest.approx(math.sqrt(np.trace(cov)), abs=1e-3)
    assert result["crb_m"] > 0
    for item in result["intersections"]:
        assert len(item["pair"]) == 2 and len(item["xy_m"]) == 2 and item["weight"] >= 0
    if locator is MeanIntersectionLocator:
        assert result["compass_bias_deg"] is None and result["compass_errors_deg"] is None


def test_stage_runs_through_context_and_registers_by_hook(tiny):
    from sweeploc_cli.core.context import StageContext
    from sweeploc_plugins import locate_robust

    site, build = tiny
    upstream = {
        "filter": Artifact(
            data={"observations": observe(build, [3, 2], ["north", "east", "south"])}
        )
    }
    artifact = RobustLocator().run(StageContext(site=site, build=build), upstream)
    assert isinstance(artifact, Artifact) and artifact.data["success"]
    registered = []
    locate_robust.sweeploc_register_stages(registered.append)
    assert registered == [RobustLocator] and RobustLocator.kind == "locate"


def test_malformed_observation_is_a_clear_error(tiny):
    site, build = tiny
    with pytest.raises(InputError, match="bearing_deg"):
        RobustLocator().locate(site, build, [{"landmark": "north", "bearing_deg": "north"}])


def test_robust_keeps_to_the_prior_disk(square):
    from sweeploc_cli.core.context import Prior

    site, build = square
    truth = np.array([7.3, 11.6])
    observations = observe(build, truth, ["b0", "b1", "b2", "b3", "b4", "b6"], bias=5.0)
    near = RobustLocator().locate(site, build, observations, Prior(7.0, 12.0, 3.0))
    assert near["success"] and error_m(near, truth) < 0.1
    # A wrong prior: no cell in its disk fits two bearings, so the query is not localized
    # rather than placed where the bearings say the user is not.
    far = RobustLocator().locate(site, build, observations, Prior(17.0, 3.0, 1.5))
    assert not far["success"] and "consistent landmarks" in far["reason"]


def test_region_bounds_are_the_gaussian_or_student_t_quantiles():
    from sweeploc_cli.geometry.regions import region_d2

    assert region_d2(0.68) == pytest.approx(2.2789, abs=1e-4)
    assert region_d2(0.95) == pytest.approx(5.9915, abs=1e-4)
    assert region_d2(0.95, 1e6) == pytest.approx(region_d2(0.95), rel=1e-4)  # t -> Gaussian
    assert region_d2(0.95, 2.0) == pytest.approx(2 * (0.05**-1 - 1))  # F(2, 2) by hand
    assert region_d2(0.95, 0.6) > region_d2(0.95, 3.0) > region_d2(0.95)  # fewer dof: wider
    with pytest.raises(ValueError):
        region_d2(1.0)
    with pytest.raises(ValueError):
        region_d2(0.5, 0.0)


def test_robust_states_wider_regions_for_fixes_on_fewer_landmarks(tiny):
    site, build = tiny
    truth = np.array([2.5, 3.0])
    three = RobustLocator().locate(site, build, observe(build, truth, ["north", "east", "south"]))
    two = RobustLocator().locate(site, build, observe(build, truth, ["north", "east"]))
    prior_dof = RobustParams.from_conf(RobustLocator().conf).region_prior_dof
    assert three["regions"]["dof"] == pytest.approx(prior_dof + 1)
    assert two["regions"]["dof"] == pytest.approx(prior_dof)
    assert two["regions"]["95"]["d2"] > three["regions"]["95"]["d2"] > 5.99
    assert MeanIntersectionLocator().locate(site, build, observe(build, truth, ["north", "east",
                                            "south"]))["regions"]["dof"] is None  # fmt: skip


def test_a_fix_on_two_landmarks_or_with_a_wide_region_is_marked_low_confidence(tiny):
    from sweeploc_cli.stagekit.location_record import regions, with_confidence

    site, build = tiny
    truth = np.array([2.5, 3.0])
    two = RobustLocator().locate(site, build, observe(build, truth, ["north", "east"]))
    assert two["low_confidence"] is True and "two landmarks only" in two["low_confidence_reason"]
    sure = {"id": "a", "inlier": True}
    tight = {"success": True, "landmarks": [sure] * 4, "covariance_m2": [[0.2, 0.0], [0.0, 0.1]],
             "regions": regions(6.0)}  # fmt: skip
    assert with_confidence(tight)["low_confidence"] is False  # 95% reach 1.9 m
    wide = with_confidence({**tight, "covariance_m2": [[9.0, 0.0], [0.0, 1.0]]})
    assert wide["low_confidence"] is True and "95% region reaches" in wide["low_confidence_reason"]
    heavy = with_confidence({**tight, "regions": regions(0.6)})  # the same ellipse, heavy tails
    assert heavy["low_confidence"] is True
    failed = RobustLocator().locate(site, build, observe(build, truth, ["north"]))
    assert failed["low_confidence"] is None and failed["low_confidence_reason"] is None


def test_a_fix_on_three_landmarks_and_a_fitted_bias_is_marked_low_confidence(tiny):
    """Three bearings fix x, y and the compass bias exactly, so nothing checks them (issue 17:
    such fixes had median errors of 8-20 m); without a fitted bias three do cross-check."""
    from sweeploc_cli.stagekit.location_record import regions, with_confidence

    site, build = tiny
    truth = np.array([2.5, 3.0])
    three = RobustLocator().locate(site, build, observe(build, truth, ["north", "east", "south"]))
    assert three["compass_bias_deg"] is not None
    assert three["low_confidence"] is True and "three landmarks" in three["low_confidence_reason"]
    tight = {"success": True, "landmarks": [{"id": "a", "inlier": True}] * 3,
             "covariance_m2": [[0.2, 0.0], [0.0, 0.1]], "regions": regions(6.0)}  # fmt: skip
    assert with_confidence(tight)["low_confidence"] is False
    assert with_confidence({**tight, "compass_bias_deg": 1.5})["low_confidence"] is True


def test_a_fix_that_rests_on_a_label_the_filter_doubts_is_marked_low_confidence(square):
    """Issue 17: four bearings, one of them 10 degrees off. When the filter gives that label
    30%, dropping it moves the estimate outside its own 95% region, so the fix says so; the
    same bearings with a sure label are taken as they are."""
    site, build = square
    truth = np.array([10.0, 10.0])
    observations = observe(build, truth, ["b4", "b5", "b3", "b7"], bias=3.0)
    observations[3]["bearing_deg"] += 10.0
    for observation in observations:
        observation["confidence"] = 0.95
    sure = RobustLocator().locate(site, build, observations)
    assert sure["success"] and sure["low_confidence"] is False
    observations[3]["confidence"] = 0.3
    doubted = RobustLocator().locate(site, build, observations)
    assert doubted["low_confidence"] is True
    assert doubted["low_confidence_reason"].startswith(
        "it rests on b7, which the filter names with only 30% confidence"
    )
    assert doubted["xy_m"] == sure["xy_m"]  # the check states doubt; it does not move the fix


def test_robust_fits_the_compass_drift_and_heading_error(square):
    """Bearings with a bias, a drift of 0.8 deg/s and a once-per-turn heading error: the
    compass terms recover them and the position; a bias alone cannot. (Near a corner: from the
    hall's centre, where every board is about as far, a shift of the position changes the
    bearings by a once-per-turn sinusoid too, and only the priors tell the two apart.)"""
    site, build = square
    truth = np.array([14.0, 5.0])
    ids = ["b0", "b1", "b2", "b3", "b4", "b5", "b6", "b7"]
    observations = observe(build, truth, ids)
    for n, observation in enumerate(observations):
        t, bearing = 0.9 * n, observation["bearing_deg"]
        rad = np.radians(bearing)
        observation["t_s"] = t
        observation["bearing_deg"] = (
            bearing + 6.0 + 0.8 * (t - 3.15) + 2.5 * np.sin(rad) - 1.5 * np.cos(rad)
        )
    # Exact bearings: wide priors, so that they do not pull the terms towards 0.
    wide = {"sigma_deg": 0.3, "drift_prior_deg_per_s": 5.0, "heading_error_prior_deg": 20.0}
    fitted = RobustLocator(wide).locate(site, build, observations)
    model = fitted["compass_model"]
    assert error_m(fitted, truth) < 0.05
    assert model["bias_deg"] == pytest.approx(6.0, abs=0.2)
    assert model["t_ref_s"] == pytest.approx(3.15)
    assert model["drift_deg_per_s"] == pytest.approx(0.8, abs=0.1)
    assert model["heading_sin_deg"] == pytest.approx(2.5, abs=0.3)
    assert model["heading_cos_deg"] == pytest.approx(-1.5, abs=0.3)
    bias_only = {"sigma_deg": 0.3, "drift_prior_deg_per_s": 0, "heading_error_prior_deg": 0}
    plain = RobustLocator(bias_only).locate(site, build, observations)
    assert plain["compass_model"]["drift_deg_per_s"] is None
    assert error_m(plain, truth) > 5 * error_m(fitted, truth)


def test_compass_terms_design_and_prior_weights():
    from sweeploc_cli.stagekit.compass_terms import CompassModel, CompassPriors

    priors = CompassPriors(10.0, 0.5, 2.0, 0.1)
    design = priors.design([-1.0, 2.0], [90.0, 0.0], [40.0, -10.0])
    assert design == pytest.approx(np.array([[1, -1, 1, 0, 40], [1, 2, 0, 1, -10]]), abs=1e-12)
    assert priors.scales(4.0) == pytest.approx([0.4, 8.0, 2.0, 2.0, 40.0])
    model = CompassModel(np.array([3.0, 0.5, 1.0, -2.0, 0.05]), 1.0, priors)
    assert model.at([3.0], [90.0], [20.0]) == pytest.approx([3.0 + 1.0 + 1.0 + 1.0])
    assert model.record()["time_offset_s"] == pytest.approx(0.05)
    bias = CompassPriors(10.0)
    assert bias.count == 1 and bias.design([5.0], [30.0], [50.0]).shape == (1, 1)
    record = CompassModel.bias_only(-2.0, 0.5, bias).record()
    assert record == {"bias_deg": -2.0, "t_ref_s": 0.5, "drift_deg_per_s": None,
                      "heading_sin_deg": None, "heading_cos_deg": None,
                      "time_offset_s": None}  # fmt: skip


def test_robust_fits_the_heading_logs_clock_offset(square):
    """A heading log 80 ms early on a hand sweep that speeds up and slows down: each bearing is
    off by the turn rate then times 0.08 s (0 to 4 degrees), which no bias or drift matches.
    The clock offset term recovers the 80 ms and the position; without it the fix is off."""
    site, build = square
    truth = np.array([14.0, 5.0])
    ids = ["b0", "b1", "b2", "b3", "b4", "b5", "b6", "b7"]
    observations = observe(build, truth, ids)
    for n, observation in enumerate(observations):
        t = 7.0 * (n + 0.5) / len(ids)
        rate = 50.0 * np.sin(np.pi * t / 7.0) ** 2  # deg/s: still, fast, still
        observation["t_s"], observation["turn_rate_deg_per_s"] = t, rate
        observation["bearing_deg"] += 5.0 + rate * 0.08
    fitted = RobustLocator({"sigma_deg": 0.3}).locate(site, build, observations)
    assert fitted["compass_model"]["time_offset_s"] == pytest.approx(0.08, abs=0.01)
    assert error_m(fitted, truth) < 0.05
    blind = RobustLocator({"sigma_deg": 0.3, "time_offset_prior_s": 0}).locate(
        site, build, observations
    )
    assert blind["compass_model"]["time_offset_s"] is None
    assert error_m(blind, truth) > 5 * error_m(fitted, truth)


def test_the_floor_cuts_the_stated_uncertainty(tiny):
    """A Gaussian wider than the room: the part beyond the walls is dropped, so what the fix
    states shrinks to what the floor allows (the tiny site is 12 x 10 m)."""
    from sweeploc_cli.stagekit.floor import floor_cut_covariance

    site, _ = tiny
    wide = np.diag([100.0, 4.0])  # 10 m along x: most of it outside the room
    cut = floor_cut_covariance(site, [6.0, 5.0], wide)
    assert cut[0, 0] < 0.2 * wide[0, 0]  # about 12^2 / 12 = 12 for a uniform spread
    assert cut[1, 1] == pytest.approx(wide[1, 1], rel=0.25)  # +-2 m fits in the 10 m
    small = np.diag([0.01, 0.01])
    assert floor_cut_covariance(site, [3.0, 7.0], small) == pytest.approx(small, abs=0.002)
    assert np.array_equal(floor_cut_covariance(site, [6.0, 5.0], wide), cut)  # seeded


def test_robust_keeps_boards_seen_at_grazing_angles(square):
    """0.6 m from the south wall, its two boards are seen 81 and 83 degrees off their normals
    (issue 17). A hard cut-off makes one an outlier and moves the fix; the detection
    likelihood (0.40 and 0.28 here) only costs them a little."""
    site, soft = square
    truth = np.array([10.0, 0.6])
    likelihood = site.geometry.detection_likelihood(truth[None])[0]
    assert 0.2 < likelihood[1] < likelihood[0] < 0.5 and likelihood[2:].min() == 1.0
    observations = observe(soft, truth, ["b0", "b1", "b7", "b2"], bias=5.0)
    result = RobustLocator().locate(site, soft, observations)
    assert all(lm["inlier"] for lm in result["landmarks"])
    assert error_m(result, truth) < 0.05
    hard = RobustLocator().locate(site, make_build(site, soft=False), observations)
    assert not all(lm["inlier"] for lm in hard["landmarks"]) and error_m(hard, truth) > 0.2


# -- locate=joint: labels chosen with the position ----------------------------------------------


def eta_rows(build, rows: list[dict[str, float]], spread: float = 0.0) -> np.ndarray:
    """identify's eta in build order: each row's named probabilities, `spread` shared by the
    other landmarks."""
    eta = np.zeros((len(rows), len(build.landmark_ids)))
    for n, row in enumerate(rows):
        rest = [k for k, lm in enumerate(build.landmark_ids) if lm not in row]
        eta[n, rest] = spread / max(len(rest), 1)
        for landmark, p in row.items():
            eta[n, build.index_of(landmark)] = p
    return eta


def test_joint_takes_the_runner_up_label_the_geometry_needs(square):
    site, build = square
    truth = np.array([12.2, 8.4])
    ids = ["b0", "b1", "b2", "b3", "b4", "b5", "b7"]
    # identify's best guess for the fifth board is b4, but the board is b6 (its second guess).
    observations = observe(build, truth, ids, 6.0, 1.0, np.random.default_rng(4), {"b4": "b6"})
    eta = eta_rows(build, [{lm: 0.9} for lm in ids], 0.1)
    eta[4] = eta_rows(build, [{"b4": 0.6, "b6": 0.35}], 0.05)[0]
    joint = JointLocator({"sigma_deg": 2.0}).locate(site, build, observations, probabilities=eta)
    assert joint["key_frame_labels"] == ["b0", "b1", "b2", "b3", "b6", "b5", "b7"]
    assert all(lm["inlier"] for lm in joint["landmarks"]) and len(joint["landmarks"]) == 7
    assert error_m(joint, truth) < 0.5
    # robust, given the top labels, can only drop the board: one landmark less to fit.
    robust = RobustLocator({"sigma_deg": 2.0}).locate(site, build, observations)
    assert sum(lm["inlier"] for lm in robust["landmarks"]) == 6


def test_joint_never_uses_a_label_identify_rules_out(square):
    site, build = square
    truth = np.array([7.3, 11.6])
    ids = ["b0", "b2", "b4", "b6"]
    observations = observe(build, truth, ids, bias=4.0)
    # A board right where b1 would be, that identify is sure is b3 (b1 gets 0.14%): not b1.
    observations.insert(2, observe(build, truth, ["b1"], bias=4.0)[0])
    eta = eta_rows(build, [{lm: 0.9} for lm in ids], 0.1)
    eta = np.insert(eta, 2, eta_rows(build, [{"b3": 0.99}], 0.01)[0], axis=0)
    result = JointLocator().locate(site, build, observations, probabilities=eta)
    assert result["key_frame_labels"] == ["b0", "b2", None, "b4", "b6"]
    assert error_m(result, truth) < 0.1
    assert [(lm["id"], lm["inlier"]) for lm in result["landmarks"]][-1] == ("b3", False)


def test_joint_counts_a_fragmented_track_once_and_a_board_at_one_bearing(square):
    site, build = square
    truth = np.array([10.0, 9.0])
    ids = ["b0", "b2", "b2", "b4", "b6"]
    observations = observe(build, truth, ids, bias=-3.0)
    observations[2]["bearing_deg"] += 1.5  # the same board's track, broken in two
    # A last sighting 11 degrees past b6 that looks like b6: b6 is the earlier sighting's,
    # and one board cannot be at two bearings, so this one is an outlier.
    extra = observe(build, truth, ["b6"], bias=-3.0)[0]
    observations.append({**extra, "bearing_deg": extra["bearing_deg"] + 11.0, "t_s": 3.0})
    eta = eta_rows(build, [{lm: 0.9} for lm in [*ids, "b6"]], 0.1)
    result = JointLocator().locate(site, build, observations, probabilities=eta)
    assert result["key_frame_labels"] == ["b0", "b2", "b2", "b4", "b6", None]
    assert [lm["id"] for lm in result["landmarks"]] == ["b0", "b2", "b4", "b6"]
    assert all(lm["inlier"] for lm in result["landmarks"]) and error_m(result, truth) < 0.1
    bearing = {lm["id"]: lm["bearing_deg"] for lm in result["landmarks"]}
    assert bearing["b2"] == pytest.approx(observations[1]["bearing_deg"] + 0.75, abs=0.01)


def test_a_cell_pays_for_boards_it_would_have_seen_and_no_sighting_is(square):
    site, build = square
    truth = np.array([10.0, 9.0])
    ids = ["b0", "b1", "b2", "b3"]  # a sweep from 204 back to 68 degrees
    observations = observe(build, truth, ids)
    params = RobustParams.from_conf(RobustLocator().conf)
    cand = candidate_labels(eta_rows(build, [{lm: 1.0} for lm in ids]), observations, params, 4)
    unseen = unseen_landmarks(build, cand, 0.8)
    cell = np.array([int(np.argmin(np.hypot(*(build.grid_xy - truth).T)))])

    def cost(missing: str) -> float:
        seen = np.array([[build.index_of(lm) if lm != missing else -1 for lm in ids]])
        return float(unseen.at(cell, build.grid_xy[cell], np.zeros(1), seen)[0])

    assert cost("") == 0  # every board was seen; b4 to b7 lie outside the swept arc
    v = build.likelihood_table()[cell[0], build.index_of("b2")] / 255
    assert v > 0.5 and cost("b2") == pytest.approx(-2 * np.log(1 - 0.8 * v), rel=1e-5)
    assert cost("b3") == 0  # at the arc's end: the sweep may have stopped just short of it


def test_joint_reads_identify_eta_through_the_pipeline(tiny):
    from sweeploc_cli.core.context import StageContext

    site, build = tiny
    observations = observe(build, [3, 2], ["north", "east", "south"])
    order = list(reversed(build.landmark_ids))  # identify's columns need not be the build's
    eta = eta_rows(build, [{lm: 0.9} for lm in ("north", "east", "south")], 0.1)
    upstream = {
        "identify": Artifact(
            data={"landmarks": order, "observations": observations},
            arrays={"eta": eta[:, [build.index_of(lm) for lm in order]]},
        ),
        "filter": Artifact(data={"observations": observations}),
    }
    artifact = JointLocator().run(StageContext(site=site, build=build), upstream)
    assert artifact.data["success"] and artifact.data["method"] == "joint"
    assert artifact.data["key_frame_labels"] == ["north", "east", "south"]


def test_the_visibility_dilation_is_the_neighbourhood_maximum_for_any_landmark_count():
    from types import SimpleNamespace

    from sweeploc_cli.models.site_build import raster_neighbours
    from sweeploc_plugins.locate_robust import dilated_likelihood

    rng = np.random.default_rng(2)
    ij = np.argwhere(rng.random((9, 11)) < 0.7)  # a ragged floor: holes have no cell
    table = rng.integers(0, 256, (len(ij), 300), dtype=np.uint8)
    build = SimpleNamespace(
        likelihood_table=lambda: table, grid_neighbours=lambda cells: raster_neighbours(ij, cells)
    )
    grown = dilated_likelihood(build, np.arange(300), 1)
    for c, (i, j) in enumerate(ij):
        near = np.flatnonzero(np.abs(ij - (i, j)).max(axis=1) <= 1)
        assert np.array_equal(grown[c], table[near].max(axis=0))


def test_joint_search_finds_the_best_cell_that_scoring_every_cell_finds(square, monkeypatch):
    """The two-level branch and bound skips blocks and cells by their bounds; it must find
    the same optimum as scoring the whole grid."""
    from sweeploc_plugins import locate_joint
    from sweeploc_plugins.locate_joint import _score_cells, best_cell, candidate_visibility

    monkeypatch.setattr(locate_joint, "BLOCKS_AT_A_TIME", 4)  # the square has 100 blocks
    site, build = square
    rng = np.random.default_rng(8)
    params = RobustParams.from_conf(RobustLocator().conf)
    for truth in ([4.2, 15.1], [13.0, 3.3], [10.0, 10.0]):
        ids = ["b0", "b1", "b2", "b3", "b4", "b5", "b6", "b7"]
        observations = observe(build, np.array(truth), ids, 5.0, 3.0, rng, {"b2": "b5"})
        eta = eta_rows(build, [{lm: 0.6, ids[(n + 1) % 8]: 0.3} for n, lm in enumerate(ids)], 0.1)
        cand = candidate_labels(eta, observations, params, 4)
        visibility = candidate_visibility(build, cand, params, None)
        landmark_xy = build.landmark_xy[cand.landmark]

        def score(cells, visibility=visibility, cand=cand, landmark_xy=landmark_xy):
            penalty = visibility.of_candidates(cells, cand)
            return _score_cells(
                cells, build.grid_xy[cells], penalty, landmark_xy, cand, None, params
            )

        cell, _, cost = best_cell(visibility, cand, params, score, 64)
        _, every = score(np.arange(len(build.grid_xy)))
        # The bounds the search prunes by: a block's never exceeds its cells', nor a cell's
        # its cost (and the block bound is tight somewhere, so it is not just very low).
        floor = visibility.least_cost(np.arange(len(build.grid_xy)), cand, params)
        assert np.all(floor <= every + 1e-4)
        blocks = visibility.blocks
        for b, block_floor in enumerate(visibility.block_least_cost(cand, params)):
            inside = floor[blocks.cells_of(np.array([b]))]
            assert block_floor <= inside.min() + 1e-4
        assert np.isclose(visibility.block_least_cost(cand, params).min(), floor.min())
        assert cost == pytest.approx(float(every.min()), rel=1e-6)
        assert every[cell] == pytest.approx(float(every.min()), rel=1e-6)


def test_joint_refuses_probabilities_that_do_not_match_the_key_frames(tiny):
    site, build = tiny
    observations = observe(build, [3, 2], ["north", "east", "south"])
    wrong = np.full((2, len(build.landmark_ids)), 0.5)  # two rows for three key frames
    with pytest.raises(InputError, match=r"expected \(3 key frames"):
        JointLocator().locate(site, build, observations, probabilities=wrong)


def test_joint_reports_the_filters_confidence_in_the_labels_it_chose(tiny):
    from sweeploc_cli.core.context import StageContext

    site, build = tiny
    observations = observe(build, [3, 2], ["north", "east", "south"])
    eta = eta_rows(build, [{lm: 0.6} for lm in ("north", "east", "south")], 0.4)
    posterior = eta_rows(build, [{lm: 0.95} for lm in ("north", "east", "south")], 0.05)
    upstream = {
        "identify": Artifact(
            data={"landmarks": list(build.landmark_ids), "observations": observations},
            arrays={"eta": eta},
        ),
        "filter": Artifact(data={"observations": observations}, arrays={"posterior": posterior}),
    }
    result = JointLocator().run(StageContext(site=site, build=build), upstream).data
    # level_choice scores a level by these confidences, tuned on the filter's
    assert [lm["confidence"] for lm in result["landmarks"]] == pytest.approx([0.95] * 3)


def test_a_fix_on_labels_the_filter_doubts_is_refused(square):
    """Issue 17 (tuning set ml173, q036): no board in range, ceiling lights detected, each named
    with a flat distribution, and four of them fit one compass bias by chance. The chance that
    at least two of four labels at 20% are right is 18%: refused, with the reason. The same
    bearings with sure labels localize, and setting 0 switches the check off."""
    from sweeploc_plugins.locate_robust import chance_two_right

    assert chance_two_right([0.2] * 4) == pytest.approx(1 - 0.8**4 - 4 * 0.2 * 0.8**3)
    assert chance_two_right([0.9, 0.9]) == pytest.approx(0.81)
    assert chance_two_right([1.0]) == 0.0
    site, build = square
    truth = np.array([10.0, 10.0])
    observations = observe(build, truth, ["b4", "b5", "b3", "b7"], bias=3.0)
    for observation in observations:
        observation["confidence"] = 0.2
    doubted = RobustLocator().locate(site, build, observations)
    assert not doubted["success"] and doubted["low_confidence"] is None
    assert doubted["reason"].startswith(
        "the landmarks that fit one position are ones the filter doubts: the chance that at "
        "least two of them are named right is 18% (b4 20%, "
    )
    assert RobustLocator({"min_two_right_probability": 0.0}).locate(site, build, observations)[
        "success"
    ]
    for observation in observations:
        observation["confidence"] = 0.9
    assert RobustLocator().locate(site, build, observations)["success"]


def test_a_refinement_that_reaches_a_landmark_refines_again_without_it(square, monkeypatch):
    """Issue 17 (fp251's q092, ml263's q023): at a landmark's own position its bearing is
    singular, so any residual is free and the refinement can be drawn onto it (5 m off, and
    a covariance too singular to report: "the geometry does not determine the position").
    A refined point within NEAR_BOARD_M of an inlier refines again without that landmark;
    when too few would be left, the grid's estimate is kept."""
    from sweeploc_plugins import locate_robust

    site, build = square
    truth = np.array([10.2, 9.85])  # between grid cells: a refined fix is nearer than one
    observations = observe(build, truth, ["b4", "b5", "b3", "b7"], bias=3.0)
    honest = RobustLocator().locate(site, build, observations)
    assert honest["success"] and error_m(honest, truth) < 0.1
    xy_of = dict(zip(build.landmark_ids, np.asarray(build.landmark_xy, float), strict=True))
    real_refine = locate_robust.refine

    def drawn_onto_b5(start, sightings, p):
        xy, compass = real_refine(start, sightings, p)
        if start.inlier[sightings.ids.index("b5")]:
            return xy_of["b5"] + 0.3, compass
        return xy, compass

    monkeypatch.setattr(locate_robust, "refine", drawn_onto_b5)
    without = RobustLocator().locate(site, build, observations)
    assert without["success"] and error_m(without, truth) < 0.1  # refined, on three
    assert {lm["id"]: lm["inlier"] for lm in without["landmarks"]}["b5"] is False

    def drawn_onto_the_nearest(start, sightings, p):
        _, compass = real_refine(start, sightings, p)
        used = np.flatnonzero(start.inlier)
        nearest = used[np.argmin(np.hypot(*(sightings.xy[used] - start.xy).T))]
        return sightings.xy[nearest] + 0.3, compass

    monkeypatch.setattr(locate_robust, "refine", drawn_onto_the_nearest)
    kept = RobustLocator().locate(site, build, observations)
    assert kept["success"]
    assert min(np.hypot(*(np.array(kept["xy_m"]) - xy)) for xy in xy_of.values()) > 2.0
    assert error_m(kept, truth) <= build.grid_step_m  # the best cell
    assert error_m(kept, truth) > 0.1
