"""Bad-input corpus (issue 12): every command and every input it reads, refused the same way.

One table, one row per bad input. Each row builds its inputs in tmp_path, runs `sweeploc` in
this process (`helpers.run_cli`) and checks the standard of docs/reliability.md:

- the exit code: 2 for bad input, 1 for a run that did not localize;
- exactly one non-empty line on stderr, starting with `Error:` and naming the problem (the
  row's `word`: a file name, a flag, the offending value or key);
- no traceback, no warning, nothing on stdout;
- no partial output: nothing in tmp_path (the `--out`, `--work`, `--report` and `--plot`
  targets, a site's `build/`, a copied run folder) and nothing in the shared fixtures is
  added, removed or changed; in particular no `.partial-*` staging folder is left.

Three kinds of row follow another documented contract instead (see `check_*` below):
`NOT_LOCALIZED` (exit 1, the result on stdout, one `Error: not localized:` line),
`QUERY_FAILED` (`eval` reports a query it could not use on one line and in report.json, exit 1
when no query is left) and `PROBLEMS` (`validate-site` lists the problems of a pack on
stdout, exit 1).

A row that exposes a defect stays in the table, marked `bug="..."` (a strict xfail).

To add a row: `case(ID, lambda i: ARGV, CODE, WORD)`, where `i` is an `Inputs` (below) whose
helpers write the bad file into tmp_path and return its path, and ARGV the command line.
"""

# ruff: noqa: E501 - the corpus is a table, one row per line (between fmt: off and fmt: on)

from __future__ import annotations

import copy
import hashlib
import json
import random
import shutil
import warnings
from pathlib import Path

import pytest
from helpers import TINY_SITE, run_cli, run_cli_subprocess

ERROR = "error"
NOT_LOCALIZED = "not-localized"
QUERY_FAILED = "query-failed"
PROBLEMS = "problems"
DELETE = object()  # a value for `edit`: remove the key

NOISE = random.Random(12).randbytes(50_000)  # bytes that are no format at all
SIM = ("--size", "64x48", "--duration-s", "1.5")  # small and short, should a case ever run

GOOD_OBS = {
    "direction": "cw",
    "observations": [
        {"landmark": "north", "bearing_deg": 14.2, "t_s": 0.4},
        {"landmark": {"probs": {"stall": 0.8, "east": 0.2}}, "bearing_deg": 69.9, "t_s": 1.1},
        {"landmark": "south", "bearing_deg": 152.1, "t_s": 1.9},
    ],
}
GOOD_DATASET = {"schema": "sweeploc.dataset", "queries": [{"id": "q1"}]}
QUERY_FILES = ("video.mp4", "compass.csv", "truth.json")


def edit(obj, dotted: str, value):
    """Set (or with DELETE remove) the item at a dotted path such as `landmarks.0.width_m`."""
    *parents, last = dotted.split(".")
    for key in parents:
        obj = obj[int(key)] if isinstance(obj, list) else obj[key]
    key = int(last) if isinstance(obj, list) else last
    if value is DELETE:
        del obj[key]
    else:
        obj[key] = value


class Inputs:
    """What a row builds its command line from; every helper writes into tmp_path."""

    def __init__(self, tmp: Path, built_site: Path, clip: Path, good_run: Path):
        self.tmp, self.site, self.clip, self.good_run = tmp, built_site, clip, good_run
        self.video, self.compass = clip / "video.mp4", clip / "compass.csv"
        self.out, self.run, self.report = tmp / "out", tmp / "run", tmp / "report"
        self.plot = tmp / "plan.png"

    # -- plain files ---------------------------------------------------------------------

    def file(self, name: str, content: str | bytes = "") -> Path:
        path = self.tmp / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)
        return path

    def folder(self, name: str) -> Path:
        path = self.tmp / name
        path.mkdir(parents=True)
        return path

    def missing(self, name: str) -> Path:
        return self.tmp / name

    # -- videos --------------------------------------------------------------------------

    def truncated_video(self, name="truncated.mp4") -> Path:
        return self.file(name, self.video.read_bytes()[:20_000])

    def written_video(self, name: str, frames: int) -> Path:
        """An mp4v clip of `frames` grey 64x48 frames at 30 fps (0: a container, no frames)."""
        import cv2
        import numpy as np

        path = self.tmp / name
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (64, 48))
        for k in range(frames):
            writer.write(np.full((48, 64, 3), 8 * k % 256, np.uint8))
        writer.release()
        return path

    def image(self, name: str) -> Path:
        import cv2
        import numpy as np

        ok, png = cv2.imencode(".png", np.zeros((48, 64, 3), np.uint8))
        assert ok
        return self.file(name, png.tobytes())

    # -- compass logs --------------------------------------------------------------------

    def compass_rows(self) -> list[str]:
        return self.compass.read_text().splitlines()

    def compass_with(self, row: int, text: str, name="compass.csv") -> Path:
        """The clip's log with file row `row` (the header is row 1) replaced by `text`."""
        lines = self.compass_rows()
        lines[row - 1] = text
        return self.file(name, "\n".join(lines) + "\n")

    def compass_time(self, row: int, t_s: str, name="compass.csv") -> Path:
        lines = self.compass_rows()
        heading = lines[row - 1].split(",")[1]
        lines[row - 1] = f"{t_s},{heading}"
        return self.file(name, "\n".join(lines) + "\n")

    def compass_head(self, rows: int, name="compass.csv") -> Path:
        return self.file(name, "\n".join(self.compass_rows()[:rows]) + "\n")

    def compass_shifted(self, dt_s: float, name="compass.csv") -> Path:
        header, *rows = self.compass_rows()
        shifted = [f"{float(t) + dt_s:.4f},{h}" for t, h in (r.split(",") for r in rows)]
        return self.file(name, "\n".join([header, *shifted]) + "\n")

    # -- site packs ----------------------------------------------------------------------

    def fresh_site(self, name="site") -> Path:
        """A copy of tests/data/tiny_site without a build."""
        folder = self.tmp / name
        shutil.copytree(TINY_SITE, folder, ignore=shutil.ignore_patterns("build"))
        return folder

    def site_with(self, *edits, name="site") -> Path:
        """A fresh tiny site with (dotted path, value) pairs applied to its site.json."""
        folder = self.fresh_site(name)
        raw = json.loads((folder / "site.json").read_text())
        for dotted, value in zip(edits[::2], edits[1::2], strict=True):
            edit(raw, dotted, value)
        (folder / "site.json").write_text(json.dumps(raw))
        return folder

    def site_with_file(self, file_name: str, content: str, *edits) -> Path:
        """A fresh tiny site holding `file_name` (e.g. a logo) and with `edits` applied."""
        folder = self.site_with(*edits)
        (folder / file_name).write_text(content)
        return folder

    def site_text(self, content: str | bytes, name="site") -> Path:
        folder = self.folder(name)
        self.file(f"{name}/site.json", content)
        return folder

    def changed_built_site(self) -> Path:
        """A copy of the built tiny site whose site.json was edited after the build."""
        folder = self.tmp / "built"
        shutil.copytree(self.site, folder)
        path = folder / "site.json"
        path.write_text(path.read_text().replace("fast tests", "fast tests, edited"))
        return folder

    # -- observations, data sets, run folders --------------------------------------------

    def obs_with(self, *edits) -> Path:
        obs = copy.deepcopy(GOOD_OBS)
        for dotted, value in zip(edits[::2], edits[1::2], strict=True):
            edit(obs, dotted, value)
        return self.file("obs.json", json.dumps(obs))

    def obs(self, content) -> Path:
        text = content if isinstance(content, (str, bytes)) else json.dumps(content)
        return self.file("obs.json", text)

    def dataset(self, listing=GOOD_DATASET, files=QUERY_FILES, folders=("q1",), **texts) -> Path:
        """A data set folder: `dataset.json` (a dict, a text, or None for none), each query
        folder with `files` copied from the clip, and `texts` (name=content) written into q1."""
        folder = self.folder("data")
        for query in folders:
            (folder / query).mkdir()
            for name in files:
                shutil.copy(self.clip / name, folder / query / name)
        for name, content in texts.items():
            (folder / "q1" / f"{name}.{'csv' if name == 'compass' else 'json'}").write_text(content)
        if listing is not None:
            text = listing if isinstance(listing, str) else json.dumps(listing)
            (folder / "dataset.json").write_text(text)
        return folder

    def copy_of_clip(self, name: str) -> Path:
        """The tiny clip copied to tmp_path/NAME (another video file); its video's path."""
        shutil.copytree(self.clip, self.tmp / name)
        return self.tmp / name / "video.mp4"

    def run_copy(self) -> Path:
        shutil.copytree(self.good_run, self.run)
        return self.run

    def run_json_text(self, text: str) -> Path:
        run = self.run_copy()
        (run / "run.json").write_text(text)
        return run

    def run_without(self, kind: str) -> Path:
        """A copy of a good run folder without the artifacts of stage `kind`."""
        run = self.run_copy()
        shutil.rmtree(run / kind)
        return run

    def run_with(self, *edits) -> Path:
        """A copy of a good run folder with (dotted path, value) pairs applied to run.json."""
        run = self.run_copy()
        saved = json.loads((run / "run.json").read_text())
        for dotted, value in zip(edits[::2], edits[1::2], strict=True):
            edit(saved, dotted, value)
        (run / "run.json").write_text(json.dumps(saved))
        return run

    # -- command lines -------------------------------------------------------------------

    def locate(self, video=None, compass=None, *extra, site=None) -> list:
        return [
            "locate", video or self.video, compass or self.compass, "--site", site or self.site,
            "--stage", "detect=oracle", "--work", self.run, "--plot", self.plot, *extra,
        ]  # fmt: skip

    def sim(self, *extra, site=None) -> list:
        return ["simulate", site or TINY_SITE, "--out", self.out, *SIM, *extra]

    def dataset_cmd(self, *extra, site=None) -> list:
        cmd = ["make-dataset", site or TINY_SITE, "--out", self.out, "--queries", "1", *SIM]
        return [*cmd, *extra]

    def survey(self, *extra, site=None) -> list:
        cmd = ["survey", site or TINY_SITE, "--out", self.out, "--per-landmark", "1"]
        return [*cmd, "--size", "64x48", *extra]

    def build(self, *extra, site=None) -> list:
        site = site or self.fresh_site()
        return ["build-site", site, "--sweeps", "300", "--detector", "none", *extra]

    def tri(self, obs=None, *extra, site=None) -> list:
        obs = obs or self.obs(GOOD_OBS)
        return ["triangulate", obs, "--site", site or self.site, "--plot", self.plot, *extra]

    def stage(self, kind: str, run=None, *extra) -> list:
        return ["run-stage", kind, run or self.run_copy(), "--plot", self.plot, *extra]

    def eval(self, data=None, *extra, site=None) -> list:
        return [
            "eval", data or self.dataset(), "--site", site or self.site, "--stage", "detect=oracle",
            "--jobs", "1", "--plots", "none", "--report", self.report, *extra,
        ]  # fmt: skip

    def demo(self, *extra, site=None) -> list:
        return ["demo", "--site", site or self.fresh_site(), "--out", self.tmp / "demo", *extra]


