"""Crash safety (issue 12): SIGKILLed build-site and eval rerun to the result of an
uninterrupted run, no half-written product is ever read, two builds of one site take turns
(a file lock), and simulate never silently replaces a clip.

Kills are triggered by what the run has written so far (a staging folder appearing, the first
row file, ...), not by the clock, so each round hits the same moment on a loaded machine.
One round per command runs by default; the other moments are marked slow.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import REPO, TINY_SITE, one_error_line, run_cli

from sweeploc_cli.models.site import load_site
from sweeploc_cli.sim.clip import SimParams
from sweeploc_cli.sim.dataset_writer import make_dataset

BUILD_ARGS = ("--sweeps", "2000", "--detector", "sift", "--survey-per-landmark", "4")
EVAL_ARGS = ("--stage", "detect=oracle", "--stage", "track=iou", "--plots", "none")
# Timings, dates, the command line and whether a stage came from the cache differ between
# two runs of the same work.
VOLATILE = {"elapsed_s", "build_s", "created", "wall_s", "command", "stage_s", "timings_s"}
VOLATILE |= {"stage_median_s", "cached"}
SIM_ARGS = ("--size", "160x120", "--duration-s", "1", "--at", "4,5")


# -- helpers ---------------------------------------------------------------------------------


def start(log: Path, *args) -> subprocess.Popen:
    """`sweeploc ARGS` in a fresh interpreter; its output goes to a file (a pipe nobody
    reads could fill up and stall it)."""
    with open(log, "w") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "sweeploc_cli", *map(str, args)],
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=REPO,
        )


def kill_when(proc: subprocess.Popen, condition, timeout_s: float = 120) -> bool:
    """SIGKILL `proc` as soon as condition() holds; False if it finished first."""
    deadline = time.monotonic() + timeout_s
    while proc.poll() is None and time.monotonic() < deadline:
        if condition():
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.002)
    proc.wait(timeout=timeout_s)
    return False


def content(folder: Path, root: Path) -> dict:
    """What a folder holds, file by file, without timings and with `root` written ROOT:
    JSON as data, NPZ as its arrays' digests, other files as their digests. Hidden names
    (staging leftovers, lock files) are left out; tests check them separately."""

    def strip(obj):
        if isinstance(obj, dict):
            return {k: strip(v) for k, v in obj.items() if k not in VOLATILE}
        if isinstance(obj, list):
            return [strip(v) for v in obj]
        return obj.replace(str(root), "ROOT") if isinstance(obj, str) else obj

    found = {}
    for path in sorted(Path(folder).rglob("*")):
        rel = path.relative_to(folder)
        if path.is_dir() or any(part.startswith(".") for part in rel.parts):
            continue
        if path.suffix == ".json":
            found[str(rel)] = strip(json.loads(path.read_text()))
        elif path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                found[str(rel)] = {n: hashlib.sha256(z[n].tobytes()).hexdigest() for n in z.files}
        else:
            found[str(rel)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return found


def assert_products_whole(folder: Path) -> None:
    """Every product under its final name is complete: the files its manifest lists are there
    and load. (A half-written one exists only under a hidden staging name.)"""
    manifests = ("build.json", "detector.json", "manifest.json")
    for manifest in [p for name in manifests for p in folder.rglob(name)]:
        if any(part.startswith(".") for part in manifest.relative_to(folder).parts):
            continue
        listed = json.loads(manifest.read_text())["files"]
        for name in listed:
            path = manifest.parent / name
            assert path.is_file(), f"{manifest} lists {name}, which is missing"
            if path.suffix == ".npz":
                with np.load(path, allow_pickle=False) as z:
                    [z[n] for n in z.files]
            elif path.suffix == ".json":
                json.loads(path.read_text())
    for coco in folder.rglob("survey-*/annotations.json"):
        for image in json.loads(coco.read_text())["images"]:
            assert (coco.parent / image["file_name"]).is_file()


def leftovers(folder: Path) -> list[Path]:
    return sorted(folder.rglob(".partial-*"))


def copy_site(tmp_path: Path, name: str = "site") -> Path:
    folder = tmp_path / name
    shutil.copytree(TINY_SITE, folder, ignore=shutil.ignore_patterns("build"))
    return folder


def appeared(folder: Path, pattern: str):
    return lambda: any(folder.glob(pattern))


def after(seconds: float):
    started = time.monotonic()
    return lambda: time.monotonic() - started >= seconds


# -- build-site ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def reference_build(tmp_path_factory) -> tuple[Path, dict]:
    """An uninterrupted build of the tiny site (tables, rendered survey, sift) and its content."""
    site = copy_site(tmp_path_factory.mktemp("reference"))
    result = run_cli("build-site", site, *BUILD_ARGS)
    assert result.returncode == 0, result.stderr
    return site, content(site / "build", site)


# (name, what the killed run has written when it is killed, extra build-site flags,
#  whether the site was fully built before)
BUILD_MOMENTS = [
    ("starting", lambda site: after(0.3), (), False),  # during the imports
    ("tables-staged", lambda site: appeared(site, ".partial-build-*"), (), False),
    ("tables-published", lambda site: appeared(site, "build/build.json"), (), False),
    ("survey-staged", lambda site: appeared(site, "build/.partial-survey-*"), (), False),
    ("detector-staged", lambda site: appeared(site, "build/detectors/.partial-sift-*"), (), False),
    ("force-tables-staged", lambda site: appeared(site, ".partial-build-*"), ("--force",), True),
    (
        "force-detector-staged",
        lambda site: appeared(site, "build/detectors/.partial-sift-*"),
        ("--force",),
        True,
    ),
]
DEFAULT_BUILD_MOMENT = "detector-staged"


@pytest.mark.parametrize(
    "name, trigger, extra, prebuilt",
    [
        pytest.param(*m, marks=() if m[0] == DEFAULT_BUILD_MOMENT else pytest.mark.slow, id=m[0])
        for m in BUILD_MOMENTS
    ],
)
def test_a_killed_build_site_reruns_to_the_uninterrupted_build(
    tmp_path, reference_build, name, trigger, extra, prebuilt
):
    reference_site, reference = reference_build
    site = tmp_path / "site"
    if prebuilt:
        shutil.copytree(reference_site, site)
    else:
        site = copy_site(tmp_path)
    proc = start(tmp_path / "killed.log", "build-site", site, *BUILD_ARGS, *extra)
    killed = kill_when(proc, trigger(site))
    assert killed, f"the build finished before the moment {name!r}"
    if (site / "build").exists():
        assert_products_whole(site / "build")
    rerun = run_cli("build-site", site, *BUILD_ARGS, *extra)
    assert rerun.returncode == 0, rerun.stderr
    assert content(site / "build", site) == reference
    assert leftovers(site) == []  # the rerun cleaned up what the killed run had staged


def test_a_staging_folder_is_never_read_and_what_it_carried_is_put_back(tmp_path, reference_build):
    from sweeploc_cli.sitebuild.tables import load_site_build

    reference_site, reference = reference_build
    site = tmp_path / "site"
    shutil.copytree(reference_site, site)
    build = site / "build"
    # A detector killed between its manifest and its rename: complete, but not in place.
    os.replace(build / "detectors" / "sift", build / "detectors" / ".partial-sift-k1ll3d")
    assert "sift" not in load_site_build(load_site(site)).detectors
    shutil.rmtree(build / "detectors" / ".partial-sift-k1ll3d")
    run_cli("build-site", site, *BUILD_ARGS)
    # A rebuild killed after carrying the survey and detectors into its staging folder:
    # a rebuild without detectors must still keep them, as an uninterrupted one does.
    staging = site / ".partial-build-k1ll3d"
    staging.mkdir()
    for item in [build / "detectors", *build.glob("survey-*")]:
        os.replace(item, staging / item.name)
    assert run_cli("build-site", site, *BUILD_ARGS[:2], "--detector", "none").returncode == 0
    assert content(build, site) == reference and leftovers(site) == []
    # ... and one killed between moving the old build away and renaming the new one in.
    trash = site / ".partial-build-old-k1ll3d"
    trash.mkdir()
    os.replace(build, trash / "build")
    again = run_cli("build-site", site, *BUILD_ARGS, "--json")
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["reused"] is True  # put back, not recomputed
    assert content(build, site) == reference and leftovers(site) == []


def test_two_build_sites_of_one_site_take_turns(tmp_path):
    from sweeploc_cli.sitebuild.tables import load_site_build

    site = copy_site(tmp_path)
    lock = site / ".build.lock"
    args = ("build-site", site, "--sweeps", 8000, "--detector", "sift")  # ~3 s after locking
    first = start(tmp_path / "first.log", *args, "--survey-per-landmark", 8)
    deadline = time.monotonic() + 60
    while not (lock.is_file() and lock.read_text().strip() == str(first.pid)):
        assert first.poll() is None and time.monotonic() < deadline, "the first never locked"
        time.sleep(0.01)
    second = start(tmp_path / "second.log", *args, "--survey-per-landmark", 8)
    assert first.wait(timeout=120) == 0 and second.wait(timeout=120) == 0
    said = (tmp_path / "second.log").read_text()
    assert f"waiting for another build-site of tiny (pid {first.pid})" in said
    assert "site tiny up to date" in said  # it found the first's build, it did not redo it
    assert "detector sift up to date" in said
    assert_products_whole(site / "build")
    assert "sift" in load_site_build(load_site(site)).detectors
    assert leftovers(site) == [] and lock.read_text() == ""  # released


def test_a_build_that_waits_too_long_fails_with_one_line(tmp_path, monkeypatch):
    from sweeploc_cli.sitebuild import tables

    site = copy_site(tmp_path)
    held, release = threading.Event(), threading.Event()

    def hold():  # another thread opens the lock file anew: flock keeps it out as a process
        with tables.build_lock(load_site(site)):
            held.set()
            release.wait(30)

    holder = threading.Thread(target=hold)
    holder.start()
    try:
        assert held.wait(10)
        monkeypatch.setattr(tables, "BUILD_LOCK_WAIT_S", 0.5)
        result = run_cli("build-site", site, "--sweeps", 300, "--detector", "none")
    finally:
        release.set()
        holder.join()
    assert result.returncode == 1
    line = one_error_line(result)
    assert f"another build-site of tiny (pid {os.getpid()}) is still running after 0.5 s" in line
    assert "waiting for another build-site of tiny" in result.stderr
    assert not (site / "build").exists()


# -- eval ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def eval_reference(tmp_path_factory, built_tiny_site) -> tuple[Path, Path, dict, dict]:
    """A three-query data set, and an uninterrupted eval's report and run folders."""
    dataset = tmp_path_factory.mktemp("crash-data") / "three"
    params = SimParams(size=(320, 240), duration_s=2.0, sweep_deg=300)
    make_dataset(load_site(built_tiny_site), dataset, 3, seed=3, base=params)
    report_dir = tmp_path_factory.mktemp("crash-eval") / "report"
    result = run_cli(
        "eval", dataset, "--site", built_tiny_site, *EVAL_ARGS, "--jobs", 1, "--report", report_dir
    )
    assert result.returncode == 0, result.stderr
    report = content(report_dir, report_dir)["report.json"]
    assert report["variants"]["default"]["localized"] == 3
    return dataset, built_tiny_site, report, content(report_dir / "runs", report_dir)


