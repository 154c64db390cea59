"""The paper's baselines: three-object triangulation, MoVIPS geometry, the image databases,
pivot choice, and both baselines end to end on the tiny site."""

import json
import math
import shutil

import numpy as np
import pytest
from scipy.optimize import least_squares

from sweeploc_cli.baselines import image_database as idb
from sweeploc_cli.baselines.benchmark_selection import landmark_ratio_test, select_benchmarks
from sweeploc_cli.baselines.confirmation import board_at
from sweeploc_cli.baselines.features import scale_ratio
from sweeploc_cli.baselines.movips_geometry import focal_corrected_scale, position_from_scale
from sweeploc_cli.baselines.pivots import (
    centred_candidates,
    most_centred,
    pivots_with_retakes,
    spread_triple,
)
from sweeploc_cli.baselines.three_object import three_object_position
from sweeploc_cli.core.pipeline import run_pipeline
from sweeploc_cli.core.registry import stage_registry
from sweeploc_cli.core.selection import resolve_selection
from sweeploc_cli.core.stage import Artifact
from sweeploc_cli.errors import InputError
from sweeploc_cli.geometry.triangulation import bearings_deg, wrap_deg
from sweeploc_cli.models.site import load_site
from sweeploc_cli.query import Query, open_context
from sweeploc_cli.sim.clip import SimParams, simulate_clip
from sweeploc_cli.sitebuild.tables import load_site_build

TRUE_XY = (3.0, 5.0)
CLIP_XY = (3.0, 3.0)  # sees north, east and south clear of the pillar

# -- three-object triangulation ----------------------------------------------------------------


def test_three_object_recovers_the_position_whatever_the_compass_bias():
    landmarks = np.array([[0.0, 10.0], [12.0, 4.0], [6.0, 0.0]])
    truth = np.array([3.0, 5.0])
    exact = bearings_deg(truth, landmarks)
    for bias in (0.0, 17.5, -40.0, 180.0):
        found = three_object_position(landmarks, exact + bias)
        assert found is not None
        assert np.allclose(found, truth, atol=1e-9), bias


def test_three_object_handles_landmarks_in_line_with_the_user():
    user = np.zeros(2)
    # Two landmarks due north (equal bearings) and two opposite (180 degrees apart): the
    # cotangent of that pair is infinite, yet the position is determined.
    for landmarks in ([[0, 5], [0, 10], [5, 0]], [[0, 5], [0, -10], [5, 0]]):
        landmarks = np.array(landmarks, float)
        found = three_object_position(landmarks, bearings_deg(user, landmarks) + 3.0)
        assert found is not None and np.allclose(found, user, atol=1e-9)


def test_three_object_degenerate_configurations_give_none():
    centre, radius = np.array([3.0, 4.0]), 5.0
    angles = np.radians([10, 100, 220, 300])
    on_circle = centre + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    # The user on the circle through the three landmarks: D = 0.
    assert three_object_position(on_circle[:3], bearings_deg(on_circle[3], on_circle[:3])) is None
    # All three landmarks in line with the user: the position along the line is free.
    line = np.array([[0.0, 5.0], [0.0, -10.0], [0.0, -3.0]])
    assert three_object_position(line, bearings_deg(np.array([0.0, 1.0]), line)) is None
    # Two coincident landmarks are only two points.
    twice = np.array([[0.0, 5.0], [0.0, 5.0], [6.0, 0.0]])
    assert three_object_position(twice, bearings_deg(np.array([2.0, 1.0]), twice)) is None
    assert three_object_position(line, [np.nan, 0.0, 1.0]) is None


def _least_squares_position(landmarks, bearings):
    """Brute force: the best cell of a 0.25 m grid for (x, y, bias), polished by least squares."""

    def residual(p):
        return np.radians(wrap_deg(bearings - bearings_deg(p[:2], landmarks) - p[2]))

    axis = np.arange(-5.0, 25.0, 0.25)
    grid = np.stack(np.meshgrid(axis, axis), axis=-1).reshape(-1, 2)
    r = np.radians(wrap_deg(bearings - bearings_deg(grid, landmarks)))
    bias = np.angle(np.exp(1j * r).mean(axis=1))
    cost = (np.angle(np.exp(1j * (r - bias[:, None]))) ** 2).sum(axis=1)
    best = int(np.argmin(cost))
    start = [*grid[best], np.degrees(bias[best])]
    return least_squares(residual, start, xtol=1e-12, ftol=1e-12, gtol=1e-12)