def case(case_id, build, code, word, mode=ERROR, bug=None):
    marks = [pytest.mark.xfail(strict=True, reason=f"BUG: {bug}")] if bug else []
    return pytest.param(build, code, word, mode, id=case_id, marks=marks)


# fmt: off
VIDEO = [
    case("locate-video-missing", lambda i: i.locate(i.missing("gone.mp4")), 2, "gone.mp4 does not exist"),
    case("locate-video-is-a-folder", lambda i: i.locate(i.folder("clip.mp4")), 2, "is a folder"),
    case("locate-video-empty-file", lambda i: i.locate(i.file("empty.mp4")), 2, "empty.mp4 cannot be read"),
    case("locate-video-text-renamed-mp4", lambda i: i.locate(i.file("notes.mp4", "not a video\n")), 2, "notes.mp4 cannot be read"),
    case("locate-video-random-bytes", lambda i: i.locate(i.file("noise.mp4", NOISE)), 2, "noise.mp4 cannot be read"),
    case("locate-video-truncated-mp4", lambda i: i.locate(i.truncated_video()), 2, "truncated.mp4 cannot be read"),
    case("locate-video-zero-frames", lambda i: i.locate(i.written_video("zero.mp4", 0)), 2, "zero.mp4"),
    case("locate-video-one-frame", lambda i: i.locate(i.written_video("one.mp4", 1)), 2, "a sweep needs at least 1 s"),
    case("locate-video-shorter-than-1s", lambda i: i.locate(i.written_video("short.mp4", 10)), 2, "short.mp4 is 0.30 s long"),
    case("locate-video-is-a-png", lambda i: i.locate(i.image("photo.png")), 2, "photo.png has a single frame"),
    case("locate-video-png-renamed-mp4", lambda i: i.locate(i.image("photo.mp4")), 2, "photo.mp4 has a single frame"),
]

COMPASS = [
    case("compass-missing", lambda i: i.locate(None, i.missing("gone.csv")), 2, "gone.csv not found"),
    case("compass-is-a-folder", lambda i: i.locate(None, i.folder("log.csv")), 2, "is a folder"),
    case("compass-empty", lambda i: i.locate(None, i.file("compass.csv")), 2, "is empty"),
    case("compass-header-only", lambda i: i.locate(None, i.compass_head(1)), 2, "has a header but no readings"),
    case("compass-one-reading", lambda i: i.locate(None, i.compass_head(2)), 2, "has only 1 reading"),
    case("compass-unknown-header", lambda i: i.locate(None, i.file("c.csv", "time,angle\n0,1\n1,2\n")), 2, "unknown header 'time,angle'"),
    case("compass-heading-not-a-number", lambda i: i.locate(None, i.compass_with(4, "0.07,abc")), 2, "row 4: heading_deg 'abc' is not a number"),
    case("compass-time-not-a-number", lambda i: i.locate(None, i.compass_time(4, "soon")), 2, "row 4: t_s 'soon' is not a number"),
    case("compass-heading-nan", lambda i: i.locate(None, i.compass_with(4, "0.07,nan")), 2, "'nan', not a finite number"),
    case("compass-heading-inf", lambda i: i.locate(None, i.compass_with(4, "0.07,inf")), 2, "'inf', not a finite number"),
    case("compass-heading-overflows", lambda i: i.locate(None, i.compass_with(4, "0.07,1e400")), 2, "'1e400', not a finite number"),
    case("compass-time-nan", lambda i: i.locate(None, i.compass_time(4, "nan")), 2, "row 4: t_s"),
    case("compass-times-go-backwards", lambda i: i.locate(None, i.compass_time(4, "-1")), 2, "row 4: timestamp -1.0000 s is out of order"),
    case("compass-time-duplicated", lambda i: i.locate(None, i.compass_time(4, i.compass_rows()[2].split(",")[0])), 2, "is duplicated"),
    case("compass-row-too-long", lambda i: i.locate(None, i.compass_with(4, "0.07,95,3")), 2, "row 4: 3 values but the header has 2 columns"),
    case("compass-row-too-short", lambda i: i.locate(None, i.compass_with(4, "0.07")), 2, "row 4: 1 value but the header has 2 columns"),
    case("compass-binary-garbage", lambda i: i.locate(None, i.file("c.csv", b"\x89PNG\r\n\x1a\n\xff\xfe" + NOISE[:3000])), 2, "not a UTF-8 text CSV file"),
    case("compass-utf16", lambda i: i.locate(None, i.file("c.csv", "t_s,heading_deg\n0,1\n1,2\n".encode("utf-16"))), 2, "not a UTF-8 text CSV file"),
    case("compass-sensorlogger-bad-bearing", lambda i: i.locate(None, i.file("Compass.csv", "time,seconds_elapsed,magneticBearing\n0,0,10\n0,1,north\n0,2,12\n")), 2, "row 3: magneticBearing 'north' is not a number"),
    case("compass-ends-before-the-video", lambda i: i.locate(None, i.compass_head(40)), 2, "but the video runs 0.00-2.97 s"),
    case("compass-starts-after-the-video", lambda i: i.locate(None, i.compass_shifted(1.0)), 2, "covers 1.00-4.00 s"),
    case("compass-offset-moves-it-off-the-video", lambda i: i.locate(None, None, "--compass-offset-s", "5"), 2, "covers 5.00-8.00 s"),
    case("compass-offset-nan", lambda i: i.locate(None, None, "--compass-offset-s", "nan"), 2, "'nan' is not a finite number"),
    case("compass-offset-out-of-range", lambda i: i.locate(None, None, "--compass-offset-s", "1e9"), 2, "'--compass-offset-s'"),
    case("compass-offset-not-a-number", lambda i: i.locate(None, None, "--compass-offset-s", "later"), 2, "'--compass-offset-s'"),
]

