"""benchmarks/paper_experiments.py: the derived data sets, the landmark database subset, and
one experiment end to end on the tiny site (oracle detections)."""

import importlib.util
import json
import sys

import cv2
import numpy as np
import pytest
from helpers import REPO

from sweeploc_cli.models.site import load_site
from sweeploc_cli.sim.clip import SimParams
from sweeploc_cli.sim.dataset_writer import make_dataset
from sweeploc_cli.stagekit.detect_stage import DatabaseSubset, DetectorStage
from sweeploc_cli.vision.detector import LandmarkDetector

ORACLE = ("--stage", "detect=oracle", "--stage", "track=iou")


def _module(name):
    """A benchmarks/ script as a module (benchmarks/ is not a package)."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


datasets = _module("experiment_datasets")
experiments = _module("paper_experiments")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, built_tiny_site):
    out = tmp_path_factory.mktemp("data") / "tiny-2"
    params = SimParams(size=(160, 120), duration_s=2.0, sweep_deg=300)
    make_dataset(load_site(built_tiny_site), out, 2, seed=3, base=params)
    return out


def _truth(folder):
    return json.loads((folder / "truth.json").read_text())


def _video(path):
    """(frame count, (width, height), fps) read back with OpenCV."""
    capture = cv2.VideoCapture(str(path))
    count, size = 0, None
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        count, size = count + 1, (frame.shape[1], frame.shape[0])
    fps = capture.get(cv2.CAP_PROP_FPS)
    capture.release()
    return count, size, fps


def test_compass_noise_has_the_asked_std_and_keeps_the_rest(dataset, tmp_path):
    out = datasets.compass_noise_dataset(dataset, tmp_path / "noisy", 5.0, seed=1)
    assert json.loads((out / "dataset.json").read_text())["derived_from"]["args"] == [5.0, 0.0]
    diffs = []
    for q in ("q000", "q001"):
        t0, h0 = datasets.read_compass_csv(dataset / q / "compass.csv")
        t1, h1 = datasets.read_compass_csv(out / q / "compass.csv")
        np.testing.assert_array_equal(t0, t1)
        assert h1.min() >= 0 and h1.max() < 360
        diffs.append((h1 - h0 + 180) % 360 - 180)
        for name in ("video.mp4", "truth.json"):  # unchanged files are links to the source
            assert (out / q / name).is_symlink()
            assert (out / q / name).resolve() == (dataset / q / name).resolve()
    diffs = np.concatenate(diffs)
    assert len(diffs) > 150
    assert abs(diffs.mean()) < 1.0 and 4.3 < diffs.std() < 5.7
    again = datasets.compass_noise_dataset(dataset, tmp_path / "noisy", 5.0, seed=1)
    _, h2 = datasets.read_compass_csv(again / "q000" / "compass.csv")
    _, h1 = datasets.read_compass_csv(out / "q000" / "compass.csv")
    np.testing.assert_array_equal(h1, h2)  # seeded, and reused


def test_correlated_compass_noise_keeps_its_std_and_varies_slowly(dataset, tmp_path):
    out = datasets.compass_noise_dataset(dataset, tmp_path / "ou", 5.0, seed=2, correlation_s=0.5)
    _, h0 = datasets.read_compass_csv(dataset / "q000" / "compass.csv")
    _, h1 = datasets.read_compass_csv(out / "q000" / "compass.csv")
    noise = (h1 - h0 + 180) % 360 - 180
    # successive readings (0.02 s apart) differ by 5 sqrt(2 (1 - exp(-0.02 / 0.5))) = 1.4 deg
    # RMS, where white noise of the same std would differ by 5 sqrt(2) = 7.1
    assert 0.7 < np.sqrt(np.mean(np.diff(noise) ** 2)) < 2.5
    assert 1.5 < noise.std() < 9  # one 2 s clip holds only about 4 independent values


def test_trim_cuts_video_compass_and_truth_to_one_window(dataset, tmp_path):
    out = datasets.trimmed_dataset(dataset, tmp_path / "short", 1.0, seed=4, limit=1)
    entries = json.loads((out / "dataset.json").read_text())["queries"]
    assert [e["id"] for e in entries] == ["q000"] and entries[0]["frame_count"] == 30
    source, trimmed = _truth(dataset / "q000"), _truth(out / "q000")
    start = trimmed["derived"][-1]["trim"]["start_frame"]
    assert 0 <= start <= source["frame_count"] - 30
    assert _video(out / "q000" / "video.mp4")[:2] == (30, (160, 120))
    assert trimmed["frame_count"] == 30 and trimmed["duration_s"] == 1.0
    assert [f["index"] for f in trimmed["frames"]] == list(range(30))
    assert trimmed["frames"][7]["landmarks"] == source["frames"][start + 7]["landmarks"]
    assert trimmed["frames"][7]["t_s"] == pytest.approx(7 / 30, abs=1e-5)
    kept = [e for e in source["landmark_sequence"] if start <= e["frame"] < start + 30]
    assert [(e["landmark"], e["frame"]) for e in trimmed["landmark_sequence"]] == [
        (e["landmark"], e["frame"] - start) for e in kept
    ]
    t0, h0 = datasets.read_compass_csv(dataset / "q000" / "compass.csv")
    t1, h1 = datasets.read_compass_csv(out / "q000" / "compass.csv")
    assert 0 <= t1[0] < 0.05 and 1.0 - 0.05 < t1[-1] <= 1.0 + 1e-6
    inside = (t0 >= start / 30 - 1e-6) & (t0 <= start / 30 + 1.0 + 1e-6)
    np.testing.assert_allclose(t1, t0[inside] - start / 30, atol=1e-4)
    np.testing.assert_array_equal(h1, h0[inside])
    # frame 0 of the new video is frame `start` of the old one (re-encoded, so nearly equal)
    old = cv2.VideoCapture(str(dataset / "q000" / "video.mp4"))
    for _ in range(start + 1):
        frame_old = old.read()[1]
    frame_new = cv2.VideoCapture(str(out / "q000" / "video.mp4")).read()[1]
    assert np.abs(frame_old.astype(int) - frame_new).mean() < 6


def test_resize_scales_frames_boxes_and_camera(dataset, tmp_path):
    out = datasets.resized_dataset(dataset, tmp_path / "big", (320, 240), limit=1)
    count, size, fps = _video(out / "q000" / "video.mp4")
    source, scaled = _truth(dataset / "q000"), _truth(out / "q000")
    assert size == (320, 240) and count == source["frame_count"] and fps == source["fps"]
    camera = scaled["camera"]
    assert camera["size_px"] == [320, 240]
    assert camera["focal_px"] == pytest.approx(2 * source["camera"]["focal_px"], abs=1e-3)
    assert camera["principal_point_px"] == [159.5, 119.5]
    boards = [
        (a, b)
        for fa, fb in zip(source["frames"], scaled["frames"], strict=True)
        for a, b in zip(fa["landmarks"], fb["landmarks"], strict=True)
    ]
    assert boards
    for a, b in boards:
        x, y, w, h = a["box_xywh"]
        expected = [(x + 0.5) * 2 - 0.5, (y + 0.5) * 2 - 0.5, 2 * w, 2 * h]
        np.testing.assert_allclose(b["box_xywh"], expected, atol=0.011)
    assert (out / "q000" / "compass.csv").is_symlink()
    more = datasets.resized_dataset(dataset, tmp_path / "big", (320, 240), limit=2)
    listed = [e["id"] for e in json.loads((more / "dataset.json").read_text())["queries"]]
    assert listed == ["q000", "q001"]  # the missing query is added, the first one kept


class _Fixed(LandmarkDetector):
    """Always one box with fixed probabilities over 4 landmarks + background."""

    def __init__(self):
        super().__init__(["a", "b", "c", "d"])
        self.probs = np.array([[0.5, 0.2, 0.1, 0.1, 0.1]], np.float32)

    def detect(self, frame_bgr):
        return np.array([[0, 0, 10, 10]], np.float32), self.probs.copy()

    def classify(self, frame_bgr, boxes_xywh):
        return np.repeat(self.probs, len(boxes_xywh), 0)


def test_landmark_database_subset_moves_unknown_mass_to_background():
    subset = DatabaseSubset(_Fixed(), ["b", "d"])
    _, probs = subset.detect(None)
    np.testing.assert_allclose(probs, [[0, 0.2, 0, 0.1, 0.7]], atol=1e-6)
    np.testing.assert_allclose(subset.classify(None, np.zeros((2, 4))).sum(1), [1, 1], atol=1e-6)
    ids = [f"l{i}" for i in range(55)]
    stage = DetectorStage({"landmark_ratio": 0.2, "landmark_seed": 3})
    chosen = stage.database_landmarks(ids)
    assert len(chosen) == 11 and chosen == [i for i in ids if i in set(chosen)]
    assert stage.database_landmarks(ids) == chosen  # seeded
    assert (
        DetectorStage({"landmark_seed": 4, "landmark_ratio": 0.2}).database_landmarks(ids) != chosen
    )
    assert len(DetectorStage({"landmark_ratio": 0.0}).database_landmarks(ids)) == 2
    assert DetectorStage({}).database_landmarks(ids) is None  # the whole database: unchanged


def test_compass_noise_experiment_end_to_end(built_tiny_site, dataset, tmp_path):
    cfg = experiments.Config(
        site_dir=built_tiny_site.parent,
        site_name=built_tiny_site.name,
        queries=2,
        quick=True,
        jobs=1,
        base=dataset,
        cache=tmp_path / "data",
        out=tmp_path / "out",
        eval_args=ORACLE,
        log=lambda text: None,
    )
    records = experiments.run_experiments(cfg, ["fig21"], "test")
    rows = records["fig21"]["rows"]
    assert {(r["compass_noise_deg"], r["variant"]) for r in rows} == {
        (s, v) for s in (0.0, 4.0, 10.0) for v in ("sweeploc", "robust", "wo-opt")
    }
    for row in rows:
        assert row["queries"] == 2 and 0 <= row["success_rate"] <= 1
        assert row["identification_accuracy"] is not None
    assert any(r["mean_error_m"] is not None for r in rows)
    saved = json.loads((cfg.results / "fig21.json").read_text())
    assert saved["rows"] == json.loads(json.dumps(rows))
    tables = (cfg.results / "tables.md").read_text()
    assert "Fig. 21" in tables and "| 10.0 |" in tables
    assert (tmp_path / "data" / f"{dataset.name}-compass4" / "dataset.json").is_file()
