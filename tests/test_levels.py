"""Sites with several levels (issue 16): the level list, the commands that visit every level,
make-dataset and eval across levels, and how `locate` chooses a level."""

import json
import math
import shutil
from pathlib import Path

import pytest
from helpers import REPO, TINY_SITE, one_error_line, run_cli

from sweeploc_cli.errors import InputError, SiteError
from sweeploc_cli.level_choice import LevelChoice, choose_level, level_score
from sweeploc_cli.models.levels import level_folder, level_folders, read_levels
from sweeploc_cli.models.site import load_site

ORACLE = ("--stage", "detect=oracle", "--stage", "track=iou")
MALL = REPO / "site_packs" / "mall"


def write_two_levels(folder: Path) -> Path:
    """The tiny site as level 1 and, as level 2, the same room with other boards (ids and
    brands), so a clip of one level shows nothing of the other's."""
    (folder / "levels").mkdir(parents=True)
    shutil.copytree(TINY_SITE, folder / "levels" / "1", ignore=shutil.ignore_patterns("build"))
    upper = json.loads((TINY_SITE / "site.json").read_text())
    upper["name"] = "tiny-upper"
    brands = {"north": "nike", "east": "adidas", "south": "puma", "stall": "lidl"}
    for lm in upper["landmarks"]:
        lm["logo"]["slug"] = brands[lm["id"]]
        lm["name"] = brands[lm["id"]].title()
        lm["id"] = f"up-{lm['id']}"
    (folder / "levels" / "2").mkdir()
    (folder / "levels" / "2" / "site.json").write_text(json.dumps(upper))
    manifest = {
        "schema": "sweeploc.site",
        "schema_version": 2,
        "name": "tiny-two",
        "levels": [
            {"id": "2", "name": "Upper", "ordinal": 1, "path": "levels/2"},
            {"id": "1", "name": "Ground", "ordinal": 0, "path": "levels/1"},
        ],
    }
    (folder / "site.json").write_text(json.dumps(manifest))
    return folder


@pytest.fixture(scope="module")
def two_levels(tmp_path_factory) -> Path:
    """The two-level tiny site with both levels' tables built (no detector: detect=oracle)."""
    from sweeploc_cli.sitebuild.tables import build_site

    folder = write_two_levels(tmp_path_factory.mktemp("levels") / "tiny-two")
    for _, level in level_folders(folder):
        build_site(load_site(level), sweeps=2000)
    return folder


# -- the level list ------------------------------------------------------------------------


def test_the_bundled_mall_has_two_levels_lined_up():
    levels = read_levels(MALL)
    assert levels.ids == ["1", "2"] and [lv.ordinal for lv in levels.levels] == [0, 1]
    ground, upper = (load_site(lv.folder) for lv in levels.levels)
    assert {lm.logo.slug for lm in ground.landmarks}.isdisjoint(
        lm.logo.slug for lm in upper.landmarks
    )  # other brands upstairs
    # escalators and lifts join the floors: the same zones on both
    assert [(z.id, z.polygon.wkt) for z in ground.magnetic_zones] == [
        (z.id, z.polygon.wkt) for z in upper.magnetic_zones
    ]
    assert ground.boundary.equals(upper.boundary)


def test_levels_sort_by_ordinal_and_resolve_to_folders(tmp_path):
    site = write_two_levels(tmp_path / "s")
    levels = read_levels(site)
    assert levels.ids == ["1", "2"]  # listed upper first, sorted by ordinal
    assert level_folder(site, "2") == (site / "levels" / "2").resolve()
    assert read_levels(TINY_SITE) is None
    assert level_folder(TINY_SITE, None) == TINY_SITE


def test_a_command_for_one_level_says_which_levels_there_are(tmp_path):
    site = write_two_levels(tmp_path / "s")
    with pytest.raises(InputError, match="has levels 1, 2; choose one with --level"):
        level_folder(site, None)
    with pytest.raises(InputError, match="has no level '3'; its levels are 1, 2"):
        level_folder(site, "3")
    with pytest.raises(InputError, match="has one level; --level 1 does not apply"):
        level_folder(TINY_SITE, "1")
    with pytest.raises(SiteError, match="several levels; choose one with --level"):
        load_site(site)  # the list is not a floor plan