SITE = [
    case("validate-site-missing-folder", lambda i: ["validate-site", i.missing("nowhere")], 2, "no such site pack"),
    case("validate-site-no-site-json", lambda i: ["validate-site", i.folder("empty")], 2, "no such site pack"),
    case("validate-site-invalid-json", lambda i: ["validate-site", i.site_text('{"schema": "sweeploc.site",')], 2, "not valid JSON"),
    case("validate-site-empty-site-json", lambda i: ["validate-site", i.site_text("")], 2, "not valid JSON"),
    case("validate-site-top-level-list", lambda i: ["validate-site", i.site_text("[1, 2]")], 2, "top level must be a JSON object"),
    case("validate-site-binary-site-json", lambda i: ["validate-site", i.site_text(b"\xff\xd8\xff\xe0\x00JFIF")], 2, "cannot read"),
    case("validate-site-site-json-is-a-folder", lambda i: ["validate-site", i.folder("site/site.json").parent], 2, "Is a directory"),
    case("validate-site-misspelled-bundled-name", lambda i: ["validate-site", "food_plazza"], 2, "food_plazza"),
    case("simulate-site-json-path-invalid-json", lambda i: i.sim(site=i.site_text("{oops") / "site.json"), 2, "not valid JSON"),
    case("simulate-site-wrong-type", lambda i: i.sim(site=i.site_with("landmarks.0.width_m", "wide")), 2, "landmarks[0].width_m: must be a number, got 'wide'"),
    case("simulate-site-bool-for-number", lambda i: i.sim(site=i.site_with("landmarks.0.width_m", True)), 2, "landmarks[0].width_m: must be a number, got True"),
    case("simulate-site-landmarks-not-a-list", lambda i: i.sim(site=i.site_with("landmarks", {"a": 1})), 2, "landmarks: must be a list"),
    case("simulate-site-landmark-not-an-object", lambda i: i.sim(site=i.site_with("landmarks.0", "north")), 2, "landmarks[0]: must be an object"),
    case("simulate-site-duplicate-landmark-id", lambda i: i.sim(site=i.site_with("landmarks.1.id", "north")), 2, "duplicate id 'north'"),
    case("simulate-site-duplicate-obstacle-id", lambda i: i.sim(site=i.site_with("obstacles.1.id", "pillar")), 2, "duplicate id 'pillar'"),
    case("simulate-site-id-not-a-string", lambda i: i.sim(site=i.site_with("landmarks.0.id", 5)), 2, "landmarks[0].id: must be a non-empty string"),
    case("simulate-site-missing-logo-file", lambda i: i.sim(site=i.site_with("landmarks.0.logo", {"source": "image", "path": "logos/missing.png"})), 2, "cannot read image 'logos/missing.png'"),
    case("simulate-site-logo-not-an-image", lambda i: i.sim(site=i.site_with_file("logo.png", "not a png", "landmarks.0.logo", {"source": "image", "path": "logo.png"})), 2, "cannot read image 'logo.png'"),
    case("simulate-site-logo-source-unknown", lambda i: i.sim(site=i.site_with("landmarks.0.logo", {"source": "clipart"})), 2, "must be 'simple-icons' or 'image', got 'clipart'"),
    case("simulate-site-bad-logo-colour", lambda i: i.sim(site=i.site_with("landmarks.0.logo.color", "red")), 2, "must be '#RRGGBB', got 'red'"),
    case("survey-site-unknown-slug", lambda i: i.survey(site=i.site_with("landmarks.0.logo.slug", "nosuchbrand")), 2, "unknown simple-icons slug 'nosuchbrand'"),
    case("survey-site-no-landmarks", lambda i: i.survey(site=i.site_with("landmarks", [])), 2, "a site needs at least one landmark"),
    case("make-dataset-site-wrong-schema", lambda i: i.dataset_cmd(site=i.site_with("schema", "other.thing")), 2, "must be 'sweeploc.site', got 'other.thing'"),
    case("make-dataset-site-camera-not-an-object", lambda i: i.dataset_cmd(site=i.site_with("camera", [1, 2])), 2, "camera: must be an object"),
    case("build-site-site-newer-version", lambda i: i.build(site=i.site_with("schema_version", 99)), 2, "unsupported version 99"),
    case("build-site-site-no-boundary", lambda i: i.build(site=i.site_with("boundary", DELETE)), 2, "boundary: must be a list"),
    case("build-site-site-self-intersecting", lambda i: i.build(site=i.site_with("boundary", [[0, 0], [10, 10], [10, 0], [0, 10]])), 2, "Self-intersection"),
    case("build-site-site-nan-field-of-view", lambda i: i.build(site=i.site_with("camera.hfov_deg", float("nan"))), 2, "camera.hfov_deg: must be finite"),
    case("build-site-site-bad-size-px", lambda i: i.build(site=i.site_with("camera.size_px", [160])), 2, "camera.size_px"),
    case("build-site-site-missing", lambda i: i.build(site=i.missing("nowhere")), 2, "no such site pack"),
    case("build-site-site-two-problems", lambda i: i.build(site=i.site_with("landmarks.1.id", "north", "landmarks.0.logo.slug", "nosuchbrand")), 2, "(and 1 more; run `sweeploc validate-site"),
    case("locate-site-unknown-obstacle-kind", lambda i: i.locate(site=i.site_with("obstacles.0.kind", "volcano")), 2, "unknown kind 'volcano'"),
    case("locate-site-not-built", lambda i: i.locate(site=i.fresh_site()), 2, "has not been built"),
    case("locate-site-changed-since-built", lambda i: i.locate(site=i.changed_built_site()), 2, "changed since it was built"),
    case("locate-site-has-no-detector", lambda i: ["locate", i.video, i.compass, "--site", i.site, "--work", i.run], 2, "has no cnn detector"),
    case("locate-site-has-no-sift-detector", lambda i: i.locate(None, None, "--stage", "detect=sift"), 2, "has no sift detector"),
    case("locate-build-invalid-site", lambda i: i.locate(None, None, "--build", site=i.site_with("landmarks.1.id", "north")), 2, "duplicate id 'north'"),
    case("triangulate-site-not-built", lambda i: i.tri(site=i.fresh_site()), 2, "has not been built"),
    case("triangulate-site-changed-since-built", lambda i: i.tri(site=i.changed_built_site()), 2, "changed since it was built"),
    case("triangulate-site-missing", lambda i: i.tri(site=i.missing("nowhere")), 2, "no such site pack"),
    case("eval-site-invalid", lambda i: i.eval(site=i.site_with("landmarks.1.id", "north")), 2, "duplicate id 'north'"),
    case("eval-site-not-built", lambda i: i.eval(site=i.fresh_site()), 2, "has not been built"),
    case("demo-site-invalid", lambda i: i.demo(site=i.site_with("magnetic_zones.0.max_deflection_deg", 500)), 2, "max_deflection_deg: must be within 0..180"),
    case("demo-site-missing", lambda i: i.demo(site=i.missing("nowhere")), 2, "no such site pack"),
    # validate-site reports the problems of a pack it could read as a list on stdout, exit 1
    case("validate-site-lists-duplicate-id", lambda i: ["validate-site", i.site_with("landmarks.1.id", "north")], 1, "landmarks[1].id: duplicate id 'north'", PROBLEMS),
    case("validate-site-lists-missing-logo", lambda i: ["validate-site", i.site_with("landmarks.0.logo", {"source": "image", "path": "gone.png"})], 1, "cannot read image 'gone.png'", PROBLEMS),
    case("validate-site-lists-wrong-type", lambda i: ["validate-site", i.site_with("ceiling_height_m", "high")], 1, "ceiling_height_m: must be a number, got 'high'", PROBLEMS),
    case("validate-site-lists-wrong-schema", lambda i: ["validate-site", i.site_with("schema", "x")], 1, "schema: must be 'sweeploc.site'", PROBLEMS),
]

