"""What an install outside the checkout relies on: bundled sites by name, builds of installed
sites in the user cache, and a runtime install without torch."""

import importlib.util
import json
import shutil

from helpers import TINY_SITE, one_error_line, run_cli

from sweeploc_cli.models.site import bundled_site_names, load_site, resolve_site
from sweeploc_cli.sitebuild import tables
from sweeploc_cli.vision import detector


def test_bundled_sites_are_found_by_name_from_anywhere(tmp_path):
    assert {"food_plaza", "mall"} <= set(bundled_site_names())
    result = run_cli("validate-site", "mall", "--json", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    levels = json.loads(result.stdout)["levels"]  # the mall has two levels, both installed
    assert {k: v["landmarks"] for k, v in levels.items()} == {"1": 51, "2": 51}
    listed = json.loads(run_cli("sites", "--json", cwd=tmp_path).stdout)["sites"]
    assert {row["name"] for row in listed} >= {"food_plaza", "mall"}
    assert all(isinstance(row["built"], bool) for row in listed)


def test_a_folder_of_that_name_wins_over_the_bundled_site(tmp_path):
    shutil.copytree(TINY_SITE, tmp_path / "mall", ignore=shutil.ignore_patterns("build"))
    assert resolve_site("mall") != resolve_site(tmp_path / "mall")  # relative to cwd
    result = run_cli("validate-site", "mall", "--json", cwd=tmp_path)
    assert json.loads(result.stdout)["landmarks"] == len(load_site(TINY_SITE).landmarks)


def test_an_unknown_name_is_one_line(tmp_path):
    result = run_cli("validate-site", "no_such_venue", cwd=tmp_path)
    assert result.returncode == 2
    assert "no such site pack" in one_error_line(result)


def test_an_installed_site_builds_into_the_user_cache(tmp_path, monkeypatch):
    installed = tmp_path / "lib" / "site-packages" / "sweeploc_sites" / "tiny"
    shutil.copytree(TINY_SITE, installed, ignore=shutil.ignore_patterns("build"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    first, second = tables.default_build_dirs(load_site(installed))
    assert first.is_relative_to(tmp_path / "cache") and second == installed / "build"
    checkout = tables.default_build_dirs(load_site(TINY_SITE))
    assert checkout[0] == TINY_SITE / "build"


def _without_torch(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "torch" else real(name, *a)
    )


def test_without_torch_the_cnn_is_skipped_or_refused_with_the_install_hint(tmp_path, monkeypatch):
    _without_torch(monkeypatch)
    assert "sweeploc[train]" in detector.build_unavailable("cnn")
    assert detector.build_unavailable("sift") is None
    site = tmp_path / "tiny"
    shutil.copytree(TINY_SITE, site, ignore=shutil.ignore_patterns("build"))
    refused = run_cli("build-site", site, "--sweeps", "200", "--detector", "cnn")
    assert refused.returncode == 2
    assert "pip install 'sweeploc[train]'" in one_error_line(refused)
    built = run_cli("build-site", site, "--sweeps", "200", "--json")
    assert built.returncode == 0, built.stderr
    assert [d["detector"] for d in json.loads(built.stdout)["detectors"]] == ["sift"]
    assert "skipping the cnn detector" in built.stderr
