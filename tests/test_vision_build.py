"""build-site's vision products: start-frame schedule, survey, detector caching, working size."""

import json
import shutil
import sys
import types

import cv2
import numpy as np
import pytest
from helpers import TINY_SITE

from sweeploc_cli.errors import InputError
from sweeploc_cli.models.site import load_site
from sweeploc_cli.models.video_source import VideoSource
from sweeploc_cli.sitebuild.detectors import current_detector
from sweeploc_cli.sitebuild.run import build_vision
from sweeploc_cli.sitebuild.tables import build_site, load_site_build
from sweeploc_cli.vision import detector as detector_module
from sweeploc_cli.vision.schedule import start_frames
from sweeploc_cli.vision.survey_data import SurveyData


def test_the_compass_schedule_puts_a_detection_in_every_window_of_the_turn():
    # A hold, a 200 degree turn with uneven speed, a hold: 240 frames.
    rng = np.random.default_rng(3)
    steps = np.concatenate([np.zeros(20), rng.uniform(0.2, 2.2, 200), np.zeros(20)])
    headings = (350.0 + np.cumsum(steps)) % 360  # crosses north
    hfov, fraction, max_gap = 60.0, 0.5, 30
    starts = start_frames(headings, hfov, fraction, max_gap)
    assert starts[0] == 0
    unwrapped = np.cumsum(steps)
    for a, b in zip(starts, starts[1:], strict=False):
        assert b - a <= max_gap
        # one frame before the next start, the camera had not yet turned the set fraction
        assert abs(unwrapped[b - 1] - unwrapped[a]) < fraction * hfov
    # every window of the configured turn (plus the one frame's turn that may overshoot it)
    # holds a start frame
    for first in range(len(headings)):
        reach = fraction * hfov + steps.max()
        window = np.flatnonzero(np.abs(unwrapped - unwrapped[first]) <= reach)
        window = window[window >= first]
        assert any(s in starts for s in window) or window[-1] == len(headings) - 1
    assert len(starts) < 25  # far fewer than frame-wise detection


@pytest.fixture
def site_copy(tmp_path):
    folder = tmp_path / "tiny"
    shutil.copytree(TINY_SITE, folder, ignore=shutil.ignore_patterns("build", "survey"))
    return folder


class _CountingFamily:
    """A stand-in detector family recording how often build() runs."""

    DETECTOR_VERSION = 1
    DEFAULT_PARAMS = {"size": 3}
    builds = 0

    @classmethod
    def build(cls, site, survey, out_dir, params, progress):
        cls.builds += 1
        advance = progress.task("indexing", len(survey.images))
        advance(len(survey.images), "done")
        (out_dir / "index.json").write_text(json.dumps({"photos": len(survey.images)}))
        return {"photos": len(survey.images)}


@pytest.fixture
def counting_family(monkeypatch):
    module = types.ModuleType("counting_family")
    for name in ("DETECTOR_VERSION", "DEFAULT_PARAMS", "build"):
        setattr(module, name, getattr(_CountingFamily, name))
    _CountingFamily.builds = 0
    monkeypatch.setitem(sys.modules, "counting_family", module)
    monkeypatch.setitem(detector_module.FAMILIES, "counting", "counting_family")
    return _CountingFamily


def test_build_renders_the_survey_once_and_caches_the_detector(site_copy, counting_family):
    site = load_site(site_copy)
    folder, _ = build_site(site, sweeps=300)
    first = build_vision(site, folder, ["counting"], survey_per_landmark=2)
    assert first[0]["survey_rendered"] and not first[0]["reused"]
    survey = SurveyData.load(first[0]["survey"], [lm.id for lm in site.landmarks])
    assert len(survey.images) >= 6 and len(survey.images[0].boxes)
    again = build_vision(site, folder, ["counting"], survey_per_landmark=2)
    assert again[0]["reused"] and not again[0]["survey_rendered"]
    assert counting_family.builds == 1
    build = load_site_build(site)
    info = current_detector(site, build, "counting")
    assert json.loads((info.folder / "index.json").read_text())["photos"] == len(survey.images)
    # Rebuilding the HMM tables keeps the detector; a bigger survey retrains it.
    build_site(site, sweeps=400)
    assert "counting" in load_site_build(site).detectors
    build_vision(site, folder, ["counting"], survey_per_landmark=3)
    assert counting_family.builds == 2


def test_a_missing_or_stale_detector_says_which_build_site_to_run(site_copy, counting_family):
    site = load_site(site_copy)
    folder, _ = build_site(site, sweeps=300)
    with pytest.raises(InputError, match="has no counting detector.*--detector counting"):
        current_detector(site, load_site_build(site), "counting")
    # The site's own survey (SITE/survey) is used as given, and an edit of it is noticed.
    own = site_copy / "survey"
    shutil.copytree(
        build_vision(site, folder, ["counting"], survey_per_landmark=1)[0]["survey"], own
    )
    summary = build_vision(site, folder, ["counting"], survey_per_landmark=1)[0]
    assert summary["survey"] == str(own) and not summary["survey_rendered"]
    next(iter((own / "images").glob("*.jpg"))).write_bytes(b"changed")
    with pytest.raises(InputError, match="survey of site tiny changed"):
        current_detector(site, load_site_build(site), "counting")


