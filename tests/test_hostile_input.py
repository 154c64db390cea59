"""Hostile input (issue 12): each case one clear line, the right exit code, no traceback."""

import json
import shutil

import pytest
from helpers import TINY_SITE, one_error_line, run_cli

from sweeploc_cli.json_reader import JsonNestingError, parse_json

DEEP = "[" * 10_000 + "]" * 10_000  # json.loads raises RecursionError on it


def test_parse_json_turns_deep_nesting_into_a_value_error():
    with pytest.raises(JsonNestingError):
        parse_json(DEEP)
    assert isinstance(JsonNestingError("x"), ValueError)
    assert parse_json('{"a": [1, 2]}') == {"a": [1, 2]}


@pytest.fixture
def deep_site(tmp_path):
    site = tmp_path / "deep"
    site.mkdir()
    (site / "site.json").write_text(DEEP)
    return site


@pytest.mark.parametrize("command", ["validate-site", "simulate", "locate"])
def test_a_deeply_nested_site_json_is_one_line(command, deep_site, tmp_path):
    args = {
        "validate-site": [deep_site],
        "simulate": [deep_site, "--out", tmp_path / "out"],
        "locate": [tmp_path / "v.mp4", tmp_path / "c.csv", "--site", deep_site],
    }[command]
    result = run_cli(command, *args)
    assert result.returncode in (1, 2), result.stderr
    assert "nested too deeply" in (
        one_error_line(result) if command != "validate-site" else result.stdout + result.stderr
    )
    assert not (tmp_path / "out").exists()


def test_deeply_nested_observations_and_dataset_are_one_line(built_tiny_site, tmp_path):
    obs = tmp_path / "obs.json"
    obs.write_text(DEEP)
    result = run_cli("triangulate", obs, "--site", built_tiny_site)
    assert result.returncode == 2
    assert "nested too deeply" in one_error_line(result)
    data = tmp_path / "data"
    data.mkdir()
    (data / "dataset.json").write_text(DEEP)
    result = run_cli("eval", data, "--site", built_tiny_site, "--report", tmp_path / "r")
    assert result.returncode == 2
    assert "nested too deeply" in one_error_line(result)


def test_a_deeply_nested_setting_is_taken_as_text_and_refused(built_tiny_site, tmp_path):
    result = run_cli(
        "locate", tmp_path / "v.mp4", tmp_path / "c.csv", "--site", built_tiny_site,
        "--set", f"locate.sigma_deg={DEEP}",
    )  # fmt: skip
    assert result.returncode == 2
    line = one_error_line(result)
    assert "--set locate.sigma_deg: expected a number" in line and len(line) < 200


def test_a_deeply_nested_truth_fails_its_query_only(tmp_path, built_tiny_site):
    from sweeploc_cli.evaluate.dataset_reader import load_dataset

    data = tmp_path / "data"
    (data / "q1").mkdir(parents=True)
    for name in ("video.mp4", "compass.csv"):
        (data / "q1" / name).write_text("x")
    (data / "q1" / "truth.json").write_text(DEEP)
    (data / "dataset.json").write_text(
        json.dumps({"schema": "sweeploc.dataset", "queries": [{"id": "q1"}]})
    )
    (query,) = load_dataset(data).queries
    assert "nested too deeply" in query.problem


def test_a_tiny_site_copy_still_validates(tmp_path):
    shutil.copytree(TINY_SITE, tmp_path / "t", ignore=shutil.ignore_patterns("build"))
    assert run_cli("validate-site", tmp_path / "t").returncode == 0


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--seed", "-1"], "'--seed': -1 is not in the range"),
        (["--start-deg", "inf"], "--start-deg': 'inf' is not a finite number"),
        (["--start-deg", "nan"], "--start-deg': 'nan' is not a finite number"),
        (["--sweep-deg", "nan"], "--sweep-deg': 'nan' is not a finite number"),
        (["--size", "4000x2160"], "8,294,400 in all (4K), got 4000x2160"),
        (["--fps", "1e7", "--duration-s", "120", "--exposure-s", "0"], "--fps: must be positive"),
        (["--fps", "240", "--duration-s", "120", "--exposure-s", "0"], "more than 7200 frames"),
        (["--size", "16x16", "--duration-s", "120", "--fps", "1e7"], "--fps: must be positive"),
        (["--pedestrians", "100000"], "--pedestrians: at most 500"),
        (["--arm-radius-m", "1e9"], "--arm-radius-m: at most 2 m"),
    ],
)
def test_simulate_refuses_what_would_hang_or_crash(args, expected, tmp_path):
    """Issue 12, findings 1, 3, 5: one line, exit 2, and no output folder left behind."""
    out = tmp_path / "out"
    result = run_cli("simulate", TINY_SITE, "--out", out, *args)
    assert result.returncode == 2, result.stderr
    assert expected in one_error_line(result)
    assert not out.exists()


