"""`sweeploc import-site` (sweeploc_cli/importers/): IMDF and plain GeoJSON plans written by
the tests (plan_fixtures.py) come out as valid site packs with the fixture's geometry, and
every bad plan is one line, exit 2, with nothing written."""

import json

import numpy as np
import pytest
from plan_fixtures import (
    courtyard_venue,
    imdf_features,
    mall_level,
    write_geojson,
    write_imdf,
)

from sweeploc_cli.models.site import load_site, things_to_check
from tests.helpers import one_error_line, run_cli


def imported(tmp_path, plan, *args):
    out = tmp_path / "site"
    result = run_cli("import-site", plan, "--out", out, "--json", *args)
    assert result.returncode == 0, result.stderr
    return load_site(out), json.loads(result.stdout)


def assert_matches(site, level: dict):
    """Area within 1% of the fixture's, every sign within 0.1 m of where the fixture put it
    and facing the way it should."""
    assert site.accessible_area.area == pytest.approx(level["accessible_m2"], rel=0.01)
    by_name = {lm.name: lm for lm in site.landmarks}
    assert sorted(by_name) == sorted(name for name, *_ in level["shops"])
    for name, _, _, front, facing in level["shops"]:
        lm = by_name[name]
        assert np.hypot(*np.subtract(lm.xy_m, front)) < 0.1, (name, lm.xy_m, front)
        assert abs((lm.facing_deg - facing + 180) % 360 - 180) < 1.0, (name, lm.facing_deg)


@pytest.fixture(scope="module")
def mall_imdf(tmp_path_factory):
    path = tmp_path_factory.mktemp("imdf") / "mall.zip"
    return write_imdf(path, imdf_features({0: mall_level(0), 1: mall_level(1)}))


@pytest.mark.parametrize("level", [0, 1])
def test_each_level_of_an_imdf_mall_is_its_fixture(mall_imdf, tmp_path, level):
    site, summary = imported(tmp_path, mall_imdf, "--level", str(level))
    assert_matches(site, mall_level(level))
    assert summary["levels"] == {"level-0": "Floor 0", "level-1": "Floor 1"}
    assert summary["level"] == f"level-{level}"
    kinds = {o.kind for o in site.obstacles}
    assert "shop" in kinds
    if level == 0:
        assert {"kiosk", "lift"} <= kinds
        assert [z.kind for z in site.magnetic_zones] == ["lift"]
    else:  # the doorway joins the two walkways through the wall between them
        assert site.accessible_area.geom_type == "Polygon"


def test_the_geography_says_where_the_venue_is(mall_imdf, tmp_path):
    from plan_fixtures import LAT0, LON0

    _, summary = imported(tmp_path, mall_imdf, "--level", "0")
    geo = summary["geography"]
    # The plane's centre is the venue's middle, 30 m east and 15 m north of the fixture's origin.
    assert geo["latitude"] == pytest.approx(LAT0 + 15 / 111_200, abs=2e-6)
    assert geo["longitude"] == pytest.approx(LON0 + 30 / (111_200 * np.cos(np.radians(LAT0))),
                                             abs=2e-6)  # fmt: skip
    assert geo["at_xy_m"] == pytest.approx([30.0, 15.0], abs=0.01)
    assert geo["map_rotation_deg"] == 0.0


