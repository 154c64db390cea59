"""A few runs of `sweeploc` in a fresh interpreter, as a user's shell starts it: the exit codes,
what goes to stdout and stderr, and that the plugins load through their entry points. Every
other CLI test runs in-process (helpers.run_cli)."""

import json

import pytest
from helpers import run_cli_subprocess


@pytest.fixture(scope="module")
def clip(tiny_clip):
    return tiny_clip


def test_help_and_version_exit_zero():
    help_ = run_cli_subprocess("--help")
    assert help_.returncode == 0 and "locate" in help_.stdout and not help_.stderr
    version = run_cli_subprocess("--version")
    assert version.returncode == 0 and version.stdout.startswith("sweeploc, version")


def test_stages_come_from_the_entry_points_of_a_fresh_process():
    result = run_cli_subprocess("stages", "--json")
    assert result.returncode == 0, result.stderr
    modules = {row["module"] for row in json.loads(result.stdout)["stages"]}
    assert "sweeploc_plugins.track_kcf" in modules


def test_bad_input_is_exit_2_and_one_line_on_stderr(tmp_path):
    result = run_cli_subprocess("validate-site", tmp_path / "nowhere")
    assert result.returncode == 2
    assert not result.stdout
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error:"), result.stderr
    assert "Traceback" not in result.stderr


def test_locate_prints_json_to_stdout_and_progress_to_stderr(clip, built_tiny_site, tmp_path):
    result = run_cli_subprocess(
        "locate", clip / "video.mp4", clip / "compass.csv", "--site", built_tiny_site,
        "--stage", "detect=oracle", "--work", tmp_path / "run", "--json",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    location = json.loads(result.stdout)
    assert location["success"] and len(location["xy_m"]) == 2
    assert "localizing" in result.stderr or "locate" in result.stderr


def test_a_sweep_that_cannot_be_localized_exits_1_with_the_reason(clip, built_tiny_site, tmp_path):
    result = run_cli_subprocess(
        "locate", clip / "video.mp4", clip / "compass.csv", "--site", built_tiny_site,
        "--stage", "detect=oracle", "--set", "detect.min_visible=1.0",
        "--set", "detect.min_box_px=10000", "--work", tmp_path / "run",
    )  # fmt: skip
    assert result.returncode == 1, result.stderr
    assert "not localized: no landmark was recognised" in result.stderr