def _rows(report_dir: Path) -> int:
    folder = report_dir / "queries"
    return len(list(folder.glob("*.json"))) if folder.is_dir() else 0


EVAL_MOMENTS = [
    ("starting", lambda rep: after(0.3), 1),
    ("first-artifact-staged", lambda rep: appeared(rep, "runs/*/*/.partial-*"), 1),
    ("first-row", lambda rep: lambda: _rows(rep) >= 1, 1),
    ("second-row", lambda rep: lambda: _rows(rep) >= 2, 1),
    ("report-written", lambda rep: lambda: (rep / "report.json").exists(), 1),
    ("pool-first-row", lambda rep: lambda: _rows(rep) >= 1, 2),
]
DEFAULT_EVAL_MOMENT = "first-row"


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize(
    "name, trigger, jobs",
    [
        pytest.param(*m, marks=() if m[0] == DEFAULT_EVAL_MOMENT else pytest.mark.slow, id=m[0])
        for m in EVAL_MOMENTS
    ],
)
def test_a_killed_eval_reruns_to_the_uninterrupted_report(
    tmp_path, eval_reference, name, trigger, jobs
):
    dataset, site, report, runs = eval_reference
    report_dir = tmp_path / "report"
    proc = start(
        tmp_path / "killed.log",
        "eval", dataset, "--site", site, *EVAL_ARGS, "--jobs", jobs, "--report", report_dir,
    )  # fmt: skip
    workers: list[int] = []

    condition = trigger(report_dir)

    def moment():
        nonlocal workers
        if jobs > 1:
            workers = _children(proc.pid)
        return condition()

    assert kill_when(proc, moment), f"eval finished before the moment {name!r}"
    deadline = time.monotonic() + 10  # a killed eval's pool workers end too
    while any(_alive(pid) for pid in workers):
        assert time.monotonic() < deadline, f"pool workers outlived the eval: {workers}"
        time.sleep(0.1)
    finished = _rows(report_dir)
    kept = {}
    if (report_dir / "runs").exists():
        assert_products_whole(report_dir / "runs")
        kept = {p: p.read_bytes() for p in (report_dir / "runs").glob("*/*/*/manifest.json")}
    rerun = run_cli(
        "eval", dataset, "--site", site, *EVAL_ARGS, "--jobs", 1, "--report", report_dir
    )
    assert rerun.returncode == 0, rerun.stderr
    assert content(report_dir, report_dir)["report.json"] == report
    assert content(report_dir / "runs", report_dir) == runs  # no artifact differs from a clean run
    # The rerun resumed: what the killed run had finished was read back, not computed again.
    assert all(path.read_bytes() == before for path, before in kept.items())
    assert kept or not finished