OBSERVATIONS = [
    case("obs-missing", lambda i: i.tri(i.missing("obs.json")), 2, "cannot read"),
    case("obs-is-a-folder", lambda i: i.tri(i.folder("obs.json")), 2, "Is a directory"),
    case("obs-empty-file", lambda i: i.tri(i.obs("")), 2, "obs.json is not valid JSON"),
    case("obs-invalid-json", lambda i: i.tri(i.obs('{"observations": [')), 2, "obs.json is not valid JSON"),
    case("obs-binary", lambda i: i.tri(i.obs(b"\x89PNG\r\n\x1a\n\x00")), 2, "obs.json is not valid JSON"),
    case("obs-top-level-list", lambda i: i.tri(i.obs([1, 2])), 2, 'expected an object with an "observations" list'),
    case("obs-no-observations-key", lambda i: i.tri(i.obs({"direction": "cw"})), 2, 'expected an object with an "observations" list'),
    case("obs-observations-not-a-list", lambda i: i.tri(i.obs({"observations": {"a": 1}})), 2, 'expected an object with an "observations" list'),
    case("obs-entry-not-an-object", lambda i: i.tri(i.obs_with("observations.1", 5)), 2, "observations[1] is not an object"),
    case("obs-bearing-missing", lambda i: i.tri(i.obs_with("observations.0.bearing_deg", DELETE)), 2, "observations[0].bearing_deg must be a finite number"),
    case("obs-bearing-a-string", lambda i: i.tri(i.obs_with("observations.0.bearing_deg", "14.2")), 2, "observations[0].bearing_deg must be a finite number, not '14.2'"),
    case("obs-bearing-a-boolean", lambda i: i.tri(i.obs_with("observations.0.bearing_deg", True)), 2, "bearing_deg must be a finite number, not True"),
    case("obs-bearing-null", lambda i: i.tri(i.obs_with("observations.2.bearing_deg", None)), 2, "observations[2].bearing_deg must be a finite number, not None"),
    case("obs-bearing-nan", lambda i: i.tri(i.obs_with("observations.0.bearing_deg", float("nan"))), 2, "bearing_deg must be a finite number, not nan"),
    case("obs-time-a-string", lambda i: i.tri(i.obs_with("observations.2.t_s", "late")), 2, "observations[2].t_s must be a finite number, not 'late'"),
    case("obs-time-infinite", lambda i: i.tri(i.obs_with("observations.0.t_s", float("inf"))), 2, "observations[0].t_s must be a finite number, not inf"),
    case("obs-unknown-landmark", lambda i: i.tri(i.obs_with("observations.0.landmark", "nosuch")), 2, "observations[0].landmark: the site has no landmark 'nosuch'"),
    case("obs-unknown-landmark-in-probs", lambda i: i.tri(i.obs_with("observations.1.landmark.probs.ghost", 0.1)), 2, "landmark.probs: the site has no landmark 'ghost'"),
    case("obs-probability-a-string", lambda i: i.tri(i.obs_with("observations.1.landmark.probs.stall", "high")), 2, "probs.stall must be a finite number, not 'high'"),
    case("obs-probability-negative", lambda i: i.tri(i.obs_with("observations.1.landmark.probs.stall", -0.8)), 2, "probs must be non-negative and not all zero"),
    case("obs-probs-empty", lambda i: i.tri(i.obs_with("observations.1.landmark.probs", {})), 2, "probs must be non-negative and not all zero"),
    case("obs-landmark-a-number", lambda i: i.tri(i.obs_with("observations.0.landmark", 7)), 2, "observations[0].landmark must be a landmark id"),
    case("obs-landmark-missing", lambda i: i.tri(i.obs_with("observations.0.landmark", DELETE)), 2, "observations[0].landmark must be a landmark id"),
    case("obs-bad-direction", lambda i: i.tri(i.obs_with("direction", "left")), 2, 'direction must be "cw" or "ccw"'),
    case("obs-deeply-nested", lambda i: i.tri(i.obs("[" * 5000 + "]" * 5000)), 2, "nested too deeply"),
    # not localized: the result is printed, one Error line, exit 1
    case("obs-one-landmark-not-localized", lambda i: i.tri(i.obs({"observations": [{"landmark": "north", "bearing_deg": 14.2}]}), "--json"), 1, "fewer than 2 usable landmarks (got 1)", NOT_LOCALIZED),
    case("obs-empty-list-not-localized", lambda i: i.tri(i.obs({"observations": []}), "--json"), 1, "no landmark was recognised in the observations", NOT_LOCALIZED),
]

DATASET = [
    case("eval-dataset-missing", lambda i: i.eval(i.missing("data")), 2, "is not a folder"),
    case("eval-dataset-is-a-file", lambda i: i.eval(i.file("data.json", "{}")), 2, "is not a folder"),
    case("eval-dataset-json-missing", lambda i: i.eval(i.dataset(None)), 2, "dataset.json is missing"),
    case("eval-dataset-json-invalid", lambda i: i.eval(i.dataset("{nope")), 2, "dataset.json is not readable JSON"),
    case("eval-dataset-json-empty", lambda i: i.eval(i.dataset("")), 2, "dataset.json is not readable JSON"),
    case("eval-dataset-json-top-level-list", lambda i: i.eval(i.dataset([1])), 2, "is not a SweepLoc data set"),
    case("eval-dataset-json-wrong-schema", lambda i: i.eval(i.dataset({"schema": "other", "queries": [{"id": "q1"}]})), 2, "schema must be 'sweeploc.dataset'"),
    case("eval-dataset-json-newer-version", lambda i: i.eval(i.dataset({**GOOD_DATASET, "schema_version": 7})), 2, "has schema_version 7"),
    case("eval-dataset-json-no-queries", lambda i: i.eval(i.dataset({"schema": "sweeploc.dataset"})), 2, "lists no queries"),
    case("eval-dataset-json-queries-not-a-list", lambda i: i.eval(i.dataset({"schema": "sweeploc.dataset", "queries": {"q1": {}}})), 2, "lists no queries"),
    case("eval-dataset-json-empty-queries", lambda i: i.eval(i.dataset({"schema": "sweeploc.dataset", "queries": []})), 2, "lists no queries"),
    # a query eval cannot use is reported on one line and in report.json; none left: exit 1
    case("eval-query-video-missing", lambda i: i.eval(i.dataset(files=("compass.csv", "truth.json"))), 1, "video video.mp4 is missing", QUERY_FAILED),
    case("eval-query-folder-missing", lambda i: i.eval(i.dataset({"schema": "sweeploc.dataset", "queries": [{"id": "q9"}]})), 1, "is missing", QUERY_FAILED),
    case("eval-query-entry-without-id", lambda i: i.eval(i.dataset({"schema": "sweeploc.dataset", "queries": [{"path": "q1"}]})), 1, "entry 0 of dataset.json has no id", QUERY_FAILED),
    case("eval-query-entry-not-an-object", lambda i: i.eval(i.dataset({"schema": "sweeploc.dataset", "queries": ["q1"]})), 1, "entry 0 of dataset.json", QUERY_FAILED),
    case("eval-query-truth-without-position", lambda i: i.eval(i.dataset(truth="{}")), 1, "has no position_xy_m", QUERY_FAILED),
    case("eval-query-compass-header-only", lambda i: i.eval(i.dataset(compass="t_s,heading_deg\n")), 1, "has a header but no readings", QUERY_FAILED),
    case("eval-query-outside-the-dataset", lambda i: i.eval(i.dataset({"schema": "sweeploc.dataset", "queries": [{"id": "q1", "path": "../q1"}]})), 1, "is outside the data set folder", QUERY_FAILED),
]

