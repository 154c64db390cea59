"""The Python API: a warm Site loads its detector once; Location is exactly `locate --json`."""

import json

import pytest
from helpers import run_cli

import sweeploc_cli.api as sweeploc
from sweeploc_cli.errors import InputError
from sweeploc_cli.vision import sift_detector

ORACLE = {"detect": "oracle"}


def test_a_warm_site_loads_its_detector_once(sift_tiny_site, tiny_clip, monkeypatch):
    loads = []
    real = sift_detector.load
    monkeypatch.setattr(sift_detector, "load", lambda *a, **k: loads.append(a) or real(*a, **k))
    site = sweeploc.open_site(sift_tiny_site)
    for _ in range(3):
        where = site.locate(tiny_clip / "video.mp4", tiny_clip / "compass.csv")
        assert where.stages["detect"]["impl"] == "sift"
    assert len(loads) == 1
    other = sweeploc.open_site(sift_tiny_site)  # another Site loads its own
    other.locate(tiny_clip / "video.mp4", tiny_clip / "compass.csv")
    assert len(loads) == 2


def test_location_is_what_locate_json_prints(built_tiny_site, tiny_clip, tmp_path):
    site = sweeploc.open_site(built_tiny_site)
    where = site.locate(tiny_clip / "video.mp4", tiny_clip / "compass.csv", stages=ORACLE)
    cli = run_cli(
        "locate", tiny_clip / "video.mp4", tiny_clip / "compass.csv", "--site", built_tiny_site,
        "--stage", "detect=oracle", "--work", tmp_path / "run", "--json",
    )  # fmt: skip
    assert cli.returncode == 0, cli.stderr
    printed = json.loads(cli.stdout)
    ours = where.as_dict()
    for volatile in ("timings_s", "stages"):
        assert set(printed[volatile]) == set(ours[volatile])
        printed.pop(volatile), ours.pop(volatile)
    assert printed == ours
    assert where.success and where.xy_m == printed["xy_m"]
    stored = json.loads((tmp_path / "run" / "location.json").read_text())
    assert stored["xy_m"] == where.xy_m


def test_a_run_folder_caches_and_refuses_another_video(built_tiny_site, tiny_clip, tmp_path):
    site = sweeploc.open_site(built_tiny_site)
    args = (tiny_clip / "video.mp4", tiny_clip / "compass.csv")
    first = site.locate(*args, stages=ORACLE, work=tmp_path / "run")
    again = site.locate(*args, stages=ORACLE, work=tmp_path / "run")
    assert not any(s["cached"] for s in first.stages.values())
    assert all(s["cached"] for s in again.stages.values())
    assert (tmp_path / "run" / "run.json").is_file()
    (tmp_path / "other").mkdir()
    for name in ("video.mp4", "truth.json"):
        (tmp_path / "other" / name).write_bytes((tiny_clip / name).read_bytes())
    other = tmp_path / "other" / "video.mp4"
    with pytest.raises(InputError, match="belongs to"):
        site.locate(other, args[1], stages=ORACLE, work=tmp_path / "run")


def test_choices_are_checked_before_anything_is_read(built_tiny_site, tmp_path):
    site = sweeploc.open_site(built_tiny_site)
    with pytest.raises(InputError, match="unknown filter stage 'nope'"):
        site.locate(tmp_path / "missing.mp4", tmp_path / "missing.csv", stages={"filter": "nope"})
    with pytest.raises(InputError, match="must be >0"):
        site.selection(settings={"locate": {"sigma_deg": -1}})


def test_an_unbuilt_site_says_how_to_build_it(tmp_path):
    import shutil

    from helpers import TINY_SITE

    shutil.copytree(TINY_SITE, tmp_path / "tiny", ignore=shutil.ignore_patterns("build"))
    with pytest.raises(InputError, match="has not been built; run `sweeploc build-site"):
        sweeploc.open_site(tmp_path / "tiny")
