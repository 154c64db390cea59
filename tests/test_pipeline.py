"""The stage pipeline end to end: registry, caching, run-stage, triangulate, bad input."""

import json
import math
import shutil

import cv2
import numpy as np
import pytest
from helpers import TINY_SITE, one_error_line, run_cli
from stage_plugins import centroid

from sweeploc_cli.core.pipeline import run_pipeline
from sweeploc_cli.core.registry import plugin_manager, stage_registry
from sweeploc_cli.core.selection import resolve_selection
from sweeploc_cli.core.stage import Artifact
from sweeploc_cli.core.workspace import Workspace
from sweeploc_cli.errors import InputError
from sweeploc_cli.models.site import load_site
from sweeploc_cli.query import Query, open_context
from sweeploc_cli.sitebuild.tables import build_site

TRUE_XY = (3.0, 5.0)
ORACLE = ("--stage", "detect=oracle")


@pytest.fixture(scope="module")
def site_dir(built_tiny_site):
    return built_tiny_site


@pytest.fixture(scope="module")
def clip(tmp_path_factory, tiny_clip):
    """This module's own copy of the session's clip: its tests write run folders beside it."""
    out = tmp_path_factory.mktemp("pipeline-clip")
    for name in ("video.mp4", "compass.csv", "truth.json"):
        shutil.copy(tiny_clip / name, out / name)
    return out


def locate(clip, site_dir, *extra, work=None):
    work = work or clip / "run"
    return run_cli(
        "locate",
        clip / "video.mp4",
        clip / "compass.csv",
        "--site",
        site_dir,
        "--work",
        work,
        *extra,
    )


def test_stages_lists_every_builtin():
    result = run_cli("stages", "--json")
    assert result.returncode == 0, result.stderr
    found = {(s["kind"], s["name"]) for s in json.loads(result.stdout)["stages"]}
    for kind, name in [
        ("detect", "oracle"),
        ("track", "iou"),
        ("identify", "tenengrad"),
        ("filter", "hmm"),
        ("filter", "argmax"),
        ("locate", "ga"),
        ("locate", "de"),
        ("locate", "mean"),
        ("locate", "robust"),
        ("locate", "joint"),
    ]:
        assert (kind, name) in found
    oracle = next(s for s in json.loads(result.stdout)["stages"] if s["name"] == "oracle")
    assert not oracle["default"]


def test_every_conf_range_names_a_numeric_setting():
    registry = stage_registry()
    for kind in registry.stages:
        for name in registry.names(kind):
            cls = registry.get(kind, name)
            for key, allowed in cls.conf_ranges.items():
                default = cls.default_conf.get(key)
                if isinstance(default, str):  # a text setting's choices, "log|linear"
                    assert default in allowed.split("|"), (cls, key)
                else:
                    assert isinstance(default, int | float), (cls, key)


def test_settings_are_normalised_and_bounded():
    registry = stage_registry()
    selection = resolve_selection(
        registry,
        {"detect": "oracle", "locate": "ga"},
        {"detect": {"every_n_frames": 2.0, "box_noise_px": -0.0}},
    )
    conf = selection.confs["detect"]
    assert conf["every_n_frames"] == 2 and isinstance(conf["every_n_frames"], int)
    assert str(conf["box_noise_px"]) == "0.0"
    for bad in ({"every_n_frames": 1.5}, {"seed": -1}, {"min_box_px": 1e300}):
        with pytest.raises(InputError):
            resolve_selection(registry, {"detect": "oracle"}, {"detect": bad})
    with pytest.raises(InputError, match="1..100"):
        resolve_selection(
            registry, {"detect": "oracle", "locate": "ga"}, {"locate": {"tournament": 1000}}
        )


def test_an_artifact_written_twice_keeps_the_first_and_a_damaged_one_is_refused(tmp_path):
    workspace = Workspace(tmp_path / "run")
    manifest = {
        "kind": "filter",
        "impl": "x",
        "version": 1,
        "conf": {},
        "key": "k" * 64,
        "upstream": {},
        "inputs": {},
        "elapsed_s": 0.1,
        "created": "now",
    }
    workspace.save_artifact("filter", "x", "k" * 64, Artifact({"a": 1}), manifest)
    workspace.save_artifact("filter", "x", "k" * 64, Artifact({"a": 2}), manifest)  # a racing twin
    assert workspace.load_artifact("filter", "x", "k" * 64).data == {"a": 1}
    workspace.save_artifact("filter", "x", "k" * 64, Artifact({"a": 3}), manifest, replace=True)
    assert workspace.load_artifact("filter", "x", "k" * 64).data == {"a": 3}  # --force
    folder = workspace.stage_dir("filter", "x", "k" * 64)
    (folder / "filter.json").write_text("[1]")
    with pytest.raises(InputError, match="damaged"):
        workspace.load_artifact("filter", "x", "k" * 64)
    assert not list((tmp_path / "run").rglob(".partial-*"))