@pytest.mark.parametrize(
    "entry, problem",
    [
        ({"id": "3", "ordinal": 2, "path": "../outside"}, "is not a folder inside the site"),
        ({"id": "3", "ordinal": 2, "path": "/etc"}, "is not a folder inside the site"),
        ({"id": "3", "ordinal": 2, "path": "levels/none"}, "levels/none/site.json does not exist"),
        ({"id": "1", "ordinal": 2, "path": "levels/2"}, "id '1' is given to more than one level"),
        ({"id": "3", "ordinal": 0, "path": "levels/2"}, "ordinal 0 is given to more than one"),
        ({"id": "a/b", "ordinal": 2, "path": "levels/2"}, "must be a plain name"),
        ({"id": "3", "ordinal": 1.5, "path": "levels/2"}, "must be a whole number"),
        ({"id": "3", "ordinal": 2, "path": "."}, "is not a folder inside the site"),
        ("level 3", "must be an object with id, ordinal and path"),
    ],
)
def test_a_bad_level_list_names_the_level_and_the_problem(tmp_path, entry, problem):
    site = write_two_levels(tmp_path / "s")
    manifest = json.loads((site / "site.json").read_text())
    manifest["levels"] = [manifest["levels"][1], entry]
    (site / "site.json").write_text(json.dumps(manifest))
    with pytest.raises(SiteError) as caught:
        read_levels(site)
    assert any(problem in p for p in caught.value.problems), caught.value.problems
    result = run_cli("validate-site", site)
    assert result.returncode == 2 and problem in one_error_line(result)


def test_a_level_cannot_hold_levels(tmp_path):
    site = write_two_levels(tmp_path / "s")
    inner = json.loads((site / "site.json").read_text())
    (site / "levels" / "2" / "site.json").write_text(json.dumps(inner))
    with pytest.raises(SiteError, match="lists levels itself"):
        read_levels(site)


def test_an_empty_level_list_is_refused(tmp_path):
    site = write_two_levels(tmp_path / "s")
    empty = {"schema": "sweeploc.site", "schema_version": 2, "levels": []}
    (site / "site.json").write_text(json.dumps(empty))
    with pytest.raises(SiteError, match="levels: must be a non-empty list"):
        read_levels(site)


# -- commands that visit every level -------------------------------------------------------


