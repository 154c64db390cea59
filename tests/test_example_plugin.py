"""The example plugin package (examples/sweeploc-example-plugin) installs with pip, registers
through its entry point, becomes the default locate stage by its declared preference, and
localizes a sweep."""

import json
import math
import os
import shutil
import subprocess
import sys

import pytest
from helpers import REPO, run_cli_subprocess

EXAMPLE = REPO / "examples" / "sweeploc-example-plugin"
TRUE_XY = (3.0, 5.0)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The example installed with pip into a folder of its own, as a user's pip would."""
    root = tmp_path_factory.mktemp("example-plugin")
    source, target = root / "source", root / "site-packages"
    # A copy: setuptools writes build/ and egg-info beside the sources it builds.
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
         "--target", str(target), str(source)],
        check=True, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    return {"PYTHONPATH": os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")])}


@pytest.fixture(scope="module")
def clip(tiny_clip):
    return tiny_clip


def test_the_installed_example_is_the_default_locate_stage(installed):
    result = run_cli_subprocess("stages", "--json", env=installed)
    assert result.returncode == 0, result.stderr
    rows = {(r["kind"], r["name"]): r for r in json.loads(result.stdout)["stages"]}
    example = rows[("locate", "least-squares")]
    assert example["module"] == "sweeploc_example.least_squares"
    assert example["default"] and example["preference"] > rows[("locate", "joint")]["preference"]
    assert not rows[("locate", "joint")]["default"]
    assert [s["name"] for s in example["settings"]] == ["sigma_deg", "bias_prior_deg"]


def test_without_it_joint_stays_the_default():
    result = run_cli_subprocess("stages", "--json")
    rows = {(r["kind"], r["name"]): r for r in json.loads(result.stdout)["stages"]}
    assert ("locate", "least-squares") not in rows
    assert rows[("locate", "joint")]["default"] and not rows[("locate", "robust")]["default"]


def test_the_example_localizes_a_sweep_by_default(installed, clip, built_tiny_site, tmp_path):
    result = run_cli_subprocess(
        "locate", clip / "video.mp4", clip / "compass.csv", "--site", built_tiny_site,
        "--stage", "detect=oracle", "--work", tmp_path / "run", "--json",
        "--set", "locate.sigma_deg=3",
        env=installed,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    location = json.loads(result.stdout)
    assert location["stages"]["locate"]["impl"] == "least-squares"
    assert location["method"] == "least-squares"
    assert math.dist(location["xy_m"], TRUE_XY) < 1.0
