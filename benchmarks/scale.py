"""How SweepLoc's costs grow with the venue (issue 18): 55, 147 and 496 landmarks.

For each venue (the food plaza, the mall, the generated regional terminal and the airport,
site_packs/), on a fresh copy of its site pack under benchmarks/.cache/scale/:

1. build-site, one step per process so that each step's peak memory is its own (the peak
   resident set of the process, from wait4): `tables` (the visibility grid and the HMM's
   simulated sweeps), `survey` (rendering 15 photos per landmark), `cnn` (training the
   classifier) and `sift` (indexing the survey); wall time, peak memory and the size of
   what each step wrote;
2. a fresh data set of `--queries` sweeps (`make-dataset --seed 18`, a seed used nowhere
   else), evaluated with the default pipeline on one process: identification accuracy,
   median error, and the per-query time of filter=hmm, the default locator and the whole query
   (the sum of its stages; the site open and warm).

Prints the table, the growth ratios against the food plaza, and the issue's targets:
the whole query at 496 landmarks <= 1.5x that at 55; filter=hmm <= 20 ms at 496;
identification >= 90% and median error <= 1.5 m at 496; the airport's build <= 60 min and
<= 8 GiB at its peak.

Run: `python benchmarks/scale.py [--venues food_plaza,mall,terminal,airport] [--queries 30]`
(about 1.5 h on 2 cores, most of it the builds; `--keep-builds` reuses the builds of an
earlier run and measures only the queries, `--steps cnn` with it builds just that step;
`--merge` adds to an earlier run's table).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CACHE = REPO / "benchmarks" / ".cache" / "scale"
STEPS = ("tables", "survey", "cnn", "sift")
DATA_SEED = 18


def run_step(step: str, site: Path) -> dict:
    """One build step in its own process: wall time (s) and peak memory (MiB), the latter
    summed over the step's processes (the survey renders in a pool)."""
    started = time.perf_counter()
    child = subprocess.Popen(
        [sys.executable, __file__, "--step", step, "--site", str(site)],
        stdout=subprocess.PIPE,
    )
    tree_peak = TreeMemory(child.pid)
    assert child.stdout is not None
    out = child.stdout.read()
    tree_peak.stop()
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - started
    peak = max(usage.ru_maxrss / 1024, tree_peak.peak_bytes / 2**20)
    measured = {"wall_s": wall, "peak_mib": peak}
    if child.returncode != 0:  # e.g. -9: the kernel's out-of-memory killer
        print(f"{site.name}: build step {step} failed (exit {child.returncode})", file=sys.stderr)
        return {**measured, "bytes": 0, "failed": f"exit {child.returncode}"}
    return {**measured, **json.loads(out)}


class TreeMemory:
    """The largest resident size of a process and all its descendants together, sampled
    every 0.2 s (rusage gives only the largest single process)."""

    def __init__(self, pid: int):
        import threading

        self.peak_bytes = 0
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._watch, args=(pid,), daemon=True)
        self._thread.start()

    def _watch(self, pid: int) -> None:
        import psutil

        try:
            root = psutil.Process(pid)
            while not self._done.wait(0.2):
                total = 0
                for proc in [root, *root.children(recursive=True)]:
                    try:
                        total += proc.memory_info().rss
                    except psutil.Error:  # a worker that ended between listing and reading
                        pass
                self.peak_bytes = max(self.peak_bytes, total)
        except psutil.Error:  # the step has ended
            return

    def stop(self) -> None:
        self._done.set()
        self._thread.join()