def test_make_dataset_refuses_a_negative_seed_without_leaving_a_folder(tmp_path):
    out = tmp_path / "data"
    result = run_cli("make-dataset", TINY_SITE, "--out", out, "--seed", "-1")
    assert result.returncode == 2 and "'--seed'" in one_error_line(result)
    assert not out.exists()


def test_random_positions_honour_the_clearance_or_refuse(tmp_path):
    """Issue 12, finding 8: without --at, an arm radius the floor plan has no room for was
    silently ignored (the sweep rendered 0.68 m from a wall)."""
    from helpers import write_site

    raw = json.loads((TINY_SITE / "site.json").read_text())
    raw["boundary"] = [[0, 0], [12, 0], [12, 3], [0, 3]]  # a 3 m wide corridor
    raw["obstacles"], raw["magnetic_zones"] = [], []
    raw["landmarks"] = [
        {**raw["landmarks"][0], "xy_m": [4, 3]},
        {**raw["landmarks"][2], "xy_m": [6, 0]},
    ]
    site = write_site(tmp_path / "corridor", raw)
    for command in ("simulate", "make-dataset"):
        out = tmp_path / command
        result = run_cli(command, site, "--out", out, "--arm-radius-m", "1.6")
        assert result.returncode == 2, result.stderr
        assert "1.75 m from every wall" in one_error_line(result)
        assert not out.exists()
    ok = run_cli("simulate", site, "--out", tmp_path / "ok", "--arm-radius-m", "1.2",
                 "--size", "64x48", "--duration-s", "1.5", "--json")  # fmt: skip
    assert ok.returncode == 0, ok.stderr
    x, y = json.loads(ok.stdout)["position_xy_m"]
    assert 1.35 - 1e-6 <= y <= 3 - 1.35 + 1e-6  # 1.2 m arm + 0.15 m from both walls


def test_survey_file_names_of_two_similar_ids_never_collide(tmp_path):
    """Issue 12, finding 9: ids a/b and a_b both wrote images/a_b_00.jpg."""
    from helpers import write_site

    raw = json.loads((TINY_SITE / "site.json").read_text())
    raw["landmarks"][0]["id"], raw["landmarks"][1]["id"] = "a/b", "a_b"
    site = write_site(tmp_path / "ids", raw)
    out = tmp_path / "survey"
    result = run_cli("survey", site, "--out", out, "--per-landmark", "1", "--size", "64x48")
    assert result.returncode == 0, result.stderr
    coco = json.loads((out / "annotations.json").read_text())
    names = [image["file_name"] for image in coco["images"]]
    assert len(names) == len(set(names)) == len(list((out / "images").iterdir()))
    assert "images/a_b_00.jpg" in names and any(n.startswith("images/a_b-") for n in names)


def test_a_folder_given_as_the_video_says_so(built_tiny_site, tiny_clip, tmp_path):
    result = run_cli("locate", tmp_path, tiny_clip / "compass.csv", "--site", built_tiny_site)
    assert result.returncode == 2
    assert "is a folder, not a video file" in one_error_line(result)


def test_a_compass_log_in_milliseconds_is_refused(built_tiny_site, tiny_clip, tmp_path):
    """Finding 13: times in ms under `t_s` spread 3 s of readings over 3,000 "s"."""
    lines = (tiny_clip / "compass.csv").read_text().splitlines()
    rows = [line.split(",") for line in lines[1:]]
    ms = "".join(f"{float(t) * 1000:.0f},{h}\n" for t, h in rows)
    log = tmp_path / "ms.csv"
    log.write_text(lines[0] + "\n" + ms)
    out = tmp_path / "run"
    result = run_cli(
        "locate", tiny_clip / "video.mp4", log, "--site", built_tiny_site, "--work", out
    )
    assert result.returncode == 2
    line = one_error_line(result)
    assert "ms.csv" in line and "0.5 s apart" in line
    assert not out.exists()


