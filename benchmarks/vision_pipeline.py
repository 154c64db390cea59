"""The real pipeline on simulated food-plaza sweeps: each detector and tracker against the oracle.

For the first `--queries` (30) queries of the 50-query benchmark data set (simulator defaults,
800x600; q030-q049 are left for development), runs these variants through the whole pipeline
(identify=tenengrad, filter=hmm, locate=robust):

    oracle+iou         detect=oracle on every frame (perfect boxes and labels), track=iou
    cnn+kcf            the default: cnn on compass-chosen start frames, bidirectional KCF
    cnn+framewise      cnn on every frame, boxes linked by IoU (the slow baseline)
    sift+kcf           sift on start frames, KCF
    sift+framewise     sift on every frame (only on --framewise-queries queries: it is slow)

and prints per variant: key-frame precision and recall (paper 7.1), sequence identification
accuracy by LCS, localization mean / median / p90 error and success rate, and the median time
of each stage. A second pass times `sweeploc locate` as a user runs it (a fresh process, wall
clock, peak memory) on `--timing-queries` queries, one at a time, and reports the build time
of each detector from its detector.json.

Run: `python benchmarks/vision_pipeline.py [--queries 30] [--jobs 2]` after
`sweeploc build-site site_packs/food_plaza` (the data set is rendered on first use).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from pipeline_accuracy import CACHE, REPO, ensure_dataset  # noqa: E402

from sweeploc_cli.evaluate.metrics import (  # noqa: E402
    identification_accuracy,
    keyframe_precision_recall,
    position_error_m,
)

VARIANTS = {
    "oracle+iou": {"detect": "oracle", "track": "iou"},
    "cnn+kcf": {"detect": "cnn", "track": "kcf"},
    "cnn+framewise": {"detect": "cnn", "track": "framewise"},
    "sift+kcf": {"detect": "sift", "track": "kcf"},
    "sift+framewise": {"detect": "sift", "track": "framewise"},
}
SLOW_VARIANTS = {"sift+framewise"}  # run on --framewise-queries queries only


def run_query(args) -> list[dict]:
    site_dir, query_dir, variants = args
    from sweeploc_cli.core.pipeline import run_pipeline
    from sweeploc_cli.core.registry import stage_registry
    from sweeploc_cli.core.selection import resolve_selection
    from sweeploc_cli.core.workspace import Workspace
    from sweeploc_cli.query import Query, open_context

    registry = stage_registry()
    truth = json.loads((query_dir / "truth.json").read_text())
    true_sequence = [e["landmark"] for e in truth["landmark_sequence"]]
    ctx = open_context(Query(site_dir, query_dir / "video.mp4", query_dir / "compass.csv"))
    workspace = Workspace(CACHE / "vision-runs" / f"{query_dir.parent.name}-{query_dir.name}")
    rows = []
    for name in variants:
        selection = resolve_selection(registry, VARIANTS[name], build=ctx.build)
        started = time.perf_counter()
        result = run_pipeline(ctx, selection, workspace, registry, force=set(VARIANTS[name]))
        wall = time.perf_counter() - started
        loc = result.artifacts["locate"].data
        identify = result.artifacts["identify"].data
        found = [o["landmark"] for o in result.artifacts["filter"].data["observations"]]
        precision, recall = keyframe_precision_recall(identify["observations"], truth["frames"])
        rows.append(
            {
                "query": query_dir.name,
                "variant": name,
                "success": bool(loc["success"]),
                "error_m": position_error_m(loc["xy_m"], truth["position_xy_m"])
                if loc["success"]
                else None,
                "identification": identification_accuracy(true_sequence, found),
                "keyframe_precision": precision,
                "keyframe_recall": recall,
                "stage_s": {k: r.elapsed_s for k, r in result.records.items()},
                "wall_s": wall,
            }
        )
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    table = []
    for name in VARIANTS:
        rs = [r for r in rows if r["variant"] == name]
        if not rs:
            continue
        errors = np.array([r["error_m"] for r in rs if r["success"]])
        stage = {k: float(np.median([r["stage_s"][k] for r in rs])) for k in rs[0]["stage_s"]}
        table.append(
            {
                "variant": name,
                "queries": len(rs),
                "keyframe_precision": _mean(rs, "keyframe_precision"),
                "keyframe_recall": _mean(rs, "keyframe_recall"),
                "identification": _mean(rs, "identification"),
                "mean_m": float(errors.mean()) if len(errors) else None,
                "median_m": float(np.median(errors)) if len(errors) else None,
                "p90_m": float(np.percentile(errors, 90)) if len(errors) else None,
                "success": len(errors) / len(rs),
                "stage_median_s": stage,
                "vision_median_s": float(
                    np.median(
                        [sum(r["stage_s"][k] for k in ("detect", "track", "identify")) for r in rs]
                    )
                ),  # fmt: skip
            }
        )
    return table


def _mean(rows: list[dict], key: str) -> float | None:
    values = [r[key] for r in rows if r[key] is not None]
    return float(np.mean(values)) if values else None


def speedups(rows: list[dict]) -> dict:
    """Per query, time of detect+track+identify framewise / with KCF, for each detector."""
    out = {}
    for detector in ("cnn", "sift"):
        ratios, same_queries = [], []
        by_query = {}
        for r in rows:
            by_query.setdefault(r["query"], {})[r["variant"]] = r
        for q, vs in by_query.items():
            fast, slow = vs.get(f"{detector}+kcf"), vs.get(f"{detector}+framewise")
            if fast and slow:
                vision = lambda r: sum(r["stage_s"][k] for k in ("detect", "track", "identify"))  # noqa: E731
                ratios.append(vision(slow) / vision(fast))
                same_queries.append(q)
        if ratios:
            same = [by_query[q] for q in same_queries]
            out[detector] = {
                "queries": len(ratios),
                "median_speedup": float(np.median(ratios)),
                "min_speedup": float(np.min(ratios)),
                "identification_kcf": _mean([v[f"{detector}+kcf"] for v in same], "identification"),
                "identification_framewise": _mean(
                    [v[f"{detector}+framewise"] for v in same], "identification"
                ),
            }
    return out


def time_cli(site_dir: Path, queries: list[Path], detector: str) -> dict | None:
    """`sweeploc locate` as a user runs it: fresh process, fresh run folder, one at a time.

    Peak memory is the child's own maximum resident set (os.wait4 reports it per process).
    """
    if not queries:
        return None
    walls, rss = [], []
    for q in queries:
        work = CACHE / "cli-runs" / f"{detector}-{q.name}-{time.time_ns()}"
        command = [sys.executable, "-m", "sweeploc_cli", "locate", q / "video.mp4",
                   q / "compass.csv", "--site", site_dir, "--work", work,
                   "--stage", f"detect={detector}", "--json"]  # fmt: skip
        with tempfile.TemporaryFile("w+") as log:  # a file, not a pipe: it cannot fill up
            started = time.perf_counter()
            child = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=log)
            _, status, usage = os.wait4(child.pid, 0)
            walls.append(time.perf_counter() - started)
            rss.append(usage.ru_maxrss / 1024)  # KiB on Linux
            if os.waitstatus_to_exitcode(status) not in (0, 1):
                log.seek(0)
                print(f"locate failed on {q}: {log.read()[-300:]}", file=sys.stderr)
    return {
        "queries": len(queries),
        "median_wall_s": float(np.median(walls)),
        "max_wall_s": float(np.max(walls)),
        "peak_rss_mib": float(np.max(rss)),
    }


def import_overhead() -> float:
    """Seconds a fresh `python -m sweeploc_cli --help` takes (interpreter and imports)."""
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "sweeploc_cli", "--help"], capture_output=True)
    return time.perf_counter() - started


def build_times(site_dir: Path) -> dict:
    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.sitebuild.tables import load_site_build

    build = load_site_build(load_site(site_dir))
    return {
        name: {"elapsed_s": info.manifest.get("elapsed_s"), "metrics": info.manifest.get("metrics")}
        for name, info in (build.detectors or {}).items()
    }


def markdown(table: list[dict]) -> str:
    fmt = lambda v, spec: "n/a" if v is None else format(v, spec)  # noqa: E731
    lines = [
        "| variant | queries | key-frame precision | key-frame recall | LCS id. acc. | mean (m) "
        "| median (m) | p90 (m) | success | detect (s) | track (s) | identify (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table:
        s = r["stage_median_s"]
        lines.append(
            f"| {r['variant']} | {r['queries']} | {fmt(r['keyframe_precision'], '.1%')} | "
            f"{fmt(r['keyframe_recall'], '.1%')} | {fmt(r['identification'], '.1%')} | "
            f"{fmt(r['mean_m'], '.2f')} | "
            f"{fmt(r['median_m'], '.2f')} | {fmt(r['p90_m'], '.2f')} | {r['success']:.0%} | "
            f"{s['detect']:.2f} | {s['track']:.2f} | {s['identify']:.2f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--site", default=str(REPO / "site_packs" / "food_plaza"))
    parser.add_argument("--queries", type=int, default=30)
    parser.add_argument("--dataset-queries", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--framewise-queries", type=int, default=10)
    parser.add_argument("--timing-queries", type=int, default=5)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args(argv)
    site_dir = Path(args.site).resolve()
    dataset = ensure_dataset(site_dir, args.dataset_queries, args.seed)
    listed = json.loads((dataset / "dataset.json").read_text())["queries"]
    queries = [dataset / q["path"] for q in listed][: args.queries]
    jobs = []
    for i, q in enumerate(queries):
        names = [v for v in args.variants if v not in SLOW_VARIANTS or i < args.framewise_queries]
        jobs.append((site_dir, q, names))
    rows = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for i, result in enumerate(pool.map(run_query, jobs), 1):
            rows.extend(result)
            print(f"  {i}/{len(jobs)} queries", file=sys.stderr)
    table = summarise(rows)
    report = {
        "dataset": str(dataset),
        "queries": len(queries),
        "jobs": args.jobs,
        "table": table,
        "speedup_vs_framewise": speedups(rows),
        "cli": {
            d: time_cli(site_dir, queries[: args.timing_queries], d)
            for d in ("cnn", "sift")
            if any(v.startswith(d) for v in args.variants)
        },
        "cli_import_overhead_s": import_overhead(),
        "detector_build": build_times(site_dir),
        "rows": rows,
    }
    out = CACHE / "vision_pipeline.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    print(markdown(table))
    print(json.dumps({k: report[k] for k in ("speedup_vs_framewise", "cli",
                                             "cli_import_overhead_s", "detector_build")},
                     indent=1))  # fmt: skip
    print(f"(all rows in {out})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
