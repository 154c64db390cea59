"""Fixtures shared by the test modules; shared helpers live in helpers.py."""

import json
import shutil
from pathlib import Path

import pytest
from helpers import TINY_SITE
from hypothesis import settings

# Property tests draw the same examples on every run (CI must not flake), with no deadline:
# a shared 2-core machine can stall any single example.
settings.register_profile("sweeploc", derandomize=True, deadline=None)
settings.load_profile("sweeploc")


@pytest.fixture
def tiny_site_raw():
    return json.loads((TINY_SITE / "site.json").read_text())


@pytest.fixture
def tiny_site():
    from sweeploc_cli.models.site import load_site

    return load_site(TINY_SITE)


@pytest.fixture(scope="session")
def built_tiny_site(tmp_path_factory) -> Path:
    """A copy of the tiny site with a fresh (small) build, shared by the tests that only read it."""
    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.sitebuild.tables import build_site

    folder = tmp_path_factory.mktemp("built-site") / "tiny"
    shutil.copytree(TINY_SITE, folder, ignore=shutil.ignore_patterns("build"))
    build_site(load_site(folder), sweeps=2000)
    return folder


@pytest.fixture(scope="session")
def tiny_clip(tmp_path_factory, built_tiny_site) -> Path:
    """One simulated sweep of the tiny site at (3, 5) m (video.mp4, compass.csv, truth.json),
    rendered once for the tests that only read it."""
    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.sim.clip import SimParams, simulate_clip

    out = tmp_path_factory.mktemp("tiny-clip")
    params = SimParams(
        at=(3.0, 5.0), seed=5, size=(320, 240), duration_s=3.0, sweep_deg=300, direction="cw"
    )
    simulate_clip(load_site(built_tiny_site), params, out)
    return out


@pytest.fixture(scope="session")
def sift_tiny_site(tmp_path_factory, built_tiny_site) -> Path:
    """The built tiny site with a sift detector, indexed from its own survey at the clips'
    320x240 (at the site's 160x120 SIFT finds too little). Six photos a landmark: with four,
    one draw of the survey left the H.264 re-encoded sweep of test_serve one board short."""
    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.sim.survey import survey_site
    from sweeploc_cli.sitebuild.run import build_vision

    folder = tmp_path_factory.mktemp("sift-site") / "tiny"
    shutil.copytree(built_tiny_site, folder)
    survey_site(load_site(folder), folder / "survey", per_landmark=6, seed=0, size=(320, 240))
    build_vision(load_site(folder), folder / "build", ["sift"], survey_per_landmark=6)
    return folder