def test_compass_logs_that_never_end_or_are_too_large_are_refused(tmp_path):
    import os

    from sweeploc_cli.errors import InputError
    from sweeploc_cli.models.compass import MAX_COMPASS_BYTES, read_compass

    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="fifo.csv is not a regular file"):
        read_compass(fifo)
    big = tmp_path / "big.csv"
    with big.open("wb") as fh:  # sparse: no disk used
        fh.write(b"t_s,heading_deg\n0,1\n")
        fh.truncate(MAX_COMPASS_BYTES + 1)
    with pytest.raises(InputError, match="compass logs are read up to 16 MB"):
        read_compass(big)


def test_json_files_over_the_limit_or_endless_are_refused(tmp_path):
    import os

    from sweeploc_cli.json_reader import MAX_JSON_BYTES, JsonFileError, read_json_file

    big = tmp_path / "site.json"
    with big.open("wb") as fh:
        fh.write(b"{}")
        fh.truncate(MAX_JSON_BYTES + 1)
    with pytest.raises(JsonFileError, match="over 32 MB"):
        read_json_file(big)
    result = run_cli("validate-site", tmp_path)
    assert result.returncode == 2
    assert "over 32 MB, the limit of a JSON input" in one_error_line(result)
    with pytest.raises(JsonFileError, match="not a regular file"):
        read_json_file("/dev/zero")
    fifo = tmp_path / "obs.json"
    os.mkfifo(fifo)  # opening it would wait for a writer forever
    with pytest.raises(JsonFileError, match="not a regular file"):
        read_json_file(fifo)
    big.unlink()
    (tmp_path / "site.json").symlink_to("/dev/zero")
    assert "not a regular file" in one_error_line(run_cli("validate-site", tmp_path))


def _mjpeg(path, size, frames, fps):
    import cv2
    import numpy as np

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    frame = np.zeros((size[1], size[0], 3), np.uint8)
    for _ in range(frames):
        writer.write(frame)
    writer.release()
    return path


@pytest.mark.parametrize(
    ("size", "frames", "fps", "expected"),
    [
        ((10240, 5120), 2, 30, "more than 50 million pixels"),  # 52 MP, a 0.8 MB file
        ((16, 16), 7201, 60, "7201 frames over 120 s"),
        ((32, 32), 3, 0.01, "3 frames over 300 s"),
    ],
    ids=["frame-pixels", "frame-count", "duration"],
)
def test_a_video_over_the_limits_is_refused_before_decoding(
    size, frames, fps, expected, built_tiny_site, tiny_clip, tmp_path
):
    video = _mjpeg(tmp_path / "clip.avi", size, frames, fps)
    work = tmp_path / "run"
    result = run_cli(
        "locate", video, tiny_clip / "compass.csv", "--site", built_tiny_site, "--work", work
    )
    assert result.returncode == 2
    line = one_error_line(result)
    assert "clip.avi" in line and expected in line
    assert not work.exists()


def test_triangulate_without_observations_does_not_blame_a_video(built_tiny_site, tmp_path):
    obs = tmp_path / "obs.json"
    obs.write_text(json.dumps({"observations": []}))
    result = run_cli("triangulate", obs, "--site", built_tiny_site)
    assert result.returncode == 1  # a normal "not localized" result, as docs/triangulate.md says
    line = one_error_line(result)
    assert "no landmark was recognised in the observations" in line and "video" not in line


def test_coordinates_of_1e300_are_one_problem_each_without_warnings(tmp_path):
    """Issue 12, finding 10: bogus problems and a shapely overflow warning on stderr."""
    from helpers import write_site

    raw = json.loads((TINY_SITE / "site.json").read_text())
    raw["landmarks"][0]["xy_m"] = [1e300, 10]
    raw["landmarks"][1]["width_m"] = 1e300
    site = write_site(tmp_path / "huge", raw)
    result = run_cli("validate-site", site, "--json")
    assert result.returncode == 1
    problems = json.loads(result.stdout)["problems"]
    assert len(problems) == 2, problems
    assert all("within +-1e+06" in p for p in problems)
    assert "Warning" not in result.stderr and "overflow" not in result.stderr


def test_too_many_observations_are_one_line(built_tiny_site, tmp_path):
    obs = tmp_path / "obs.json"
    landmark = json.loads((built_tiny_site / "site.json").read_text())["landmarks"][0]["id"]
    items = [{"landmark": landmark, "bearing_deg": 1.0}] * 501
    obs.write_text(json.dumps({"observations": items}))
    result = run_cli("triangulate", obs, "--site", built_tiny_site)
    assert result.returncode == 2
    assert "has 501 observations; at most 500" in one_error_line(result)


