"""Accuracy of the geometric half of SweepLoc (filter + locate) fed by detect=oracle.

For each simulated food-plaza query (simulator defaults, 800x600) and each oracle confusion
rate, runs every filter (hmm, argmax) x locate (robust, ga, de, mean) pipeline and prints, per
variant: mean, median and 90th-percentile error, success rate, sequence identification
accuracy (LCS, paper 7.1), and the median time of the filter and locate stages.

Run: `python benchmarks/pipeline_accuracy.py [--queries 50] [--confusion 0 0.15] [--jobs 2]`.
It builds the site and renders the data set on first use (cached under benchmarks/.cache/).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from sweeploc_cli.evaluate.metrics import identification_accuracy  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
CACHE = Path(__file__).resolve().parent / ".cache"
FILTERS = ("hmm", "argmax")
LOCATORS = ("robust", "ga", "de", "mean")


def ensure_dataset(site_dir: Path, queries: int, seed: int) -> Path:
    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.sim.clip import SimParams
    from sweeploc_cli.sim.dataset_writer import make_dataset
    from sweeploc_cli.sitebuild.tables import build_site

    site = load_site(site_dir)
    folder, reused = build_site(site)
    print(f"site build: {folder} ({'cached' if reused else 'built'})", file=sys.stderr)
    out = CACHE / f"{site.name}-{queries}-seed{seed}"
    if not (out / "dataset.json").is_file():
        print(f"rendering {queries} queries into {out} ...", file=sys.stderr)
        make_dataset(site, out, queries, seed, SimParams())
    return out


def run_query(args) -> list[dict]:
    """Every variant on one query (the shared upstream stages run once, then come from cache)."""
    site_dir, query_dir, confusions = args
    from sweeploc_cli.core.pipeline import run_pipeline
    from sweeploc_cli.core.registry import stage_registry
    from sweeploc_cli.core.selection import resolve_selection
    from sweeploc_cli.core.workspace import Workspace
    from sweeploc_cli.query import Query, open_context

    registry = stage_registry()
    truth = json.loads((query_dir / "truth.json").read_text())
    true_xy = truth["position_xy_m"]
    true_sequence = [e["landmark"] for e in truth["landmark_sequence"]]
    ctx = open_context(Query(site_dir, query_dir / "video.mp4", query_dir / "compass.csv"))
    rows = []
    for confusion in confusions:
        workspace = Workspace(CACHE / "runs" / f"{query_dir.parent.name}-{query_dir.name}")
        for filter_name in FILTERS:
            for locate_name in LOCATORS:
                selection = resolve_selection(
                    registry,
                    {
                        "detect": "oracle",
                        "track": "iou",
                        "filter": filter_name,
                        "locate": locate_name,
                    },
                    {"detect": {"confusion": confusion}},
                )
                result = run_pipeline(
                    ctx, selection, workspace, registry, force={"filter", "locate"}
                )
                loc = result.artifacts["locate"].data
                found = [o["landmark"] for o in result.artifacts["filter"].data["observations"]]
                accuracy = identification_accuracy(true_sequence, found)
                rows.append(
                    {
                        "query": query_dir.name,
                        "confusion": confusion,
                        "filter": filter_name,
                        "locate": locate_name,
                        "success": bool(loc["success"]),
                        "error_m": math.dist(loc["xy_m"], true_xy) if loc["success"] else None,
                        "crb_m": loc.get("crb_m"),
                        "identification": accuracy,
                        "landmarks_used": len(loc.get("landmarks") or []),
                        "filter_s": result.records["filter"].elapsed_s,
                        "locate_s": result.records["locate"].elapsed_s,
                        "upstream_s": {
                            k: result.records[k].elapsed_s for k in ("detect", "track", "identify")
                        },
                    }
                )
    return rows


def time_stages(site_dir: Path, queries: list[Path], confusion: float, repeats: int = 5) -> dict:
    """Median wall time (ms) of each filter and locator, run alone in this process, warmed up.

    The accuracy pass runs queries in parallel, so its stage times include contention; this
    pass times one stage at a time on the cached upstream artifacts.
    """
    from sweeploc_cli.core.pipeline import run_pipeline
    from sweeploc_cli.core.registry import stage_registry
    from sweeploc_cli.core.selection import resolve_selection
    from sweeploc_cli.core.workspace import Workspace
    from sweeploc_cli.query import Query, open_context

    registry = stage_registry()
    times: dict[str, list[float]] = {}
    for query_dir in queries:
        ctx = open_context(Query(site_dir, query_dir / "video.mp4", query_dir / "compass.csv"))
        workspace = Workspace(CACHE / "runs" / f"{query_dir.parent.name}-{query_dir.name}")
        choice = {"detect": "oracle", "track": "iou", "filter": "hmm"}
        selection = resolve_selection(registry, choice, {"detect": {"confusion": confusion}})
        artifacts = run_pipeline(ctx, selection, workspace, registry).artifacts
        stages = [("filter", name) for name in FILTERS] + [("locate", n) for n in LOCATORS]
        for kind, name in stages:
            stage = registry.get(kind, name)()
            stage.run(ctx, artifacts)  # warm-up: lazy imports, caches
            samples = []
            for _ in range(repeats):
                started = time.perf_counter()
                stage.run(ctx, artifacts)
                samples.append(time.perf_counter() - started)
            times.setdefault(f"{kind}={name}", []).append(1000 * float(np.median(samples)))
    return {name: float(np.median(v)) for name, v in times.items()}


def summarise(rows: list[dict]) -> list[dict]:
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["confusion"], r["filter"], r["locate"]), []).append(r)
    table = []
    for (confusion, filter_name, locate_name), rs in sorted(groups.items()):
        errors = np.array([r["error_m"] for r in rs if r["success"]])
        ident = [r["identification"] for r in rs if r["identification"] is not None]
        ratios = [r["error_m"] / r["crb_m"] for r in rs if r["success"] and r.get("crb_m")]
        table.append(
            {
                "confusion": confusion,
                "filter": filter_name,
                "locate": locate_name,
                "queries": len(rs),
                "mean_m": float(errors.mean()) if len(errors) else None,
                "median_m": float(np.median(errors)) if len(errors) else None,
                "p90_m": float(np.percentile(errors, 90)) if len(errors) else None,
                "success": len(errors) / len(rs),
                "identification": float(np.mean(ident)) if ident else None,
                "error_over_crb": float(np.mean(ratios)) if ratios else None,
                "filter_ms": 1000 * float(np.median([r["filter_s"] for r in rs])),
                "locate_ms": 1000 * float(np.median([r["locate_s"] for r in rs])),
            }
        )
    return table


def markdown(table: list[dict]) -> str:
    lines = [
        "| confusion | filter | locate | mean (m) | median (m) | p90 (m) | success "
        "| LCS id. acc. | error / CRB | filter (ms) | locate (ms) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    fmt = lambda v, spec: "n/a" if v is None else format(v, spec)  # noqa: E731
    for r in table:
        lines.append(
            f"| {r['confusion']:g} | {r['filter']} | {r['locate']} | {fmt(r['mean_m'], '.2f')} | "
            f"{fmt(r['median_m'], '.2f')} | {fmt(r['p90_m'], '.2f')} | {r['success']:.0%} | "
            f"{fmt(r['identification'], '.1%')} | {fmt(r['error_over_crb'], '.2f')} | "
            f"{r['filter_ms']:.1f} | {r['locate_ms']:.1f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--site", default=str(REPO / "site_packs" / "food_plaza"))
    parser.add_argument("--queries", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--confusion", type=float, nargs="+", default=[0.0, 0.15])
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--timing-queries", type=int, default=10)
    args = parser.parse_args(argv)
    site_dir = Path(args.site).resolve()
    dataset = ensure_dataset(site_dir, args.queries, args.seed)
    queries = [
        dataset / q["path"] for q in json.loads((dataset / "dataset.json").read_text())["queries"]
    ]
    started = time.perf_counter()
    rows: list[dict] = []
    jobs = [(site_dir, q, tuple(args.confusion)) for q in queries]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for done, query_rows in enumerate(pool.map(run_query, jobs), 1):
            rows.extend(query_rows)
            print(f"\r{done}/{len(jobs)} queries", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    table = summarise(rows)
    timing = time_stages(site_dir, queries[: args.timing_queries], max(args.confusion))
    (CACHE / f"pipeline_accuracy-{dataset.name}.json").write_text(
        json.dumps({"rows": rows, "table": table, "timing_ms": timing}, indent=1)
    )
    print(
        f"{len(queries)} queries of {dataset.name}, {time.perf_counter() - started:.0f} s, "
        f"jobs {args.jobs}, {time.strftime('%Y-%m-%d')}"
    )
    print(markdown(table))
    print()
    print(f"Stage time alone (median over {args.timing_queries} queries, one process, ms):")
    print("| stage | ms |\n|---|---|")
    for name, ms in timing.items():
        print(f"| {name} | {ms:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