SIMULATION_FLAGS = [
    case("simulate-at-too-near-a-wall", lambda i: i.sim("--at", "0.3,5"), 2, "--at 0.3,5 is 0.30 m from a wall"),
    case("simulate-at-outside-the-site", lambda i: i.sim("--at", "100,100"), 2, "--at 100,100 is outside the site boundary"),
    case("simulate-at-inside-an-obstacle", lambda i: i.sim("--at", "6,5"), 2, "inside obstacle 'pillar'"),
    case("simulate-at-not-numbers", lambda i: i.sim("--at", "abc"), 2, "'--at': expected X,Y in metres, got 'abc'"),
    case("simulate-at-three-numbers", lambda i: i.sim("--at", "1,2,3"), 2, "got '1,2,3'"),
    case("simulate-at-nan", lambda i: i.sim("--at", "nan,5"), 2, "'nan' is not a finite number"),
    case("simulate-at-too-near-for-the-arm", lambda i: i.sim("--at", "1,5", "--arm-radius-m", "1.5"), 2, "a sweep needs 1.65 m to turn"),
    case("simulate-duration-zero", lambda i: i.sim("--duration-s", "0"), 2, "--duration-s: must be positive"),
    case("simulate-duration-negative", lambda i: i.sim("--duration-s", "-1"), 2, "--duration-s: must be positive"),
    case("simulate-duration-nan", lambda i: i.sim("--duration-s", "nan"), 2, "'nan' is not a finite number"),
    case("simulate-duration-too-long", lambda i: i.sim("--duration-s", "121"), 2, "--duration-s: must be positive (at most 120 s), got 121"),
    case("simulate-fps-zero", lambda i: i.sim("--fps", "0"), 2, "--fps: must be positive"),
    case("simulate-fps-nan", lambda i: i.sim("--fps", "nan"), 2, "'nan' is not a finite number"),
    case("simulate-fps-too-high", lambda i: i.sim("--fps", "300"), 2, "at most 240, got 300"),
    case("simulate-too-many-frames", lambda i: i.sim("--duration-s", "100", "--fps", "100"), 2, "more than 7200 frames"),
    case("simulate-sweep-zero", lambda i: i.sim("--sweep-deg", "0"), 2, "--sweep-deg: must be in (0, 720], got 0"),
    case("simulate-sweep-too-large", lambda i: i.sim("--sweep-deg", "721"), 2, "--sweep-deg: must be in (0, 720]"),
    case("simulate-sweep-negative", lambda i: i.sim("--sweep-deg", "-10"), 2, "--sweep-deg"),
    case("simulate-start-nan", lambda i: i.sim("--start-deg", "nan"), 2, "'nan' is not a finite number"),
    case("simulate-start-inf", lambda i: i.sim("--start-deg", "inf"), 2, "'inf' is not a finite number"),
    case("simulate-size-too-small", lambda i: i.sim("--size", "8x8"), 2, "--size: frames must be at least 16 pixels"),
    case("simulate-size-too-large", lambda i: i.sim("--size", "9000x100"), 2, "at most 4096 pixels on a side and 8,294,400 in all (4K), got 9000x100"),
    case("simulate-size-malformed", lambda i: i.sim("--size", "64by48"), 2, "'--size': expected WIDTHxHEIGHT in pixels, got '64by48'"),
    case("simulate-size-zero", lambda i: i.sim("--size", "0x0"), 2, "--size: width and height must be positive"),
    case("simulate-size-negative", lambda i: i.sim("--size", "-64x48"), 2, "got -64x48"),
    case("simulate-fov-too-small", lambda i: i.sim("--fov-deg", "5"), 2, "--fov-deg: must be between 10 and 170 degrees"),
    case("simulate-fov-too-large", lambda i: i.sim("--fov-deg", "180"), 2, "--fov-deg: must be between 10 and 170 degrees, got 180"),
    case("simulate-fov-nan", lambda i: i.sim("--fov-deg", "nan"), 2, "--fov-deg"),
    case("simulate-compass-bias-negative", lambda i: i.sim("--compass-bias-deg", "-1"), 2, "--compass-bias-deg: must not be negative"),
    case("simulate-compass-bias-nan", lambda i: i.sim("--compass-bias-deg", "nan"), 2, "--compass-bias-deg"),
    case("simulate-compass-noise-inf", lambda i: i.sim("--compass-noise-deg", "inf"), 2, "--compass-noise-deg"),
    case("simulate-pedestrians-negative", lambda i: i.sim("--pedestrians", "-1"), 2, "--pedestrians: must not be negative"),
    case("simulate-pedestrians-fraction", lambda i: i.sim("--pedestrians", "2.5"), 2, "'--pedestrians': '2.5' is not a valid integer"),
    case("simulate-pedestrians-too-many", lambda i: i.sim("--pedestrians", "501"), 2, "--pedestrians: at most 500"),
    case("simulate-exposure-negative", lambda i: i.sim("--exposure-s", "-0.01"), 2, "--exposure-s: must not be negative"),
    case("simulate-exposure-longer-than-a-frame", lambda i: i.sim("--exposure-s", "0.5"), 2, "--exposure-s: must be shorter than one frame"),
    case("simulate-arm-radius-negative", lambda i: i.sim("--arm-radius-m", "-0.1"), 2, "--arm-radius-m: must not be negative"),
    case("simulate-arm-radius-too-large", lambda i: i.sim("--arm-radius-m", "3"), 2, "--arm-radius-m: at most 2 m"),
    case("simulate-direction-unknown", lambda i: i.sim("--direction", "up"), 2, "'--direction': 'up' is not one of 'cw', 'ccw'"),
    case("simulate-seed-negative", lambda i: i.sim("--seed", "-1"), 2, "'--seed': -1 is not in the range"),
    case("simulate-seed-not-a-number", lambda i: i.sim("--seed", "abc"), 2, "'--seed': 'abc'"),
    case("simulate-seed-fraction", lambda i: i.sim("--seed", "1.5"), 2, "'--seed': '1.5'"),
    case("simulate-no-out", lambda i: ["simulate", TINY_SITE, *SIM], 2, "Missing option '--out'"),
    case("simulate-unknown-option", lambda i: i.sim("--bogus"), 2, "No such option '--bogus'"),
    case("simulate-out-is-a-file", lambda i: i.sim("--out", i.file("taken", "keep me\n")), 2, "cannot write to output folder"),
    case("simulate-out-below-a-file", lambda i: i.sim("--out", i.file("taken", "keep me\n") / "sub"), 2, "cannot write to output folder"),
    case("make-dataset-queries-zero", lambda i: i.dataset_cmd("--queries", "0"), 2, "'--queries': 0 is not in the range x>=1"),
    case("make-dataset-queries-negative", lambda i: i.dataset_cmd("--queries", "-3"), 2, "'--queries': -3"),
    case("make-dataset-queries-not-a-number", lambda i: i.dataset_cmd("--queries", "x"), 2, "'--queries': 'x'"),
    case("make-dataset-fps-zero", lambda i: i.dataset_cmd("--fps", "0"), 2, "--fps: must be positive"),
    case("make-dataset-sweep-nan", lambda i: i.dataset_cmd("--sweep-deg", "nan"), 2, "'nan' is not a finite number"),
    case("make-dataset-seed-negative", lambda i: i.dataset_cmd("--seed", "-1"), 2, "'--seed': -1"),
    case("make-dataset-no-out", lambda i: ["make-dataset", TINY_SITE, "--queries", "1"], 2, "Missing option '--out'"),
    case("make-dataset-out-is-a-file", lambda i: i.dataset_cmd("--out", i.file("taken", "keep me\n")), 2, "cannot write to output folder"),
    case("survey-per-landmark-zero", lambda i: i.survey("--per-landmark", "0"), 2, "'--per-landmark': 0 is not in the range"),
    case("survey-size-too-small", lambda i: i.survey("--size", "8x8"), 2, "--size: frames must be at least 16 pixels"),
    case("survey-size-malformed", lambda i: i.survey("--size", "64x"), 2, "'--size': expected WIDTHxHEIGHT"),
    case("survey-seed-negative", lambda i: i.survey("--seed", "-1"), 2, "'--seed': -1"),
    case("survey-no-out", lambda i: ["survey", TINY_SITE], 2, "Missing option '--out'"),
    case("survey-out-is-a-file", lambda i: i.survey("--out", i.file("taken", "keep me\n")), 2, "cannot write to output folder"),
]