def test_a_site_too_large_to_build_is_one_problem_per_section(tmp_path):
    from helpers import write_site

    raw = json.loads((TINY_SITE / "site.json").read_text())
    raw["landmarks"] = raw["landmarks"] * 700  # 2,800 entries, also 2,000+ duplicate ids
    raw["boundary"] = [[0, 0], *([[5, 5]] * 20_000), [10, 0]]
    raw["accessible_area"] = [raw["boundary"][:3]] * 1001
    site = write_site(tmp_path / "big", raw)
    result = run_cli("validate-site", site, "--json")
    assert result.returncode == 1
    problems = json.loads(result.stdout)["problems"]
    assert "landmarks: has 2,800 entries; a site is read up to 2,000" in problems
    assert "boundary: has 20,002 points; at most 10,000" in problems
    assert "accessible_area: has 1,001 polygons; at most 1,000" in problems


@pytest.mark.parametrize("logo_path", ["../outside.png", "/etc/hostname", "sub/../../outside.png"])
def test_a_logo_path_outside_the_site_folder_is_refused(logo_path, tmp_path):
    """Issue 12, finding 12: a logo path ../../outside.png validated."""
    import cv2
    import numpy as np
    from helpers import write_site

    cv2.imwrite(str(tmp_path / "outside.png"), np.full((20, 40, 3), 200, np.uint8))
    raw = json.loads((TINY_SITE / "site.json").read_text())
    raw["landmarks"][0]["logo"] = {"source": "image", "path": logo_path}
    site = write_site(tmp_path / "site", raw)
    result = run_cli("validate-site", site, "--json")
    assert result.returncode == 1
    (problem,) = json.loads(result.stdout)["problems"]
    assert "is outside the site folder" in problem


def test_a_decompression_bomb_logo_is_refused_without_decoding(tmp_path):
    """Issue 12, finding 7: a 20000x20000 PNG (1.1 MB) validated, taking 2.4 GB and 15 s."""
    import resource
    import time

    import numpy as np
    from helpers import write_site
    from PIL import Image

    Image.fromarray(np.zeros((20000, 20000), np.uint8)).save(tmp_path / "bomb.png", optimize=True)
    raw = json.loads((TINY_SITE / "site.json").read_text())
    raw["landmarks"][0]["logo"] = {"source": "image", "path": "bomb.png"}
    site = write_site(tmp_path / "site", raw)
    shutil.move(tmp_path / "bomb.png", site / "bomb.png")
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    started = time.perf_counter()
    result = run_cli("validate-site", site, "--json")
    assert time.perf_counter() - started < 5
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 500_000  # KB
    assert result.returncode == 1
    (problem,) = json.loads(result.stdout)["problems"]
    assert "more than 50,000,000 pixels" in problem
    assert "Warning" not in result.stderr


def test_a_survey_photo_too_big_is_one_line(tmp_path):
    from sweeploc_cli.errors import InputError
    from sweeploc_cli.vision.survey_data import SurveyImage

    path = tmp_path / "huge.png"
    import numpy as np
    from PIL import Image

    Image.fromarray(np.zeros((8000, 8000), np.uint8)).save(path)
    image = SurveyImage(path, 8000, 8000, np.zeros((0, 4)), np.zeros(0, int))
    with pytest.raises(InputError, match="more than 50 million pixels"):
        image.read()


def test_opencv_says_nothing_of_its_own_about_a_broken_logo(tmp_path):
    """In a shell, OpenCV's C++ logger printed "[ERROR:0] ... readHeader IHDR chunk shall be
    first" on stderr beside validate-site's report (run_cli cannot see C-level output)."""
    from helpers import run_cli_subprocess, write_site

    raw = json.loads((TINY_SITE / "site.json").read_text())
    site = write_site(tmp_path / "site", raw)
    (site / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\nJUNKJUNK")
    raw["landmarks"][0]["logo"] = {"source": "image", "path": "bad.png"}
    (site / "site.json").write_text(json.dumps(raw))
    result = run_cli_subprocess("validate-site", site)
    assert result.returncode == 1
    assert "cannot read image 'bad.png'" in result.stdout
    assert result.stderr == ""


def test_a_stage_kind_with_a_newline_is_quoted_in_its_one_line(built_tiny_site, tiny_clip):
    """Found by the long fuzz run: `--set 'a\\nb.seed=1'` split the error over two lines."""
    result = run_cli(
        "locate", tiny_clip / "video.mp4", tiny_clip / "compass.csv", "--site", built_tiny_site,
        "--set", "a\nb.seed=1",
    )  # fmt: skip
    assert result.returncode == 2
    assert "--set 'a\\nb'.*: unknown stage kind" in one_error_line(result)
