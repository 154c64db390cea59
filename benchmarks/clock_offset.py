"""A heading log whose clock is off the video's, with and without locate's clock offset term.

A phone's heading log and its video are started by two different pieces of software: a
browser's `MediaRecorder` and its `deviceorientation` events, or an app's camera and sensor
threads. Their clocks can differ by tens of milliseconds (the phone page's browser test once
came 81 ms early, and the fix was 2.65 m off where the sweep's own files gave 0.52 m).
During a sweep an offset s bends each bearing by the turn rate w(t) times s, which a
constant bias absorbs only while the turn is steady.

Each query of a data set (`sweeploc make-dataset`) is localized with its compass log's clock
shifted by each of --shifts-ms (+: each reading is stamped that much later than it was taken;
the readings keep their times, and the headings are resampled, held at the log's ends, so the
log still covers the video), with each of --priors-s as `time_offset_prior_s` (default: the
default pipeline's 0.1 s, and 0: the term off). Prints, per shift, each prior's median and p90
error, how many were localized, and the fitted offset (median); the simulator's compass
already lags its truth by its fusion latency (`lag_s`, 30 ms), so a shift of d ms is a fitted
offset of about -(d + 30) ms.

Run: `python benchmarks/clock_offset.py --data DIR [--site SITE] [--level N] [--queries 30]`
after `sweeploc build-site SITE`.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

import sweeploc_cli.api as sweeploc

REPO = Path(__file__).resolve().parent.parent


def shifted_log(compass_csv: Path, out: Path, shift_ms: float) -> Path:
    """compass_csv (t_s, heading_deg) with each heading stamped shift_ms later."""
    rows = list(csv.DictReader(compass_csv.open()))
    t = np.array([float(r["t_s"]) for r in rows])
    heading = np.unwrap([float(r["heading_deg"]) for r in rows], period=360.0)
    moved = np.interp(t - shift_ms / 1000, t, heading) % 360.0
    with out.open("w", newline="") as f:
        f.write("t_s,heading_deg\n")
        f.writelines(f"{a:.4f},{b:.3f}\n" for a, b in zip(t, moved, strict=True))
    return out


def error_m(location, truth_xy) -> float | None:
    if not location.success:
        return None
    return float(np.hypot(*np.subtract(location.xy_m, truth_xy)))


def percentile(values, q) -> float | None:
    return float(np.percentile(values, q)) if values else None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--site", type=Path, default=REPO / "site_packs" / "food_plaza")
    parser.add_argument("--level", default=None, help="the site's level (a multi-level site)")
    parser.add_argument("--queries", type=int, default=30)
    parser.add_argument("--shifts-ms", default="-100,-50,0,50,100")
    parser.add_argument("--priors-s", default="0.1,0")
    args = parser.parse_args(argv)
    ways = {
        f"prior {v}": {"locate": {"time_offset_prior_s": float(v)}}
        for v in args.priors_s.split(",")
    }
    listing = args.data / "dataset.json"
    if not listing.is_file():
        sys.exit(f"{listing} is missing: make one with `sweeploc make-dataset`")
    shifts = [float(v) for v in args.shifts_ms.split(",")]
    entries = json.loads(listing.read_text())["queries"][: args.queries]
    site = sweeploc.open_site(args.site, level=args.level)
    rows = []  # (shift, way, error or None, fitted offset or None)
    with tempfile.TemporaryDirectory(prefix="clock-offset-") as tmp:
        for n, entry in enumerate(entries):
            query = args.data / entry["path"]
            truth = json.loads((query / "truth.json").read_text())["position_xy_m"]
            for shift in shifts:
                # one work folder per shifted log: the second way reruns locate alone
                work = Path(tmp) / f"{entry['path']}{shift:+g}"
                work.mkdir()
                log = shifted_log(query / "compass.csv", work / "compass.csv", shift)
                for way, settings in ways.items():
                    where = site.locate(
                        query / "video.mp4", log, settings=settings, work=work / "run"
                    )
                    model = where.compass_model or {}
                    rows.append((shift, way, error_m(where, truth), model.get("time_offset_s")))
            print(f"  [{n + 1}/{len(entries)}] {entry['path']}", file=sys.stderr, flush=True)

    def cell(v, unit="m"):
        return "    -" if v is None else f"{v:5.2f} {unit}"

    print(f"clock offset: {len(entries)} queries of {args.data} on {args.site.name}")
    print("shift ms  way           median      p90   localized  fitted offset (median, ms)")
    for shift in shifts:
        for way in ways:
            mine = [r for r in rows if r[0] == shift and r[1] == way]
            errors = [r[2] for r in mine if r[2] is not None]
            fitted = [1000 * r[3] for r in mine if r[3] is not None]
            fit = f"{statistics.median(fitted):+6.0f}" if fitted else "     -"
            print(
                f"{shift:+8.0f}  {way:11s}  {cell(percentile(errors, 50))}  "
                f"{cell(percentile(errors, 90))}  {len(errors):4d}/{len(mine):<4d}  {fit}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