def test_a_survey_naming_an_unknown_landmark_is_refused(site_copy, counting_family):
    site = load_site(site_copy)
    folder, _ = build_site(site, sweeps=300)
    survey = build_vision(site, folder, ["counting"], survey_per_landmark=1)[0]["survey"]
    shutil.copytree(survey, site_copy / "survey")
    raw = json.loads((site_copy / "survey" / "annotations.json").read_text())
    raw["categories"][0]["name"] = "nowhere"
    (site_copy / "survey" / "annotations.json").write_text(json.dumps(raw))
    with pytest.raises(InputError, match="'nowhere' is not a landmark"):
        build_vision(site, folder, ["counting"], survey_per_landmark=1)


def test_a_huge_video_is_read_at_the_working_size(tmp_path):
    path = tmp_path / "big.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (640, 480))
    for i in range(5):
        writer.write(np.full((480, 640, 3), 40 * i, np.uint8))
    writer.release()
    video = VideoSource(path, max_side_px=320)
    assert (video.info.width, video.info.height) == (320, 240) and video.scale == 0.5
    shapes = {frame.shape for _, _, frame in video.frames()}
    assert shapes == {(240, 320, 3)}
    assert VideoSource(path).info.width == 640


@pytest.mark.slow
def test_locate_build_makes_the_survey_and_detector_then_localizes(site_copy, tmp_path):
    """`locate --build` on a never-built site: tables, survey, sift index, then a position."""
    from helpers import run_cli

    from sweeploc_cli.sim.clip import SimParams, simulate_clip

    clip = tmp_path / "clip"
    params = SimParams(
        at=(3.0, 5.0), seed=5, size=(320, 240), duration_s=3.0, sweep_deg=300, direction="cw"
    )
    simulate_clip(load_site(site_copy), params, clip)
    args = ["locate", clip / "video.mp4", clip / "compass.csv", "--site", site_copy]
    refused = run_cli(*args, "--work", tmp_path / "r0")
    assert refused.returncode == 2 and "has not been built" in refused.stderr
    done = run_cli(*args, "--build", "--stage", "detect=sift", "--work", tmp_path / "r1", "--json")
    assert "Traceback" not in done.stderr
    location = json.loads(done.stdout)
    assert location["stages"]["detect"]["impl"] == "sift"
    assert (site_copy / "build" / "detectors" / "sift" / "detector.json").is_file()
    if location["success"]:
        assert np.hypot(*(np.array(location["xy_m"]) - (3.0, 5.0))) < 3.0
    else:
        assert location["reason"]


class _BlindDetector(detector_module.LandmarkDetector):
    """Sees no board anywhere: what a video without landmarks gives a real detector."""

    def detect(self, frame_bgr):
        return detector_module.empty_detections(self.num_classes)

    def classify(self, frame_bgr, boxes_xywh):
        probs = np.zeros((len(boxes_xywh), self.num_classes), np.float32)
        probs[:, -1] = 1.0
        return probs


def test_a_video_without_landmarks_is_not_localized_with_the_reason(
    site_copy, counting_family, tmp_path
):
    from sweeploc_cli.core.hookspecs import hookimpl
    from sweeploc_cli.core.pipeline import run_pipeline
    from sweeploc_cli.core.registry import plugin_manager, stage_registry
    from sweeploc_cli.core.selection import resolve_selection
    from sweeploc_cli.core.workspace import Workspace
    from sweeploc_cli.query import Query, open_context
    from sweeploc_cli.sim.clip import SimParams, simulate_clip
    from sweeploc_cli.stagekit.detect_stage import DetectorStage

    sys.modules["counting_family"].load = lambda folder, ids, options: _BlindDetector(ids)

    class BlindStage(DetectorStage):
        name, family, version = "test-blind", "counting", 1

    class Plugin:
        @hookimpl
        def sweeploc_register_stages(self, register):
            register(BlindStage)

    site = load_site(site_copy)
    folder, _ = build_site(site, sweeps=300)
    build_vision(site, folder, ["counting"], survey_per_landmark=1)
    clip = tmp_path / "clip"
    simulate_clip(site, SimParams(at=(3.0, 5.0), seed=2, size=(160, 120), duration_s=2.0), clip)
    plugin = Plugin()
    plugin_manager().register(plugin, name="blind")
    try:
        registry = stage_registry()
        ctx = open_context(Query(site_copy, clip / "video.mp4", clip / "compass.csv"))
        selection = resolve_selection(registry, {"detect": "test-blind"}, build=ctx.build)
        result = run_pipeline(ctx, selection, Workspace(tmp_path / "run"), registry)
    finally:
        plugin_manager().unregister(plugin)
    detect = result.artifacts["detect"].data
    assert detect["detections"] == 0 and 0 < len(detect["frames_processed"]) < 60
    location = result.artifacts["locate"].data
    assert not location["success"]
    assert location["reason"] == "no landmark was recognised in the video"
