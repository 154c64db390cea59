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