def test_three_object_agrees_with_brute_force_least_squares_on_random_configurations():
    rng = np.random.default_rng(3)
    compared = 0
    for _ in range(40):
        landmarks = rng.uniform(0, 20, (3, 2))
        user = rng.uniform(0, 20, 2)
        if np.min(np.linalg.norm(landmarks - user, axis=1)) < 1.0:
            continue
        bearings = bearings_deg(user, landmarks) + rng.normal(0, 2.0, 3) + rng.uniform(-30, 30)
        found = three_object_position(landmarks, bearings)
        fit = _least_squares_position(landmarks, bearings)
        if found is None or fit.cost > 1e-14:
            continue  # no exact fit on the grid's basin (the noise broke the configuration)
        # Three bearings, three unknowns: both must find the unique exact solution.
        assert np.allclose(found, fit.x[:2], atol=1e-5), (landmarks, user)
        compared += 1
    assert compared >= 25


# -- MoVIPS geometry ---------------------------------------------------------------------------


def test_movips_distance_from_scale_hand_worked():
    # Board at (10, 0), photo taken from (4, 0): d_train = 6 m along +x. The query camera has
    # twice the focal length in pixels and sees the board's points 3x as far apart, so
    # with the training camera it would have seen them 1.5x as far apart: d_query = 6 / 1.5.
    scale = focal_corrected_scale(3.0, train_focal_px=400.0, query_focal_px=800.0)
    assert scale == pytest.approx(1.5)
    xy, d_train, d_query = position_from_scale([10.0, 0.0], [4.0, 0.0], scale)
    assert d_train == pytest.approx(6.0) and d_query == pytest.approx(4.0)
    assert np.allclose(xy, [6.0, 0.0])
    # Diagonal line of sight: the user stays on it.
    xy, _, d_query = position_from_scale([3.0, 4.0], [0.0, 0.0], 0.5)
    assert d_query == pytest.approx(10.0) and np.allclose(xy, [-3.0, -4.0])
    assert position_from_scale([1.0, 1.0], [1.0, 1.0], 1.0) is None
    assert position_from_scale([1.0, 1.0], [0.0, 0.0], 0.0) is None


def test_scale_ratio_is_the_median_pairwise_distance_ratio():
    rng = np.random.default_rng(0)
    train = rng.uniform(0, 100, (30, 2))
    angle = np.radians(20)
    rotate = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    query = 2.5 * train @ rotate.T + [40.0, -7.0]
    query[:3] = rng.uniform(0, 300, (3, 2))  # a few outliers do not move the median
    assert scale_ratio(query, train) == pytest.approx(2.5, rel=0.05)
    assert scale_ratio(query[:1], train[:1]) is None


# -- pivots, confirmation, benchmark selection -------------------------------------------------


def test_spread_triple_prefers_spread_distinct_bearings():
    bearings = [0.0, 2.0, 45.0, 90.0, 120.0, 180.0]
    assert spread_triple(bearings, [1, 9, 1, 1, 1, 1], 10.0) == [0, 3, 5]  # smallest gap 90
    # Equally spread triples: the larger boards win, then the earlier observations.
    assert spread_triple([0.0, 90.0, 180.0, 270.0], [1, 1, 1, 5], 10.0) == [0, 1, 3]
    # Fragments of one board (within the separation) never make two pivots.
    assert spread_triple([10.0, 12.0, 14.0, 100.0], [1, 2, 3, 4], 10.0) == [2, 3]
    assert spread_triple([5.0], [1], 10.0) == [0]


def test_a_pivot_that_matches_nothing_is_retaken_within_the_budget():
    candidates, bearings, sizes = [10, 11, 12, 13], [0.0, 120.0, 240.0, 60.0], [1, 1, 1, 1]
    tried = []

    def match(n):
        tried.append(n)
        return [] if n == 11 else [["a", 5]]

    pivots, ranked, failed = pivots_with_retakes(candidates, bearings, sizes, 10.0, match, 3)
    assert pivots == [10, 12, 13] and failed == [11] and sorted(ranked) == pivots
    assert tried == [10, 11, 12, 13]
    tried.clear()
    pivots, _, failed = pivots_with_retakes(candidates, bearings, sizes, 10.0, match, 0)
    assert pivots == [10, 12] and failed == [11] and len(tried) == 3


def test_pivot_candidates_are_centred_and_big_enough():
    observations = [
        {"offset_deg": 1.0, "box_xywh": [0, 0, 30, 20]},
        {"offset_deg": 12.0, "box_xywh": [0, 0, 30, 20]},
        {"offset_deg": -0.5, "box_xywh": [0, 0, 8, 8]},
        {"offset_deg": -0.5, "box_xywh": [0, 0, 40, 40]},
    ]
    assert centred_candidates(observations, 8.0, 12.0) == [0, 3]
    assert most_centred(observations) == 3  # |-0.5| ties with 2; 3 is the larger box
    assert most_centred(observations, 100.0) is None