def test_a_plan_with_levels_is_imported_whole(mall_imdf, tmp_path):
    from sweeploc_cli.models.levels import read_levels

    out = tmp_path / "site"
    result = run_cli("import-site", mall_imdf, "--out", out, "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert list(summary["levels"]) == ["0", "1"]
    assert summary["levels"]["1"]["plan_level"] == "level-1"
    levels = read_levels(out)
    assert levels.ids == ["0", "1"] and [lv.name for lv in levels.levels] == ["Floor 0", "Floor 1"]
    for lv in levels.levels:  # each level is its fixture, in the one frame of the building
        assert_matches(load_site(lv.folder), mall_level(int(lv.id)))
    geographies = [load_site(lv.folder).geography for lv in levels.levels]
    assert geographies[0] == geographies[1]
    assert run_cli("validate-site", out).returncode == 0
    again = run_cli("import-site", mall_imdf, "--out", out)
    assert again.returncode == 2 and "--force" in one_error_line(again)
    result = run_cli("import-site", mall_imdf, "--out", tmp_path / "other", "--level", "7")
    assert result.returncode == 2 and "no level '7'" in one_error_line(result)
    assert not (tmp_path / "other").exists()


def test_a_courtyard_is_a_hole_with_walls_all_round(tmp_path):
    venue = courtyard_venue()
    plan = write_imdf(tmp_path / "court.zip", imdf_features({0: venue}))
    site, _ = imported(tmp_path, plan)
    assert_matches(site, venue)
    courtyard = [o for o in site.obstacles if o.kind == "other"]
    assert sum(o.polygon.area for o in courtyard) == pytest.approx(100.0, rel=0.01)


def test_imported_signs_have_defaults_a_person_must_check(mall_imdf, tmp_path):
    site, summary = imported(tmp_path, mall_imdf, "--level", "0")
    assert all(lm.logo is None for lm in site.landmarks)
    assert all("elevation_m" in lm.defaults for lm in site.landmarks)
    assert len(things_to_check(site)) == 2 * len(site.landmarks)
    assert summary["to_check"] == things_to_check(site)
    result = run_cli("validate-site", tmp_path / "site")
    assert result.returncode == 0 and "to check (12)" in result.stdout


def test_plain_geojson_is_its_fixture(tmp_path):
    level = mall_level(0)
    site, summary = imported(tmp_path, write_geojson(tmp_path / "plan.geojson", level))
    assert summary["format"] == "geojson"
    assert_matches(site, level)
    assert all(lm.width_m == 1.5 and "width_m" not in lm.defaults for lm in site.landmarks)


# -- bad plans ---------------------------------------------------------------------------


def bad_plan(tmp_path, case):
    """A broken plan (its path, and words its one error line must hold)."""
    files = imdf_features({0: mall_level(0)})
    zip_path = tmp_path / "bad.zip"
    if case == "no manifest":
        return write_imdf(zip_path, files, manifest=False), "no manifest.json"
    if case == "unknown feature type":
        files["unit"][0]["feature_type"] = "spaceship"
        return write_imdf(zip_path, files), "unknown feature_type 'spaceship'"
    if case == "missing feature type":
        del files["unit"][0]["feature_type"]
        return write_imdf(zip_path, files), "has no feature_type"
    if case == "self-intersecting":
        files["unit"][0]["geometry"]["coordinates"] = [
            [[8.5417, 47.3769], [8.5420, 47.3771], [8.5420, 47.3769], [8.5417, 47.3771],
             [8.5417, 47.3769]]]  # fmt: skip
        return write_imdf(zip_path, files), "invalid polygon (Self-intersection"
    if case == "projected":
        files["unit"][0]["geometry"]["coordinates"] = [
            [[465000, 5247000], [465020, 5247000], [465020, 5247010], [465000, 5247000]]
        ]
        return write_imdf(zip_path, files), "not WGS84 longitude/latitude"
    if case == "unknown level":
        files["unit"][0]["properties"]["level_id"] = "level-9"
        return write_imdf(zip_path, files), "level 'level-9', which the archive does not have"
    if case == "missing anchor":
        files["anchor"].pop(0)
        return write_imdf(zip_path, files), "names anchor 'anchor-0-0', which the archive lacks"
    if case == "traversal":
        return write_imdf(zip_path, files, extra={"../../evil.geojson": b"{}"}), "outside"
    if case == "bomb":
        return write_imdf(zip_path, files, extra={"detail.geojson": b" " * (20 * 2**20)}), (
            "zip bomb"
        )
    if case == "not a zip":
        zip_path.write_text("hello")
        return zip_path, "not a zip archive"
    if case == "geojson without kind":
        path = write_geojson(tmp_path / "p.geojson", mall_level(0))
        plan = json.loads(path.read_text())
        del plan["features"][1]["properties"]["kind"]
        path.write_text(json.dumps(plan))
        return path, "feature 1 has no kind"
    if case == "geojson projected crs":
        path = write_geojson(tmp_path / "p.geojson", mall_level(0))
        plan = json.loads(path.read_text())
        plan["crs"] = {"type": "name", "properties": {"name": "EPSG:2056"}}
        path.write_text(json.dumps(plan))
        return path, "export it in WGS84"
    raise AssertionError(case)


CASES = ["no manifest", "unknown feature type", "missing feature type", "self-intersecting",
         "projected", "unknown level", "missing anchor", "traversal", "bomb", "not a zip",
         "geojson without kind", "geojson projected crs"]  # fmt: skip


@pytest.mark.parametrize("case", CASES)
def test_a_bad_plan_is_one_line_and_writes_nothing(tmp_path, case):
    plan, words = bad_plan(tmp_path, case)
    result = run_cli("import-site", plan, "--out", tmp_path / "site", "--level", "0")
    assert result.returncode == 2, result.stderr
    line = one_error_line(result)
    assert words in line and plan.name in line, line
    assert not (tmp_path / "site").exists()


def test_plan_draws_an_imported_site(mall_imdf, tmp_path):
    imported(tmp_path, mall_imdf, "--level", "0", "--declination-deg", "12")
    result = run_cli("plan", tmp_path / "site", "--out", tmp_path / "plan.png")
    assert result.returncode == 0, result.stderr
    import cv2

    image = cv2.imread(str(tmp_path / "plan.png"))
    assert image is not None and image.shape[1] >= 1000
    orange = np.all(np.abs(image.astype(int) - (14, 127, 255)) < 30, axis=2)  # tab:orange, BGR
    assert orange.sum() > 100  # the landmarks to check