def child_step(step: str, site_dir: Path) -> None:
    """The body of one build step (run in the child process); prints what it wrote."""
    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.sitebuild.detectors import (
        DEFAULT_SURVEY_PER_LANDMARK,
        build_detector,
        ensure_survey,
    )
    from sweeploc_cli.sitebuild.tables import build_site, find_site_build, site_content_hash
    from sweeploc_cli.vision.survey_data import SurveyData

    site = load_site(site_dir)
    if step == "tables":
        folder, _ = build_site(site, force=True)
        written = [folder / "visibility.npz", folder / "transitions.npz"]
        build = json.loads((folder / "build.json").read_text())
        print(json.dumps({"bytes": sum(p.stat().st_size for p in written),
                          "cells": build["grid_cells"]}))  # fmt: skip
        return
    folder = find_site_build(site)[0]
    assert folder is not None, "run the tables step first"
    site_hash = site_content_hash(site)
    survey_folder, _ = ensure_survey(site, site_hash, folder, DEFAULT_SURVEY_PER_LANDMARK, 0)
    if step == "survey":
        print(json.dumps({"bytes": folder_bytes(survey_folder)}))
        return
    survey = SurveyData.load(survey_folder, [lm.id for lm in site.landmarks])
    info, _ = build_detector(site, site_hash, step, survey, folder, 0, True)
    print(json.dumps({"bytes": folder_bytes(info.folder)}))


def folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in Path(folder).rglob("*") if p.is_file())


def fresh_copy(venue: str, keep: bool) -> Path:
    """The venue's site.json in a folder of its own, so the repository's builds stay."""
    site = CACHE / venue
    if site.exists() and not keep:
        shutil.rmtree(site)
    site.mkdir(parents=True, exist_ok=True)
    pack = {"mall": "mall/levels/1"}.get(venue, venue)  # the mall's ground floor: one level
    shutil.copy2(REPO / "site_packs" / pack / "site.json", site / "site.json")
    return site