# -- simulate and make-dataset ---------------------------------------------------------------


def _clip_bytes(folder: Path) -> dict[str, bytes]:
    return {n: (folder / n).read_bytes() for n in ("video.mp4", "compass.csv", "truth.json")}


def test_simulate_refuses_an_out_that_holds_a_clip_unless_forced(tmp_path):
    out = tmp_path / "clip"
    assert run_cli("simulate", TINY_SITE, *SIM_ARGS, "--out", out).returncode == 0
    before = _clip_bytes(out)
    again = run_cli("simulate", TINY_SITE, *SIM_ARGS, "--seed", 1, "--out", out)
    assert again.returncode == 2
    assert "already holds a clip" in one_error_line(again) and "--force" in again.stderr
    assert _clip_bytes(out) == before
    forced = run_cli("simulate", TINY_SITE, *SIM_ARGS, "--seed", 1, "--out", out, "--force")
    assert forced.returncode == 0, forced.stderr
    assert _clip_bytes(out)["truth.json"] != before["truth.json"]
    assert leftovers(tmp_path) == []
    data = tmp_path / "data"
    small = ("--queries", 1, "--size", "160x120", "--duration-s", "1", "--out", data)
    assert run_cli("make-dataset", TINY_SITE, *small).returncode == 0
    refused = run_cli("make-dataset", TINY_SITE, *small, "--seed", 2)
    assert refused.returncode == 2 and "already holds a data set" in one_error_line(refused)
    assert run_cli("make-dataset", TINY_SITE, *small, "--seed", 2, "--force").returncode == 0


def test_two_simulates_into_one_out_and_a_killed_one(tmp_path):
    out = tmp_path / "clip"
    runs = [
        start(tmp_path / f"sim{i}.log", "simulate", TINY_SITE, *SIM_ARGS, "--out", out)
        for i in (0, 1)
    ]
    codes = sorted(p.wait(timeout=120) for p in runs)
    assert codes == [0, 2]  # one wrote the clip, the other said so instead of replacing it
    said = "".join((tmp_path / f"sim{i}.log").read_text() for i in (0, 1))
    assert f"{out} already holds a clip" in said
    assert json.loads((out / "truth.json").read_text())["frame_count"] == 30
    assert leftovers(tmp_path) == []
    # A simulate killed while rendering leaves no clip (its staging folder is hidden, never
    # read): the same command then runs without --force.
    other = tmp_path / "other"
    proc = start(tmp_path / "killed.log", "simulate", TINY_SITE, *SIM_ARGS, "--out", other)
    assert kill_when(proc, appeared(tmp_path, ".partial-other-*/video.mp4"))
    assert not other.exists()
    assert run_cli("simulate", TINY_SITE, *SIM_ARGS, "--out", other).returncode == 0
    assert _clip_bytes(other) == _clip_bytes(out)