def test_confirmation_finds_the_true_board_at_the_working_size():
    truth = {
        "camera": {"size_px": [800, 600]},
        "frames": [
            {
                "index": 7,
                "landmarks": [
                    {"landmark": "a", "box_xywh": [100, 100, 200, 100]},
                    {"landmark": "b", "box_xywh": [150, 120, 40, 40]},
                ],
            }
        ],
    }
    assert board_at(truth, 7, (85, 70), working_width=400) == "b"  # (170, 140) at 800 px
    assert board_at(truth, 7, (60, 55), working_width=400) == "a"
    assert board_at(truth, 7, (10, 10), working_width=400) is None
    assert board_at(truth, 8, (85, 70), working_width=400) is None


def test_benchmark_selection_keeps_the_photos_that_identify_their_landmark():
    # Landmark 0: photos 0-2; landmark 1: photos 3-5. Photo 5 is the most typical view of
    # landmark 1 (most similar to its siblings) but also resembles photos 1 and 2 of
    # landmark 0: as a benchmark it would take them over, so 3 is chosen instead.
    labels = np.array([0, 0, 0, 1, 1, 1])
    s = np.zeros((6, 6))
    for (i, j), value in {
        (0, 1): 5,
        (0, 2): 5,
        (1, 2): 4,
        (3, 4): 4,
        (3, 5): 6,
        (4, 5): 6,
        (1, 5): 7,
        (2, 5): 7,
    }.items():
        s[i, j] = s[j, i] = value
    chosen = select_benchmarks(s, labels, 1)
    assert np.flatnonzero(chosen).tolist() == [0, 3]
    assert select_benchmarks(s, labels, 5).all()  # asking for more keeps every photo


def test_landmark_ratio_test_compares_with_the_nearest_other_landmark():
    distances = np.array([[1.0, 1.1, 2.0], [1.0, 1.1, 2.0], [1.0, 1.2, 1.3]])
    neighbour_landmark = np.array([[0, 0, 1], [0, 1, 1], [2, 2, 2]])
    # Row 0: its second neighbour is the same landmark, so it is compared with 2.0 and passes.
    assert landmark_ratio_test(distances, neighbour_landmark, 0.8).tolist() == [True, False, True]


# -- the image databases -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def surveyed_site(sift_tiny_site):
    """The tiny site with its own small survey (SITE/survey, 4 photos per landmark at 320x240
    like the clip: at the site's 160x120 SIFT finds next to nothing) and a build."""
    return sift_tiny_site


def _fresh(site_folder):
    idb._LOADED.clear()  # forget what this process loaded, as a new process would
    site = load_site(site_folder)
    return site, load_site_build(site)


def test_database_is_built_once_then_read_and_a_changed_survey_changes_its_key(
    surveyed_site, tmp_path, monkeypatch
):
    folder = tmp_path / "tiny"
    shutil.copytree(surveyed_site, folder)
    site, build = _fresh(folder)
    database = idb.ensure_database("sextant", site, build, {"per_landmark": 3, "benchmarks": 2})
    path = idb.database_path(build, "sextant", database.key)
    assert path.is_file() and path.parent == build.folder / "baselines"
    assert database.image_count == 12 and database.benchmark.sum() == 8
    assert np.diff(database.image_start).sum() == len(database.descriptors)
    with np.load(path, allow_pickle=False) as npz:  # no object arrays inside
        assert all(npz[k].dtype != object for k in npz.files)

    def no_rebuild(*args, **kwargs):
        raise AssertionError("the database was rebuilt")

    monkeypatch.setattr(idb, "build_database", no_rebuild)
    site, build = _fresh(folder)
    again = idb.ensure_database("sextant", site, build, {"per_landmark": 3, "benchmarks": 2})
    assert again.key == database.key
    assert np.array_equal(again.descriptors, database.descriptors)
    monkeypatch.undo()

    annotations = folder / "survey" / "annotations.json"
    coco = json.loads(annotations.read_text())
    coco["annotations"][0]["bbox"][0] += 1.0
    annotations.write_text(json.dumps(coco))
    site, build = _fresh(folder)
    changed = idb.database_identity("sextant", site, build, {"per_landmark": 3, "benchmarks": 2})
    assert changed.key != database.key


def test_movips_refuses_a_survey_without_viewpoints(surveyed_site, tmp_path):
    folder = tmp_path / "tiny"
    shutil.copytree(surveyed_site, folder)
    annotations = folder / "survey" / "annotations.json"
    coco = json.loads(annotations.read_text())
    for entry in coco["images"]:
        entry.pop("viewpoint", None)
    annotations.write_text(json.dumps(coco))
    site, build = _fresh(folder)
    ctx = open_context(Query(folder))
    stage = stage_registry().get("filter", "movips")()
    for call in (stage.prepare, stage.input_digests):
        with pytest.raises(InputError, match="lacks camera viewpoints") as raised:
            call(ctx)
        assert "\n" not in str(raised.value)