def measure_queries(site: Path, queries: int, detector: str | None = None) -> dict:
    import numpy as np

    import sweeploc_cli.api as sweeploc

    data = CACHE / f"{site.name}-data-{queries}-seed{DATA_SEED}"
    if not (data / "dataset.json").is_file():
        subprocess.run(
            [sys.executable, "-m", "sweeploc_cli", "make-dataset", str(site), "--out", str(data),
             "--queries", str(queries), "--seed", str(DATA_SEED), "--jobs", "2", "--force"],
            check=True, stdout=subprocess.DEVNULL,
        )  # fmt: skip
    stages = {"detect": detector} if detector else None
    report = sweeploc.evaluate(data, site, stages=stages, jobs=1, plots="none",
                               report_dir=CACHE / f"{site.name}-report")  # fmt: skip
    metrics = report["variants"]["default"]
    rows = [q["default"] for q in report["queries"].values() if q["default"]["error"] is None]
    return {
        "detector": metrics["stages"]["detect"],
        "identification": metrics["identification_accuracy"],
        "median_m": metrics["median_error_m"],
        "localized": f"{metrics['localized']}/{metrics['queries']}",
        "filter_ms": 1000 * metrics["stage_median_s"]["filter"],
        "locate_ms": 1000 * metrics["stage_median_s"]["locate"],
        "query_s": float(np.median([sum(r["stage_s"].values()) for r in rows])),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--venues", default="food_plaza,mall,terminal,airport")
    parser.add_argument("--queries", type=int, default=30)
    parser.add_argument("--keep-builds", action="store_true")
    parser.add_argument("--detector", help="detect with this stage (default: the pipeline's, "
                        "cnn where it is built)")  # fmt: skip
    parser.add_argument("--merge", action="store_true",
                        help="Add to the venues of an earlier run's results.json (their build "
                        "figures kept when --keep-builds measures none).")  # fmt: skip
    parser.add_argument("--steps", help="With --keep-builds: build only these steps (e.g. "
                        "cnn), keeping the rest and an earlier run's figures for them")  # fmt: skip
    parser.add_argument("--step", choices=STEPS, help=argparse.SUPPRESS)  # a child's step
    parser.add_argument("--site", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.step:
        child_step(args.step, args.site)
        return 0
    saved = CACHE / "results.json"
    results = json.loads(saved.read_text()) if args.merge and saved.is_file() else {}
    for venue in args.venues.split(","):
        site = fresh_copy(venue, args.keep_builds)
        landmarks = len(json.loads((site / "site.json").read_text())["landmarks"])
        # the build measured by an earlier run, then what this one builds
        steps = dict(results[venue]["steps"]) if venue in results else {}
        todo = args.steps.split(",") if args.steps else ([] if args.keep_builds else STEPS)
        for step in todo:
            steps[step] = run_step(step, site)
            print(f"  {venue} {step}: {steps[step]}", file=sys.stderr, flush=True)
        results[venue] = {"landmarks": landmarks, "steps": steps,
                          **measure_queries(site, args.queries, args.detector)}  # fmt: skip
        print(f"  {venue}: {results[venue]}", file=sys.stderr, flush=True)
        saved.write_text(json.dumps(results, indent=1))
    print_table(results, args.queries)
    return 0


def print_table(results: dict, queries: int) -> None:
    print(f"scale: {time.strftime('%Y-%m-%d')}, {os.cpu_count()} cores, {queries} queries each")
    print("venue        lm   cells  build min  peak GiB  tables MB  detect   id %  median m  "
          "localized  filter ms  locate ms  query s")  # fmt: skip
    for venue, r in results.items():
        steps = r["steps"]
        build_min = sum(s["wall_s"] for s in steps.values()) / 60 if steps else float("nan")
        peak = max((s["peak_mib"] for s in steps.values()), default=float("nan")) / 1024
        cells = steps.get("tables", {}).get("cells", 0)
        tables_mb = steps.get("tables", {}).get("bytes", 0) / 2**20
        print(f"{venue:11s} {r['landmarks']:3d} {cells:7d} {build_min:10.1f} {peak:9.2f} "
              f"{tables_mb:10.1f} {r.get('detector', '?'):>7s} "
              f"{100 * r['identification']:6.1f} {r['median_m']:9.2f} {r['localized']:>10s} "
              f"{r['filter_ms']:10.1f} {r['locate_ms']:10.1f} {r['query_s']:8.2f}")  # fmt: skip
    for venue, r in results.items():
        for step, s in r["steps"].items():
            failed = f"  FAILED ({s['failed']})" if s.get("failed") else ""
            print(f"  {venue} {step:6s}: {s['wall_s'] / 60:6.1f} min, peak {s['peak_mib']:7.0f} "
                  f"MiB, wrote {s['bytes'] / 2**20:7.1f} MB{failed}")  # fmt: skip
    base = results.get("food_plaza")
    if base:
        print("growth against the food plaza:")
        for venue, r in results.items():
            ratios = {k: r[k] / base[k] for k in ("filter_ms", "locate_ms", "query_s")}
            print(f"  {venue:11s} landmarks x{r['landmarks'] / base['landmarks']:.1f}: "
                  + ", ".join(f"{k} x{v:.2f}" for k, v in ratios.items()))  # fmt: skip
    big = results.get("airport")
    if big and base:
        steps = big["steps"]
        checks = [
            ("query time at 496 <= 1.5x at 55", big["query_s"] / base["query_s"], 1.5),
            ("filter=hmm at 496 <= 20 ms", big["filter_ms"], 20.0),
            ("identification at 496 >= 90%", -100 * big["identification"], -90.0),
            ("median error at 496 <= 1.5 m", big["median_m"], 1.5),
        ]
        failed = [name for name, step in steps.items() if step.get("failed")]
        if failed:
            print(f"target airport build: not measured, step {', '.join(failed)} failed")
        elif steps:
            checks += [
                ("airport build <= 60 min", sum(s["wall_s"] for s in steps.values()) / 60, 60.0),
                ("airport peak <= 8 GiB", max(s["peak_mib"] for s in steps.values()) / 1024, 8.0),
            ]
        for name, value, limit in checks:
            verdict = "PASS" if value <= limit else "MISS"
            print(f"target {name}: {abs(value):.2f} {verdict}")


if __name__ == "__main__":
    sys.exit(main())