def test_locate_end_to_end_with_oracle(clip, site_dir):
    result = locate(clip, site_dir, *ORACLE, "--json")
    assert result.returncode == 0, result.stderr
    loc = json.loads(result.stdout)
    for key in (
        "success",
        "reason",
        "xy_m",
        "uncertainty_m",
        "landmarks",
        "compass_bias_deg",
        "timings_s",
    ):
        assert key in loc
    assert loc["success"]
    assert math.dist(loc["xy_m"], TRUE_XY) < 1.0
    assert len(loc["landmarks"]) >= 3
    assert {"id", "bearing_deg", "residual_deg"} <= set(loc["landmarks"][0])
    assert set(loc["timings_s"]) >= {"detect", "track", "identify", "filter", "locate"}
    assert json.loads((clip / "run" / "location.json").read_text())["xy_m"] == loc["xy_m"]
    # identify's turn rate at each key frame (locate's clock offset term) follows the truth's
    (identify,) = (clip / "run" / "identify").glob("*/identify.json")
    frames = json.loads((clip / "truth.json").read_text())["frames"]
    t = np.array([f["t_s"] for f in frames])
    heading = np.unwrap([f["heading_deg"] for f in frames], period=360.0)
    for obs in json.loads(identify.read_text())["observations"]:
        truth = np.interp(obs["t_s"], t, np.gradient(heading, t))
        assert obs["turn_rate_deg_per_s"] == pytest.approx(truth, abs=20.0), obs


def test_without_a_built_detector_locate_says_how_to_build_it(clip, site_dir):
    result = locate(clip, site_dir)
    assert result.returncode == 2
    line = one_error_line(result)
    assert "has no cnn detector" in line and "--detector cnn" in line


def _run(ctx, workspace, **settings):
    selection = resolve_selection(stage_registry(), {"detect": "oracle"}, settings)
    return run_pipeline(ctx, selection, workspace)


def test_second_run_is_cached_and_a_conf_change_reruns_only_downstream(clip, site_dir, tmp_path):
    ctx = open_context(Query(site_dir, clip / "video.mp4", clip / "compass.csv"))
    workspace = Workspace(tmp_path / "run")
    first = _run(ctx, workspace)
    assert not any(r.cached for r in first.records.values())
    again = _run(ctx, workspace)
    assert all(r.cached for r in again.records.values())
    assert again.artifacts["locate"].data == first.artifacts["locate"].data
    changed = _run(ctx, workspace, filter={"smoothing": 0.5})
    cached = {kind: r.cached for kind, r in changed.records.items()}
    assert cached == {
        "detect": True,
        "track": True,
        "identify": True,
        "filter": False,
        "locate": False,
    }
    forced = run_pipeline(
        ctx, resolve_selection(stage_registry(), {"detect": "oracle"}), workspace, force={"track"}
    )
    assert [k for k, r in forced.records.items() if not r.cached] == ["track"]
    # track's key did not change, so later stages still match their cached artifacts
    assert not list(tmp_path.rglob(".partial-*"))


def test_run_stage_swaps_the_filter_and_reruns_filter_and_locate(clip, site_dir, tmp_path):
    work = tmp_path / "run"
    assert locate(clip, site_dir, *ORACLE, work=work).returncode == 0
    result = run_cli("run-stage", "filter", work, "--stage", "filter=argmax", "--json")
    assert result.returncode == 0, result.stderr
    stages = json.loads(result.stdout)["stages"]
    assert stages["filter"]["impl"] == "argmax"
    assert [k for k, s in stages.items() if not s["cached"]] == ["filter", "locate"]
    assert (work / "filter").is_dir() and len(list((work / "filter").iterdir())) == 2


def test_run_folder_from_an_older_schema_is_refused(clip, site_dir, tmp_path):
    work = tmp_path / "run"
    assert locate(clip, site_dir, *ORACLE, work=work).returncode == 0
    run = json.loads((work / "run.json").read_text())
    (work / "run.json").write_text(json.dumps({**run, "schema_version": 0}))
    result = run_cli("run-stage", "locate", work)
    assert result.returncode == 2
    assert "older sweeploc" in one_error_line(result)