def test_validate_site_checks_every_level(tmp_path):
    site = write_two_levels(tmp_path / "s")
    result = run_cli("validate-site", site, "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)["levels"]
    assert set(report) == {"1", "2"} and report["2"]["name"] == "tiny-upper"
    one = json.loads(run_cli("validate-site", site, "--level", "2", "--json").stdout)
    assert one["name"] == "tiny-upper"  # one level asked for: its report alone
    broken = json.loads((site / "levels" / "2" / "site.json").read_text())
    broken["landmarks"][0]["xy_m"] = [50, 50]
    (site / "levels" / "2" / "site.json").write_text(json.dumps(broken))
    result = run_cli("validate-site", site)
    assert result.returncode == 1 and "levels/2/site.json: 1 problem(s)" in result.stdout


def test_plan_draws_one_image_per_level(tmp_path):
    site = write_two_levels(tmp_path / "s")
    result = run_cli("plan", site, "--out", tmp_path / "plan.png")
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == [str(tmp_path / f"plan-level-{i}.png") for i in (1, 2)]
    assert all((tmp_path / f"plan-level-{i}.png").stat().st_size > 10_000 for i in (1, 2))
    result = run_cli("plan", site, "--level", "2", "--out", tmp_path / "upper.png")
    assert result.returncode == 0 and (tmp_path / "upper.png").is_file()


def test_build_site_builds_every_level(two_levels):
    result = run_cli("build-site", two_levels, "--sweeps", "2000", "--detector", "none", "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)["levels"]
    assert set(summary) == {"1", "2"} and all(s["reused"] for s in summary.values())


# -- data sets, eval and locate across levels -----------------------------------------------


@pytest.fixture(scope="module")
def two_level_dataset(two_levels, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("levels-data") / "set"
    result = run_cli(
        "make-dataset", two_levels, "--queries", "4", "--seed", "3", "--size", "320x240",
        "--duration-s", "3", "--out", out,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    return out


def test_make_dataset_takes_the_levels_in_turn(two_level_dataset, two_levels, tmp_path):
    listing = json.loads((two_level_dataset / "dataset.json").read_text())
    assert listing["site"] == "tiny-two" and listing["levels"] == ["1", "2"]
    assert [q["level"] for q in listing["queries"]] == ["1", "2", "1", "2"]
    for query in listing["queries"]:  # each clip shows its own level's boards
        truth = json.loads((two_level_dataset / query["path"] / "truth.json").read_text())
        seen = {b["landmark"] for f in truth["frames"] for b in f["landmarks"]}
        assert seen and all(lm.startswith("up-") == (query["level"] == "2") for lm in seen)
    result = run_cli(
        "make-dataset", two_levels, "--queries", "1", "--level", "2", "--size", "160x120",
        "--duration-s", "1.5", "--out", tmp_path / "upper", "--json",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert [q["level"] for q in json.loads(result.stdout)["queries"]] == ["2"]


def test_eval_chooses_each_querys_level_and_scores_the_choice(
    two_level_dataset, two_levels, tmp_path
):
    result = run_cli(
        "eval", two_level_dataset, "--site", two_levels, *ORACLE, "--jobs", "1",
        "--report", tmp_path / "r", "--json",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    metrics = report["variants"]["default"]
    assert report["site"]["name"] == "tiny-two"
    assert metrics["localized"] >= 3
    assert metrics["level_accuracy"] == 1.0  # the oracle sees nothing on the wrong level
    rows = [q["default"] for q in report["queries"].values()]
    assert {r["level"] for r in rows if r["success"]} == {"1", "2"}
    assert all(r["level"] == r["true_level"] for r in rows if r["success"])
    assert metrics["true_level_median_error_m"] == metrics["median_error_m"]  # chosen = given
    assert all(r["level_runs"][r["true_level"]]["success"] for r in rows if r["success"])
    assert (tmp_path / "r" / "runs" / "q001" / "levels" / "1").is_dir()  # a run per level


def test_eval_on_one_level_leaves_the_others_out(two_level_dataset, two_levels, tmp_path):
    result = run_cli(
        "eval", two_level_dataset, "--site", two_levels, "--level", "2", *ORACLE, "--jobs", "1",
        "--report", tmp_path / "r", "--json",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert sorted(report["queries"]) == ["q001", "q003"]
    assert {f["id"] for f in report["failed_queries"]} == {"q000", "q002"}
    assert "taken on level 1" in report["failed_queries"][0]["reason"]


def test_locate_reports_the_level_and_its_confidence(two_level_dataset, two_levels, tmp_path):
    clip = two_level_dataset / "q001"  # on level 2
    args = ("locate", clip / "video.mp4", clip / "compass.csv", "--site", two_levels, *ORACLE)
    result = run_cli(*args, "--work", tmp_path / "w", "--json")
    assert result.returncode == 0, result.stderr
    level = json.loads(result.stdout)["level"]
    assert level["id"] == "2" and level["chosen_by"] == "score" and level["confidence"] > 0.9
    assert level["scores"]["1"] is None  # nothing of level 1 is in view
    saved = json.loads((tmp_path / "w" / "location.json").read_text())
    assert saved["level"]["id"] == "2"
    given = run_cli(*args, "--level", "2", "--work", tmp_path / "w2", "--json")
    assert json.loads(given.stdout)["level"]["chosen_by"] == "given"
    text = run_cli(*args, "--work", tmp_path / "w")
    assert "level 2 (Upper), confidence" in text.stdout
    wrong = run_cli(*args, "--level", "9", "--work", tmp_path / "w3")
    assert wrong.returncode == 2 and "has no level '9'" in one_error_line(wrong)


def test_the_python_api_opens_a_site_with_levels(two_level_dataset, two_levels):
    import sweeploc_cli.api as sweeploc

    site = sweeploc.open_site(two_levels)
    assert isinstance(site, sweeploc.MultiLevelSite) and site.level_ids == ["1", "2"]
    clip = two_level_dataset / "q000"  # on level 1
    where = site.locate(
        clip / "video.mp4", clip / "compass.csv", stages={"detect": "oracle", "track": "iou"}
    )
    assert where.success and where.level["id"] == "1"
    assert isinstance(sweeploc.open_site(two_levels, level="2"), sweeploc.Site)


# -- the choice itself -----------------------------------------------------------------------


class _Fix:
    """What level_score reads of a Location."""

    def __init__(self, success, landmarks):
        self.success, self.landmarks = success, landmarks


def _lm(confidence, residual, inlier=True):
    return {"confidence": confidence, "residual_deg": residual, "inlier": inlier}


def test_more_sure_landmarks_that_agree_score_higher():
    good = level_score(_Fix(True, [_lm(0.99, 1.0), _lm(0.95, -2.0), _lm(0.9, 0.5)]))
    unsure = level_score(_Fix(True, [_lm(0.3, 1.0), _lm(0.2, -2.0), _lm(0.3, 0.5)]))
    scattered = level_score(_Fix(True, [_lm(0.99, 9.0), _lm(0.95, -8.0), _lm(0.9, 7.0)]))
    fewer = level_score(_Fix(True, [_lm(0.99, 1.0), _lm(0.95, -2.0)]))
    assert good > unsure and good > scattered and good > fewer
    # a sure landmark on its line: log(360 / (3 sqrt(2 pi))) at most, times p
    assert level_score(_Fix(True, [_lm(0.99, 0.0)])) == pytest.approx(
        math.log(0.99 * 360 / (3 * math.sqrt(2 * math.pi)) + 0.01)
    )
    # a sure landmark the fix leaves off its line counts against the level; an unsure one
    # hardly at all
    sure_outlier = _lm(0.95, 120.0, inlier=False)
    unsure_outlier = _lm(0.05, 120.0, inlier=False)
    base = [_lm(0.99, 1.0), _lm(0.95, -2.0), _lm(0.9, 0.5)]
    assert level_score(_Fix(True, [*base, sure_outlier])) == pytest.approx(good + math.log(0.05))
    assert level_score(_Fix(True, [*base, unsure_outlier])) == pytest.approx(
        good + math.log(0.95), abs=1e-6
    )
    assert level_score(_Fix(False, [_lm(0.99, 1.0)])) is None


def test_the_confidence_is_a_softmax_over_the_levels_and_chance(tmp_path):
    from sweeploc_cli.level_choice import CHANCE_SCORE

    levels = read_levels(write_two_levels(tmp_path / "s"))
    strong = _Fix(True, [_lm(0.99, 1.0), _lm(0.95, -2.0), _lm(0.9, 0.5), _lm(0.97, 0.2)])
    weak = _Fix(True, [_lm(0.5, 4.0), _lm(0.4, -5.0)])
    s1, s2 = level_score(weak), level_score(strong)
    assert s1 < CHANCE_SCORE < s2
    choice = choose_level(levels, {"1": weak, "2": strong})
    assert isinstance(choice, LevelChoice) and choice.level.id == "2" and choice.refused is None
    expected = math.exp(s2) / (math.exp(s1) + math.exp(s2) + math.exp(CHANCE_SCORE))
    assert choice.confidence == pytest.approx(expected)
    alone = choose_level(levels, {"1": None, "2": strong})
    assert alone.level.id == "2" and alone.scores["1"] is None
    assert alone.confidence == pytest.approx(1 / (1 + math.exp(CHANCE_SCORE - s2)))
    lost = choose_level(levels, {"1": _Fix(False, []), "2": None})
    assert lost.level.id == "1" and lost.confidence == 0.0


def test_a_fix_that_chance_explains_as_well_is_not_believed(tmp_path):
    from sweeploc_cli.level_choice import with_level
    from sweeploc_cli.site_runtime import Location

    levels = read_levels(write_two_levels(tmp_path / "s"))
    weak = Location(
        success=True, reason=None, xy_m=[1.0, 2.0], uncertainty_m=0.5, covariance_m2=None,
        crb_m=0.4, compass_bias_deg=1.0, compass_errors_deg=None,
        landmarks=[_lm(0.6, 2.0), _lm(0.5, -3.0)], intersections=[], method="robust",
        timings_s={}, stages={},
    )  # fmt: skip
    choice = choose_level(levels, {"1": None, "2": weak})
    assert choice.level.id == "2" and choice.confidence < 0.5
    assert "no level's landmarks explain the sweep" in choice.refused
    answer = with_level({"1": None, "2": weak}, choice)
    assert not answer.success and answer.xy_m is None and answer.reason == choice.refused
    assert answer.level["id"] == "2" and answer.level["chance_score"] == 8.0


def test_locate_build_builds_every_level_it_runs_on(two_level_dataset, tmp_path):
    from sweeploc_cli.sitebuild.tables import find_site_build

    site = write_two_levels(tmp_path / "unbuilt")
    clip = two_level_dataset / "q000"
    result = run_cli(
        "locate", clip / "video.mp4", clip / "compass.csv", "--site", site, *ORACLE, "--build",
        "--work", tmp_path / "w", "--json",
    )  # fmt: skip
    assert result.returncode in (0, 1), result.stderr  # built; localized or not
    assert all(find_site_build(load_site(folder))[0] for _, folder in level_folders(site))