# -- the locators on their own -----------------------------------------------------------------


def test_sextant_locator_triangulates_three_biased_bearings(surveyed_site):
    site, build = _fresh(surveyed_site)
    xy = {lm.id: lm.xy_m for lm in site.landmarks}
    ids = ["north", "east", "south"]
    bearings = bearings_deg(np.array(TRUE_XY), np.array([xy[i] for i in ids])) + 12.0
    observations = [
        {"landmark": i, "bearing_deg": float(b), "confidence": 1.0, "t_s": n}
        for n, (i, b) in enumerate(zip(ids, bearings, strict=True))
    ]
    locator = stage_registry().get("locate", "sextant")()
    result = locator.locate(site, build, observations)
    assert result["success"], result["reason"]
    assert math.dist(result["xy_m"], TRUE_XY) < 1e-3
    assert result["compass_bias_deg"] == pytest.approx(12.0, abs=1e-3)
    short = locator.locate(site, build, observations[:2])
    assert not short["success"] and "fewer than 3" in short["reason"]
    assert "no pivot photo matched" in locator.locate(site, build, [])["reason"]


def test_movips_locator_refuses_another_filter(surveyed_site):
    site, build = _fresh(surveyed_site)
    locator = stage_registry().get("locate", "movips")()
    upstream = {"filter": Artifact({"method": "hmm", "observations": []})}
    with pytest.raises(InputError, match="filter=movips"):
        locator.run(type("Ctx", (), {"site": site, "build": build})(), upstream)


# -- end to end through the pipeline -----------------------------------------------------------


@pytest.fixture(scope="module")
def clip(tmp_path_factory, surveyed_site):
    out = tmp_path_factory.mktemp("clip")
    params = SimParams(
        at=CLIP_XY, seed=5, size=(320, 240), duration_s=3.0, sweep_deg=300, direction="cw"
    )
    simulate_clip(load_site(surveyed_site), params, out)
    return out


@pytest.mark.parametrize("baseline", ["sextant", "movips"])
def test_baseline_runs_end_to_end(baseline, clip, surveyed_site):
    idb._LOADED.clear()
    ctx = open_context(Query(surveyed_site, clip / "video.mp4", clip / "compass.csv"))
    registry = stage_registry()
    selection = resolve_selection(
        registry, {"detect": "oracle", "filter": baseline, "locate": baseline}
    )
    selection.stage(registry, "filter").prepare(ctx)
    result = run_pipeline(ctx, selection, None, registry)
    filtered = result.artifacts["filter"].data
    assert filtered["method"] == baseline
    assert len(filtered["observations"]) <= (3 if baseline == "sextant" else 1)
    location = result.artifacts["locate"].data
    assert location["method"] == baseline
    if location["success"]:
        assert all(math.isfinite(v) for v in location["xy_m"])
        assert site_is_accessible(surveyed_site, location["xy_m"])
        if baseline == "sextant":  # confirmed landmarks and noisy bearings: near the truth
            assert math.dist(location["xy_m"], CLIP_XY) < 5.0
        else:  # on the matched photo's line of sight, d_query from the landmark
            (record,) = filtered["observations"]
            board = next(
                lm.xy_m for lm in load_site(surveyed_site).landmarks if lm.id == record["landmark"]
            )
            assert math.dist(location["xy_m"], board) == pytest.approx(
                location["distance_m"]["query"], abs=0.05
            )
    else:
        assert isinstance(location["reason"], str) and location["reason"]
    if baseline == "sextant":
        for record in filtered["observations"]:
            assert 1 <= len(record["top3"]) <= 3
            assert record["confirmed"] == (record["landmark"] == record["true_landmark"])


def site_is_accessible(site_folder, xy) -> bool:
    return bool(load_site(site_folder).geometry.is_accessible(np.array(xy)))


def test_sextant_confirm_top1_needs_no_truth(clip, surveyed_site, tmp_path):
    video = tmp_path / "video.mp4"
    shutil.copy(clip / "video.mp4", video)  # no truth.json beside this copy
    ctx = open_context(Query(surveyed_site, video, clip / "compass.csv"))
    registry = stage_registry()
    stage = registry.get("filter", "sextant")
    assert "truth" not in stage({"confirm": "top1"}).input_digests(ctx)
    with pytest.raises(InputError, match="no ground truth"):
        stage().input_digests(ctx)
    with pytest.raises(InputError, match="'truth' or 'top1'"):
        stage({"confirm": "maybe"}).input_digests(ctx)