def test_a_throwaway_plugin_registers_and_runs(clip, site_dir, tmp_path):
    pm = plugin_manager()
    plugin = centroid
    pm.register(plugin, name="throwaway")
    try:
        registry = stage_registry()
        assert "test-centroid" in registry.names("locate")
        ctx = open_context(Query(site_dir, clip / "video.mp4", clip / "compass.csv"))
        selection = resolve_selection(
            registry, {"detect": "oracle", "locate": "test-centroid"}, {"locate": {"scale": 1}}
        )
        result = run_pipeline(ctx, selection, Workspace(tmp_path / "run"), registry)
        assert result.artifacts["locate"].data["success"]
        assert len(result.artifacts["locate"].data["xy_m"]) == 2
        assert list((tmp_path / "run" / "locate").glob("test-centroid-*/manifest.json"))
    finally:
        pm.unregister(plugin)
    assert "test-centroid" not in stage_registry().names("locate")


def test_triangulate_runs_filter_and_locate_on_given_bearings(site_dir, tmp_path):
    site = load_site(site_dir)
    observations = []
    for t, lm in enumerate(site.landmarks[:3]):
        dx, dy = lm.xy_m[0] - TRUE_XY[0], lm.xy_m[1] - TRUE_XY[1]
        observations.append(
            {"landmark": lm.id, "bearing_deg": math.degrees(math.atan2(dx, dy)), "t_s": float(t)}
        )
    obs = tmp_path / "obs.json"
    obs.write_text(json.dumps({"observations": observations}))
    result = run_cli("triangulate", obs, "--site", site_dir, "--json")
    assert result.returncode == 0, result.stderr
    loc = json.loads(result.stdout)
    assert loc["success"] and math.dist(loc["xy_m"], TRUE_XY) < 0.2
    # two landmarks in line with the user: bearings alone cannot place the user on that line
    north, south = site.landmarks[0], site.landmarks[2]
    on_line = [
        {
            "landmark": north.id,
            "bearing_deg": math.degrees(math.atan2(north.xy_m[0] - 5.0, north.xy_m[1] - 5.0)),
        },
        {
            "landmark": south.id,
            "bearing_deg": math.degrees(math.atan2(south.xy_m[0] - 5.0, south.xy_m[1] - 5.0)),
        },
    ]
    line = tmp_path / "line.json"
    line.write_text(
        "\ufeff" + json.dumps({"observations": on_line})
    )  # with a BOM, as Notepad writes
    degenerate = run_cli("triangulate", line, "--site", site_dir)
    assert degenerate.returncode == 1
    assert "does not determine the position" in one_error_line(degenerate)
    one = tmp_path / "one.json"
    one.write_text(json.dumps({"observations": observations[:1]}))
    failed = run_cli("triangulate", one, "--site", site_dir, "--json")
    assert failed.returncode == 1
    assert json.loads(failed.stdout)["success"] is False
    assert "fewer than 2" in one_error_line(failed)