BUILD_AND_DEMO_FLAGS = [
    case("build-site-sweeps-too-few", lambda i: i.build("--sweeps", "10"), 2, "'--sweeps': 10 is not in the range x>=100"),
    case("build-site-sweeps-not-a-number", lambda i: i.build("--sweeps", "abc"), 2, "'--sweeps': 'abc'"),
    case("build-site-grid-step-too-small", lambda i: i.build("--grid-step-m", "0.01"), 2, "'--grid-step-m': 0.01 is not in the range"),
    case("build-site-grid-step-too-large", lambda i: i.build("--grid-step-m", "6"), 2, "'--grid-step-m': 6.0"),
    case("build-site-grid-step-nan", lambda i: i.build("--grid-step-m", "nan"), 2, "--grid-step-m': 'nan' is not a finite number"),
    case("build-site-unknown-detector", lambda i: i.build("--detector", "yolo"), 2, "'--detector': 'yolo' is not one of"),
    case("build-site-survey-per-landmark-zero", lambda i: i.build("--survey-per-landmark", "0"), 2, "'--survey-per-landmark': 0"),
    case("build-site-survey-per-landmark-too-many", lambda i: i.build("--survey-per-landmark", "201"), 2, "'--survey-per-landmark': 201"),
    case("build-site-seed-negative", lambda i: i.build("--seed", "-1"), 2, "'--seed': -1"),
    case("demo-seed-negative", lambda i: i.demo("--seed", "-1"), 2, "'--seed': -1"),
    case("demo-seed-not-a-number", lambda i: i.demo("--seed", "x"), 2, "'--seed': 'x'"),
    case("demo-out-is-a-file", lambda i: i.demo("--out", i.file("taken", "keep me\n")), 2, "cannot write to output folder"),
    case("demo-unknown-option", lambda i: i.demo("--jobs", "3"), 2, "No such option '--jobs'"),
    case("sites-unknown-option", lambda i: ["sites", "--bogus"], 2, "No such option '--bogus'"),
    case("sites-extra-argument", lambda i: ["sites", "extra"], 2, "unexpected extra argument (extra)"),
    case("stages-unknown-option", lambda i: ["stages", "--bogus"], 2, "No such option '--bogus'"),
    case("stages-extra-argument", lambda i: ["stages", "--json", "extra"], 2, "unexpected extra argument (extra)"),
    case("unknown-command", lambda i: ["localize", i.video], 2, "No such command 'localize'"),
    case("validate-site-no-site", lambda i: ["validate-site"], 2, "Missing argument 'SITE'"),
    case("validate-site-unknown-option", lambda i: ["validate-site", i.fresh_site(), "--bogus"], 2, "No such option '--bogus'"),
]

PIPELINE_FLAGS = [
    case("locate-hfov-too-small", lambda i: i.locate(None, None, "--hfov-deg", "2"), 2, "'--hfov-deg': 2.0 is not in the range 5<=x<=170"),
    case("locate-hfov-too-large", lambda i: i.locate(None, None, "--hfov-deg", "200"), 2, "'--hfov-deg': 200.0"),
    case("locate-hfov-nan", lambda i: i.locate(None, None, "--hfov-deg", "nan"), 2, "--hfov-deg': 'nan' is not a finite number"),
    case("locate-prior-two-numbers", lambda i: i.locate(None, None, "--prior", "1,2"), 2, "'--prior': expected X,Y,RADIUS in metres, got '1,2'"),
    case("locate-prior-not-numbers", lambda i: i.locate(None, None, "--prior", "a,b,c"), 2, "got 'a,b,c'"),
    case("locate-prior-zero-radius", lambda i: i.locate(None, None, "--prior", "3,5,0"), 2, "--prior 3.0,5.0,0.0: need finite X,Y and R > 0"),
    case("locate-prior-negative-radius", lambda i: i.locate(None, None, "--prior", "3,5,-1"), 2, "need finite X,Y and R > 0"),
    case("locate-prior-nan", lambda i: i.locate(None, None, "--prior", "nan,5,1"), 2, "'nan' is not a finite number"),
    case("locate-prior-infinite-radius", lambda i: i.locate(None, None, "--prior", "3,5,inf"), 2, "'inf' is not a finite number"),
    case("locate-prior-off-the-floor", lambda i: i.locate(None, None, "--prior", "500,500,1"), 2, "m from the accessible floor of tiny"),
    case("locate-unknown-stage-name", lambda i: i.locate(None, None, "--stage", "filter=nosuch"), 2, "unknown filter stage 'nosuch'; choose from"),
    case("locate-unknown-detector-name", lambda i: i.locate(None, None, "--stage", "detect=yolo"), 2, "unknown detect stage 'yolo'"),
    case("locate-unknown-stage-kind", lambda i: i.locate(None, None, "--stage", "smooth=x"), 2, "unknown stage kind 'smooth'"),
    case("locate-stage-without-name", lambda i: i.locate(None, None, "--stage", "detect"), 2, "'--stage': expected KIND=NAME"),
    case("locate-stage-without-kind", lambda i: i.locate(None, None, "--stage", "=oracle"), 2, "got '=oracle'"),
    case("locate-set-unknown-key", lambda i: i.locate(None, None, "--set", "locate.nosuch=1"), 2, "--set locate.nosuch: locate=joint has no such setting"),
    case("locate-set-unknown-kind", lambda i: i.locate(None, None, "--set", "smooth.x=1"), 2, "--set smooth.*: unknown stage kind"),
    case("locate-set-negative", lambda i: i.locate(None, None, "--set", "locate.sigma_deg=-1"), 2, "--set locate.sigma_deg: must be >0, got -1"),
    case("locate-set-zero", lambda i: i.locate(None, None, "--set", "filter.smoothing=0"), 2, "--set filter.smoothing: must be >0"),
    case("locate-set-text-for-number", lambda i: i.locate(None, None, "--set", "locate.sigma_deg=abc"), 2, "--set locate.sigma_deg: expected a number"),
    case("locate-set-json-string-for-number", lambda i: i.locate(None, None, "--set", 'locate.sigma_deg="3"'), 2, "--set locate.sigma_deg: expected a number"),
    case("locate-set-null", lambda i: i.locate(None, None, "--set", "locate.sigma_deg=null"), 2, "--set locate.sigma_deg: expected a number"),
    case("locate-set-nan", lambda i: i.locate(None, None, "--set", "locate.sigma_deg=NaN"), 2, "got nan"),
    case("locate-set-infinity", lambda i: i.locate(None, None, "--set", "locate.sigma_deg=Infinity"), 2, "got inf"),
    case("locate-set-beyond-1e9", lambda i: i.locate(None, None, "--set", "locate.sigma_deg=1e99"), 2, "within +-1e+09, got 1e+99"),
    case("locate-set-fraction-for-whole-number", lambda i: i.locate(None, None, "--set", "locate.min_inliers=2.5"), 2, "--set locate.min_inliers: expected a whole number"),
    case("locate-set-below-range", lambda i: i.locate(None, None, "--set", "locate.min_inliers=1"), 2, "--set locate.min_inliers: must be >=2"),
    case("locate-set-boolean-for-number", lambda i: i.locate(None, None, "--set", "locate.min_inliers=true"), 2, "--set locate.min_inliers"),
    case("locate-set-above-range", lambda i: i.locate(None, None, "--set", "detect.confusion=2"), 2, "--set detect.confusion: must be 0..1"),
    case("locate-set-every-n-frames-zero", lambda i: i.locate(None, None, "--set", "detect.every_n_frames=0"), 2, "--set detect.every_n_frames: must be >=1"),
    case("locate-set-without-value", lambda i: i.locate(None, None, "--set", "locate.sigma_deg"), 2, "'--set': expected KIND.KEY=VALUE"),
    case("locate-set-without-kind", lambda i: i.locate(None, None, "--set", "sigma_deg=1"), 2, "got 'sigma_deg=1'"),
    case("locate-set-truth-missing", lambda i: i.locate(None, None, "--set", f"detect.truth={i.missing('truth.json')}"), 2, "no ground truth at"),
    case("locate-set-truth-not-a-path", lambda i: i.locate(None, None, "--set", "detect.truth=[1,2]"), 2, "--set detect.truth must be the path of a truth.json"),
    case("locate-set-truth-not-json", lambda i: i.locate(None, None, "--set", f"detect.truth={i.file('truth.json', 'not json')}"), 2, "truth.json"),
    case("locate-set-unknown-text-choice", lambda i: i.locate(None, None, "--set", "identify.combine=zzz"), 2, "--set identify.combine: must be one of 'log', 'linear', got 'zzz'"),
    case("locate-force-unknown-kind", lambda i: i.locate(None, None, "--force", "smooth"), 2, "--force smooth: unknown stage kind"),
    case("locate-plot-is-a-folder", lambda i: i.locate(None, None, "--plot", i.folder("plots")), 2, "is a folder; give a file name"),
    case("locate-plot-below-a-file", lambda i: i.locate(None, None, "--plot", i.file("taken", "keep me\n") / "plan.png"), 2, "cannot write to output folder"),
    case("locate-work-is-a-file", lambda i: i.locate(None, None, "--work", i.file("taken", "keep me\n")), 2, "cannot write to output folder"),
    case("locate-work-belongs-to-another-video", lambda i: i.locate(i.copy_of_clip("other"), None, "--work", i.run_copy()), 2, "belongs to"),
    case("locate-no-site", lambda i: ["locate", i.video, i.compass, "--work", i.run], 2, "Missing option '--site'"),
    case("locate-no-compass", lambda i: ["locate", i.video, "--site", i.site], 2, "missing COMPASS"),
    case("locate-not-localized", lambda i: i.locate(None, None, "--set", "locate.min_inliers=4", "--json"), 1, "fewer than 4 usable landmarks", NOT_LOCALIZED),
    case("triangulate-stage-it-does-not-run", lambda i: i.tri(None, "--stage", "detect=oracle"), 2, "--stage detect=oracle: this command does not run a detect stage"),
    case("triangulate-set-for-a-stage-it-does-not-run", lambda i: i.tri(None, "--set", "track.min_iou=0.5"), 2, "--set track.*: this command does not run a track stage"),
    case("triangulate-unknown-locator", lambda i: i.tri(None, "--stage", "locate=nosuch"), 2, "unknown locate stage 'nosuch'"),
    case("triangulate-set-out-of-range", lambda i: i.tri(None, "--set", "locate.sigma_deg=0"), 2, "--set locate.sigma_deg: must be >0"),
    case("triangulate-set-unknown-key", lambda i: i.tri(None, "--set", "filter.nosuch=1"), 2, "--set filter.nosuch"),
    case("triangulate-prior-two-numbers", lambda i: i.tri(None, "--prior", "3,5"), 2, "'--prior': expected X,Y,RADIUS"),
    case("triangulate-prior-zero-radius", lambda i: i.tri(None, "--prior", "3,5,0"), 2, "need finite X,Y and R > 0"),
    case("triangulate-prior-off-the-floor", lambda i: i.tri(None, "--prior", "300,5,1"), 2, "from the accessible floor"),
    case("triangulate-plot-is-a-folder", lambda i: i.tri(None, "--plot", i.folder("plots")), 2, "is a folder; give a file name"),
    case("triangulate-plot-below-a-file", lambda i: i.tri(None, "--plot", i.file("taken", "keep me\n") / "p.png"), 2, "cannot write to output folder"),
    case("triangulate-no-site", lambda i: ["triangulate", i.obs(GOOD_OBS)], 2, "Missing option '--site'"),
    case("triangulate-not-localized", lambda i: i.tri(None, "--set", "locate.min_inliers=4", "--json"), 1, "fewer than 4 usable landmarks (got 3)", NOT_LOCALIZED),
]

