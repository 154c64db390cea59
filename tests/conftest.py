import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"
TINY_SITE = DATA / "tiny_site"
REPO = Path(__file__).parent.parent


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
    build_site(load_site(folder), sweeps=1000)
    return folder


def write_site(folder: Path, raw: dict) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "site.json").write_text(json.dumps(raw))
    return folder


def run_cli(*args, cwd=None):
    """Run `sweeploc ARGS` in a fresh interpreter, as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "sweeploc_cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd or REPO,
        timeout=300,
    )