def _truncated_copy(source, target):
    """The clip re-encoded as MJPEG AVI (readable without its index) and cut in half."""
    capture = cv2.VideoCapture(str(source))
    ok, frame = capture.read()
    size = (frame.shape[1], frame.shape[0])
    writer = cv2.VideoWriter(str(target), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, size)
    while ok:
        writer.write(frame)
        ok, frame = capture.read()
    writer.release()
    data = target.read_bytes()
    target.write_bytes(data[: len(data) // 2])
    return target


def _first_frames(source, target, count):
    """The first `count` frames of a clip (30 fps: 20 frames are 0.63 s)."""
    capture = cv2.VideoCapture(str(source))
    writer = None
    for _ in range(count):
        ok, frame = capture.read()
        if writer is None:
            size = (frame.shape[1], frame.shape[0])
            writer = cv2.VideoWriter(str(target), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, size)
        writer.write(frame)
    writer.release()
    capture.release()
    return target


def _compass(tmp_path, text):
    path = tmp_path / "compass.csv"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "case, expected",
    [
        ("missing_video", "does not exist"),
        ("corrupt_video", "cannot be read"),
        ("empty_compass", "is empty"),
        ("short_compass", "covers"),
        ("unordered_compass", "order"),
        ("radians_compass", "radians"),
        ("nan_compass", "not a finite number"),
        ("unknown_stage", "choose from"),
        ("unknown_setting", "has no such setting"),
        ("bad_setting_type", "expected a number within"),
        ("setting_out_of_range", "must be 0..1"),
        ("unbuilt_site", "has not been built"),
        ("truncated_video", "truncated"),
        ("prior_off_the_floor", "from the accessible floor"),
        ("prior_not_finite", "'nan' is not a finite number"),
        ("work_is_a_file", "cannot write"),
        ("plot_is_a_folder", "is a folder"),
        ("video_under_a_second", "a sweep needs at least 1 s"),
        ("missing_weights", "no file at"),
    ],
)
def test_bad_input_gives_one_clear_line(case, expected, clip, site_dir, tmp_path):
    video, compass, site = clip / "video.mp4", clip / "compass.csv", site_dir
    extra = list(ORACLE)
    if case == "missing_video":
        video = tmp_path / "nope.mp4"
    elif case == "corrupt_video":
        video = tmp_path / "video.mp4"
        video.write_text("not a video")
    elif case == "empty_compass":
        compass = _compass(tmp_path, "")
    elif case == "short_compass":
        compass = _compass(tmp_path, "t_s,heading_deg\n0,10\n0.5,20\n1.0,30\n")
    elif case == "unordered_compass":
        compass = _compass(tmp_path, "t_s,heading_deg\n0,10\n2,20\n1,30\n3,40\n")
    elif case == "radians_compass":
        rows = "".join(f"{t / 10},{t / 10}\n" for t in range(40))
        compass = _compass(tmp_path, "t_s,heading_deg\n" + rows)
    elif case == "nan_compass":
        compass = _compass(tmp_path, "t_s,heading_deg\n0,10\n1,nan\n2,30\n3,40\n")
    elif case == "unknown_stage":
        extra = ["--stage", "detect=nope"]
    elif case == "unknown_setting":
        extra += ["--set", "filter.no_such_key=1"]
    elif case == "bad_setting_type":
        extra += ["--set", "filter.smoothing=lots"]
    elif case == "setting_out_of_range":
        extra += ["--set", "detect.confusion=1.5"]
    elif case == "unbuilt_site":
        site = tmp_path / "fresh"
        shutil.copytree(TINY_SITE, site, ignore=shutil.ignore_patterns("build"))
    elif case == "truncated_video":
        video = _truncated_copy(clip / "video.mp4", tmp_path / "video.avi")
        shutil.copy(clip / "truth.json", tmp_path / "truth.json")
    elif case == "prior_off_the_floor":
        extra += ["--prior", "100,100,2"]
    elif case == "prior_not_finite":
        extra += ["--prior", "nan,5,1"]
    elif case == "plot_is_a_folder":
        extra += ["--plot", tmp_path]
    elif case == "video_under_a_second":
        video = _first_frames(clip / "video.mp4", tmp_path / "short.mp4", 20)
    elif case == "missing_weights":
        extra = ["--stage", "detect=cnn", "--set", f"detect.weights={tmp_path / 'none.pt'}"]
    work = tmp_path / "run"
    if case == "work_is_a_file":
        work.write_text("a file")
    result = run_cli("locate", video, compass, "--site", site, "--work", work, *extra)
    assert result.returncode == 2, result.stderr
    assert expected in one_error_line(result)
    assert work.is_file() if case == "work_is_a_file" else not work.exists()


def test_a_run_folder_used_with_a_reordered_site_recomputes_detect(clip, site_dir, tmp_path):
    work = tmp_path / "run"
    assert locate(clip, site_dir, *ORACLE, work=work).returncode == 0
    other = tmp_path / "reordered"
    shutil.copytree(site_dir, other, ignore=shutil.ignore_patterns("build"))
    raw = json.loads((other / "site.json").read_text())
    raw["landmarks"].reverse()
    (other / "site.json").write_text(json.dumps(raw))
    build_site(load_site(other), sweeps=500)
    result = locate(clip, other, *ORACLE, "--json", work=work)
    assert result.returncode == 0, result.stderr
    assert not any(s["cached"] for s in json.loads(result.stdout)["stages"].values())


def test_a_damaged_run_json_is_one_clear_line(clip, site_dir, tmp_path):
    work = tmp_path / "run"
    assert locate(clip, site_dir, *ORACLE, work=work).returncode == 0
    run = json.loads((work / "run.json").read_text())
    del run["selection"]
    (work / "run.json").write_text(json.dumps(run))
    result = run_cli("run-stage", "locate", work)
    assert result.returncode == 2
    assert "is damaged" in one_error_line(result)


def test_a_sensor_logger_compass_export_localizes_like_the_simple_log(clip, site_dir, tmp_path):
    rows = (clip / "compass.csv").read_text().splitlines()[1:]
    start_ns = 1_700_000_000_000_000_000
    lines = ["time,seconds_elapsed,magneticBearing"]
    for row in rows:
        t_s, heading = row.split(",")
        lines.append(f"{start_ns + int(float(t_s) * 1e9)},{t_s},{heading}")
    exported = tmp_path / "Compass.csv"
    exported.write_text("\n".join(lines) + "\n")
    simple = json.loads(locate(clip, site_dir, *ORACLE, "--json", work=tmp_path / "a").stdout)
    result = run_cli(
        "locate",
        clip / "video.mp4",
        exported,
        "--site",
        site_dir,
        "--work",
        tmp_path / "b",
        *ORACLE,
        "--json",
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["xy_m"] == pytest.approx(simple["xy_m"], abs=1e-6)