RUN_STAGE = [
    case("run-stage-no-such-folder", lambda i: i.stage("filter", i.missing("run")), 2, "is not a run folder (no run.json)"),
    case("run-stage-run-is-a-file", lambda i: i.stage("filter", i.file("run", "x")), 2, "is not a run folder"),
    case("run-stage-no-run-json", lambda i: i.stage("filter", i.folder("run")), 2, "is not a run folder (no run.json)"),
    case("run-stage-run-json-invalid", lambda i: i.stage("filter", i.run_json_text("{oops")), 2, "run.json: Expecting property name"),
    case("run-stage-run-json-wrong-schema", lambda i: i.stage("filter", i.run_with("schema", "other")), 2, "run.json is not a sweeploc.run file"),
    case("run-stage-run-json-damaged", lambda i: i.stage("filter", i.run_with("selection", "x")), 2, "run.json is damaged"),
    case("run-stage-run-json-without-video", lambda i: i.stage("filter", i.run_with("query.video", DELETE)), 2, "its query names no video or compass log"),
    case("run-stage-video-gone", lambda i: i.stage("filter", i.run_with("query.video", str(i.missing("gone.mp4")))), 2, "gone.mp4 does not exist"),
    case("run-stage-compass-gone", lambda i: i.stage("filter", i.run_with("query.compass", str(i.missing("gone.csv")))), 2, "gone.csv not found"),
    case("run-stage-site-gone", lambda i: i.stage("filter", i.run_with("query.site", str(i.missing("nowhere")))), 2, "no such site pack"),
    case("run-stage-site-not-built", lambda i: i.stage("filter", i.run_with("query.site", str(i.fresh_site("unbuilt")))), 2, "has not been built"),
    case("run-stage-saved-setting-out-of-range", lambda i: i.stage("filter", i.run_with("selection.confs", {"locate": {"sigma_deg": -1}})), 2, "locate.sigma_deg: must be >0"),
    case("run-stage-saved-unknown-stage", lambda i: i.stage("filter", i.run_with("selection.names.filter", "ghost")), 2, "unknown filter stage 'ghost'"),
    case("run-stage-upstream-artifact-missing", lambda i: i.stage("track", i.run_without("detect")), 2, "has no detect=oracle artifact for these settings"),
    case("run-stage-upstream-artifact-for-other-settings", lambda i: i.stage("locate", None, "--set", "filter.smoothing=2"), 2, "has no filter=hmm artifact for these settings"),
    case("run-stage-unknown-kind", lambda i: i.stage("smooth"), 2, "'smooth' is not one of 'detect', 'track', 'identify', 'filter', 'locate'"),
    case("run-stage-unknown-stage-name", lambda i: i.stage("filter", None, "--stage", "filter=nosuch"), 2, "unknown filter stage 'nosuch'"),
    case("run-stage-set-unknown-key", lambda i: i.stage("filter", None, "--set", "filter.nosuch=1"), 2, "--set filter.nosuch: filter=hmm has no such setting"),
    case("run-stage-set-out-of-range", lambda i: i.stage("filter", None, "--set", "filter.smoothing=-1"), 2, "--set filter.smoothing: must be >0"),
    case("run-stage-plot-is-a-folder", lambda i: i.stage("filter", None, "--plot", i.folder("plots")), 2, "is a folder; give a file name"),
    case("run-stage-no-run", lambda i: ["run-stage", "filter"], 2, "Missing argument 'RUN'"),
    case("run-stage-not-localized", lambda i: i.stage("filter", None, "--set", "locate.min_inliers=4", "--json"), 1, "fewer than 4 usable landmarks", NOT_LOCALIZED),
]

