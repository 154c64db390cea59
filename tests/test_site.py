import copy
import json

import pytest
from helpers import REPO, TINY_SITE, run_cli, write_site

from sweeploc_cli.errors import SiteError
from sweeploc_cli.models.site import check_site, load_site


def problems_of(tmp_path, raw):
    _, problems = check_site(write_site(tmp_path / "site", raw))
    return problems


def test_tiny_site_is_valid(tiny_site):
    assert len(tiny_site.landmarks) == 4
    assert tiny_site.statistics()["floor_area_m2"] == 120.0
    assert tiny_site.statistics()["accessible_area_m2"] == pytest.approx(120 - 1 - 8)


@pytest.mark.parametrize(
    "mutate, path, words",
    [
        (
            lambda r: r["boundary"].__setitem__(slice(None), [[0, 0], [12, 10], [12, 0], [0, 10]]),
            "boundary",
            "Self-intersection",
        ),
        (
            lambda r: r["obstacles"][0].__setitem__("polygon", [[1, 1], [2, 2], [2, 1], [1, 2]]),
            "obstacles[0].polygon",
            "Self-intersection",
        ),
        (
            lambda r: r["obstacles"][1].__setitem__(
                "polygon", [[8, 8], [14, 8], [14, 10], [8, 10]]
            ),
            "obstacles[1].polygon",
            "outside the boundary",
        ),
        (lambda r: r["landmarks"][1].__setitem__("id", "north"), "landmarks[1].id", "duplicate"),
        (
            lambda r: r["landmarks"][0].__setitem__("xy_m", [4, 7]),
            "landmarks[0].xy_m",
            "from the nearest wall",
        ),
        (
            lambda r: r["landmarks"][0].__setitem__("facing_deg", 0),
            "landmarks[0].facing_deg",
            "faces into a wall",
        ),
        (
            lambda r: r["landmarks"][2]["logo"].__setitem__("slug", "no-such-brand"),
            "landmarks[2].logo.slug",
            "unknown simple-icons slug",
        ),
        (
            lambda r: r["landmarks"][2]["logo"].__setitem__("color", "red"),
            "landmarks[2].logo.color",
            "#RRGGBB",
        ),
        (
            lambda r: r["landmarks"][3].__setitem__("width_m", -1),
            "landmarks[3].width_m",
            "positive",
        ),
        (
            lambda r: r.__setitem__("accessible_area", [[[20, 20], [21, 20], [21, 21]]]),
            "accessible_area",
            "empty",
        ),
        (lambda r: r.__setitem__("schema_version", 99), "schema_version", "unsupported"),
        (
            lambda r: r["magnetic_zones"][0].__setitem__("max_deflection_deg", 500),
            "magnetic_zones[0].max_deflection_deg",
            "0..180",
        ),
    ],
)
def test_validation_catches_each_kind_of_error(tmp_path, tiny_site_raw, mutate, path, words):
    raw = copy.deepcopy(tiny_site_raw)
    mutate(raw)
    problems = problems_of(tmp_path, raw)
    assert any(p.startswith(path + ":") and words in p for p in problems), problems


def test_every_problem_is_reported_at_once(tmp_path, tiny_site_raw):
    raw = copy.deepcopy(tiny_site_raw)
    raw["landmarks"][0]["xy_m"] = [4, 7]
    raw["landmarks"][1]["id"] = "north"
    raw["landmarks"][2]["logo"]["slug"] = "no-such-brand"
    problems = problems_of(tmp_path, raw)
    assert len(problems) == 3
    with pytest.raises(SiteError) as err:
        load_site(tmp_path / "site")
    assert "and 2 more" in str(err.value)


def test_image_logo_must_be_readable(tmp_path, tiny_site_raw):
    raw = copy.deepcopy(tiny_site_raw)
    raw["landmarks"][0]["logo"] = {"source": "image", "path": "logos/missing.png"}
    assert any("cannot read image" in p for p in problems_of(tmp_path, raw))


def test_malformed_json_is_one_problem(tmp_path):
    (tmp_path / "site.json").write_text("{not json")
    with pytest.raises(SiteError, match="not valid JSON"):
        load_site(tmp_path)


@pytest.mark.parametrize(
    "name, landmarks, area, nn",
    [("food_plaza", 55, 3500, 3.7), ("mall/levels/1", 51, 16000, 8.4),
     ("mall/levels/2", 51, 16000, 8.4), ("terminal", 147, 30000, 7.8),
     ("airport", 496, 100000, 7.6)],
)  # fmt: skip
def test_bundled_venues_meet_their_statistics(name, landmarks, area, nn):
    """The paper's two test sites, and the scale issue's terminal and airport."""
    stats = load_site(REPO / "site_packs" / name).statistics()
    assert stats["landmarks"] == landmarks
    assert abs(stats["floor_area_m2"] - area) <= 0.1 * area
    assert abs(stats["mean_nn_landmark_distance_m"] - nn) <= 0.1 * nn + 1e-9
    assert stats["accessible_area_m2"] < stats["floor_area_m2"]


def test_bundled_venues_use_different_brands():
    slugs = [
        {lm.logo.slug for lm in load_site(REPO / "site_packs" / name).landmarks}
        for name in ("food_plaza", "mall/levels/1", "airport", "terminal", "mall/levels/2")
    ]
    assert [len(s) for s in slugs] == [55, 51, 496, 147, 51]
    assert not slugs[0] & slugs[1]
    assert not (slugs[2] | slugs[3] | slugs[4]) & (slugs[0] | slugs[1])  # drawn from the rest


@pytest.mark.parametrize("name, count, hall_depth_m", [("airport", 14, 100), ("terminal", 3, 80)])
def test_the_airports_have_moving_walkway_zones_in_their_piers(name, count, hall_depth_m):
    site = load_site(REPO / "site_packs" / name)
    walkways = [z for z in site.magnetic_zones if z.kind == "moving_walkway"]
    assert len(walkways) == count
    assert all(z.polygon.centroid.y > hall_depth_m for z in walkways)  # north of the hall


def test_mall_has_escalator_disturbance_zones():
    site = load_site(REPO / "site_packs" / "mall" / "levels" / "1")
    kinds = {z.kind for z in site.magnetic_zones}
    assert "escalator" in kinds


def test_validate_site_cli_json_and_exit_codes(tmp_path, tiny_site_raw):
    ok = run_cli("validate-site", TINY_SITE, "--json")
    assert ok.returncode == 0, ok.stderr
    report = json.loads(ok.stdout)
    for key in ("landmarks", "floor_area_m2", "accessible_area_m2", "mean_nn_landmark_distance_m"):
        assert key in report
    assert report["landmarks"] == 4 and report["problems"] == []

    raw = copy.deepcopy(tiny_site_raw)
    raw["landmarks"][0]["xy_m"] = [4, 7]
    bad = run_cli("validate-site", write_site(tmp_path / "bad", raw))
    assert bad.returncode == 1
    assert "landmarks[0].xy_m" in bad.stdout

    missing = run_cli("validate-site", tmp_path / "nowhere")
    assert missing.returncode == 2
    assert "Traceback" not in missing.stderr and "no such site pack" in missing.stderr
