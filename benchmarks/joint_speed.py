"""What locate=joint costs against locate=robust (issue 17), in one run.

For each query of a data set (`sweeploc make-dataset`), on a site opened once: one untimed
warm-up, then `Site.locate(video, compass)` with locate=robust and with locate=joint,
alternating, in memory. The earlier stages are the same for both and the site caches nothing
between calls, so the difference is the locate stage's. Prints per locator the median warm
wall time per query, that time over the clip's length (issue 13's target for the default
pipeline: <= 0.10x), the locate stage's median and its worst, and the median error.

Run: `python benchmarks/joint_speed.py DATA --site SITE [--level ID] [--queries 30]`, e.g.
on `make-dataset site_packs/food_plaza --queries 30 --seed 1 --out DATA`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import sweeploc_cli.api as sweeploc

LOCATORS = ("robust", "joint")


def clip_seconds(query: Path) -> float:
    truth = json.loads((query / "truth.json").read_text())
    return float(truth["duration_s"])


def error_m(query: Path, where) -> float | None:
    if not where.success:
        return None
    truth = json.loads((query / "truth.json").read_text())["position_xy_m"]
    return ((where.xy_m[0] - truth[0]) ** 2 + (where.xy_m[1] - truth[1]) ** 2) ** 0.5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data", type=Path)
    parser.add_argument("--site", type=Path, required=True)
    parser.add_argument("--level")
    parser.add_argument("--queries", type=int, default=30)
    args = parser.parse_args()
    queries = sorted(p.parent for p in args.data.glob("*/video.mp4"))[: args.queries]
    if not queries:
        sys.exit(f"{args.data} holds no query folders with video.mp4")
    site = sweeploc.open_site(args.site, level=args.level)
    site.locate(queries[0] / "video.mp4", queries[0] / "compass.csv")  # warm-up, untimed
    rows = {name: [] for name in LOCATORS}
    for n, query in enumerate(queries):
        for name in LOCATORS:
            started = time.perf_counter()
            where = site.locate(query / "video.mp4", query / "compass.csv", stages={"locate": name})
            wall = time.perf_counter() - started
            rows[name].append(
                {
                    "per_clip": wall / clip_seconds(query),
                    "wall_s": wall,
                    "locate_s": where.timings_s["locate"],
                    "error_m": error_m(query, where),
                }
            )
        print(f"query {n + 1}/{len(queries)}", file=sys.stderr, flush=True)
    print(f"{args.site} ({len(queries)} queries, warm, in memory)")
    print("locator  wall s  x clip  locate ms  worst locate ms  median error m  localized")
    for name, got in rows.items():
        errors = [r["error_m"] for r in got if r["error_m"] is not None]
        print(
            f"{name:7s} {statistics.median(r['wall_s'] for r in got):7.3f} "
            f"{statistics.median(r['per_clip'] for r in got):7.3f} "
            f"{1000 * statistics.median(r['locate_s'] for r in got):10.1f} "
            f"{1000 * max(r['locate_s'] for r in got):16.1f} "
            f"{statistics.median(errors) if errors else float('nan'):15.2f} "
            f"{len(errors):5d}/{len(got)}"
        )
    joint = statistics.median(r["per_clip"] for r in rows["joint"])
    verdict = "PASS" if joint <= 0.10 else "MISS"
    print(f"target warm locate with joint <= 0.10x the clip: {joint:.3f} {verdict}")


if __name__ == "__main__":
    main()