EVAL_FLAGS = [
    case("eval-report-is-a-file", lambda i: i.eval(None, "--report", i.file("taken", "keep me\n")), 2, "cannot write to output folder"),
    case("eval-variant-malformed", lambda i: i.eval(None, "--variant", "bad spec"), 2, "--variant 'bad spec': expected NAME:KIND=IMPL"),
    case("eval-variant-unknown-stage", lambda i: i.eval(None, "--variant", "x:filter=nope"), 2, "variant x: unknown filter stage 'nope'"),
    case("eval-variant-bad-name", lambda i: i.eval(None, "--variant", "a/b:filter=argmax"), 2, "the name must be letters, digits"),
    case("eval-variant-unknown-setting", lambda i: i.eval(None, "--variant", "x:filter.nosuch=1"), 2, "--set filter.nosuch"),
    case("eval-set-out-of-range", lambda i: i.eval(None, "--set", "locate.sigma_deg=-1"), 2, "--set locate.sigma_deg: must be >0"),
    case("eval-unknown-stage", lambda i: i.eval(None, "--stage", "filter=nope"), 2, "unknown filter stage 'nope'"),
    case("eval-jobs-zero", lambda i: i.eval(None, "--jobs", "0"), 2, "'--jobs': 0 is not in the range x>=1"),
    case("eval-limit-zero", lambda i: i.eval(None, "--limit", "0"), 2, "'--limit': 0"),
    case("eval-plots-unknown", lambda i: i.eval(None, "--plots", "some"), 2, "'--plots': 'some' is not one of"),
    case("eval-no-site", lambda i: ["eval", i.dataset(), "--report", i.report], 2, "Missing option '--site'"),
]
# fmt: on

CASES = (
    VIDEO
    + COMPASS
    + SITE
    + OBSERVATIONS
    + DATASET
    + SIMULATION_FLAGS
    + BUILD_AND_DEMO_FLAGS
    + PIPELINE_FLAGS
    + RUN_STAGE
    + EVAL_FLAGS
)
assert len({c.id for c in CASES}) == len(CASES), "case ids must be unique"


# -- fixtures ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def good_run(tmp_path_factory, built_tiny_site, tiny_clip) -> Path:
    """The run folder of a successful `locate` of the tiny clip (read only; rows copy it)."""
    run = tmp_path_factory.mktemp("good-run") / "run"
    video, compass = tiny_clip / "video.mp4", tiny_clip / "compass.csv"
    result = run_cli("locate", video, compass, "--site", built_tiny_site,
                     "--stage", "detect=oracle", "--work", run)  # fmt: skip
    assert result.returncode == 0, result.stderr
    return run


@pytest.fixture(scope="module")
def shared(built_tiny_site, tiny_clip, good_run) -> dict[Path, dict]:
    """The folders every row may read but none may change, with their state now."""
    folders = [built_tiny_site, tiny_clip, good_run, TINY_SITE]
    return {folder: snapshot(folder) for folder in folders}


def snapshot(root: Path) -> dict[str, str]:
    """Every path under `root`: a file's sha256, or "dir"."""
    state = {}
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        state[rel] = "dir" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return state


def changes(before: dict, after: dict) -> list[str]:
    added = [f"+ {p}" for p in after.keys() - before.keys()]
    removed = [f"- {p}" for p in before.keys() - after.keys()]
    changed = [f"~ {p}" for p in before.keys() & after.keys() if before[p] != after[p]]
    return sorted(added + removed + changed)


def nonblank(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


# -- the corpus ------------------------------------------------------------------------------


@pytest.mark.parametrize("build, code, word, mode", CASES)
def test_bad_input(build, code, word, mode, tmp_path, built_tiny_site, tiny_clip, good_run, shared):
    inputs = Inputs(tmp_path, built_tiny_site, tiny_clip, good_run)
    argv = build(inputs)
    before = snapshot(tmp_path)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = run_cli(*argv, cwd=tmp_path)

    shown = f"exit {result.returncode}\nstderr:\n{result.stderr}\nstdout:\n{result.stdout[:2000]}"
    assert "Traceback" not in result.stderr + result.stdout, shown
    assert result.returncode == code, shown
    noisy = (DeprecationWarning, PendingDeprecationWarning, ResourceWarning)
    assert not [str(w.message) for w in caught if not issubclass(w.category, noisy)], shown

    after = snapshot(tmp_path)
    assert not [p for p in after if ".partial-" in p], changes(before, after)
    for folder, state in shared.items():
        assert snapshot(folder) == state, f"{folder} changed: {changes(state, snapshot(folder))}"

    if mode == ERROR:
        check_error(result, word, shown)
        assert after == before, f"partial output left: {changes(before, after)}"
    elif mode == NOT_LOCALIZED:
        check_not_localized(result, word, shown)
        # documented outputs of a run that did not localize: the run folder and the --plot
        written = changes(before, after)
        assert all(p[2:].startswith(("run", "plan.png")) for p in written), written
    elif mode == QUERY_FAILED:
        check_query_failed(result, word, shown, inputs.report)
        written = changes(before, after)
        assert all(p[2:].startswith("report") for p in written), written
    elif mode == PROBLEMS:
        check_problems(result, word, shown)
        assert after == before, f"partial output left: {changes(before, after)}"
    else:
        raise AssertionError(mode)


def check_error(result, word: str, shown: str) -> None:
    """Exactly one line on stderr, `Error: ...` naming the problem; nothing on stdout."""
    lines = nonblank(result.stderr)
    assert len(lines) == 1, f"expected one line on stderr; {shown}"
    assert lines[0].startswith("Error: "), shown
    assert word in lines[0], f"{word!r} not in the error line; {shown}"
    assert result.stdout == "", shown


def check_not_localized(result, word: str, shown: str) -> None:
    """The result (--json) on stdout with success false, and one `Error: not localized:` line
    (besides the progress bar, when stages ran)."""
    errors = [line for line in nonblank(result.stderr) if "Error" in line]
    assert len(errors) == 1 and errors[0].startswith("Error: not localized: "), shown
    assert word in errors[0], shown
    location = json.loads(result.stdout)
    assert location["success"] is False and word in location["reason"], shown


def check_query_failed(result, word: str, shown: str, report_dir: Path) -> None:
    """eval: the query's whole reason on one stderr line and in report.json; no Error line
    (the run itself did not fail), exit 1 as no query was left to evaluate."""
    report = json.loads((report_dir / "report.json").read_text())
    (failed,) = report["failed_queries"]
    assert word in failed["reason"], report["failed_queries"]
    assert report["dataset"]["queries_evaluated"] == 0
    lines = [line for line in nonblank(result.stderr) if " failed: " in line]
    assert len(lines) == 1, shown
    assert lines[0].endswith(f"failed: {failed['reason']}"), f"reason cut short; {shown}"
    assert not [line for line in nonblank(result.stderr) if "Error" in line], shown


def check_problems(result, word: str, shown: str) -> None:
    """validate-site: the problems on stdout (`N problem(s)` and one line each), stderr empty."""
    assert result.stderr == "", shown
    header, *problems = result.stdout.splitlines()
    assert header.endswith("site.json: 1 problem(s)"), shown
    assert len(problems) == 1 and word in problems[0], shown


# -- in a shell: what a C library prints to the stderr file descriptor counts too ------------


def shell_case(case_id, name, content, bug=None):
    marks = [pytest.mark.xfail(strict=True, reason=f"BUG: {bug}")] if bug else []
    return pytest.param(name, content, id=case_id, marks=marks)


@pytest.mark.parametrize(
    "name, content",
    [
        shell_case("empty", "empty.mp4", b""),
        shell_case("text-renamed-mp4", "notes.mp4", b"not a video\n"),
        shell_case("truncated-mp4", "truncated.mp4", "truncated"),
        shell_case("folder", "folder.mp4", "folder"),
    ],
)
def test_an_unreadable_video_is_one_line_in_a_shell(
    name, content, tmp_path, built_tiny_site, tiny_clip
):
    """A fresh interpreter, as a user's shell runs it: stderr is the file descriptor, so what
    FFmpeg prints there counts (run_cli only sees Python's sys.stderr)."""
    video = tmp_path / name
    if content == "folder":
        video.mkdir()
    elif content == "truncated":
        video.write_bytes((tiny_clip / "video.mp4").read_bytes()[:20_000])
    else:
        video.write_bytes(content)
    result = run_cli_subprocess(
        "locate", video, tiny_clip / "compass.csv", "--site", built_tiny_site,
        "--stage", "detect=oracle", "--work", tmp_path / "run", cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    lines = nonblank(result.stderr)
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("Error: video ") and name in lines[0], result.stderr
    assert not (tmp_path / "run").exists()
