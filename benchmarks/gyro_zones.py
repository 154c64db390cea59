"""Gyro-fused against compass-only headings near the mall's magnetic zones (issue 14).

Sweeps are simulated at standing positions within `--near-m` (5) of an escalator or a lift
(the mall's magnetic zones) and elsewhere, each localized two ways on one warm site:

    compass     video.mp4 + compass.csv: the simulated phone compass, with the zones' deflection
    fused       the same sweep as an OpenCamera Sensors recording (`sim/phone_exports.py`): a
                magnetometer that carries the same compass errors, a gyroscope that sees none
                of them, fused by the Fusion AHRS (`models/opencamera.py`)

Prints the median position error of both, near the zones and elsewhere, and the targets:
near the zones, fused at least 30% below compass; elsewhere, no loss.

Run: `python benchmarks/gyro_zones.py [--queries 20] [--site site_packs/mall/levels/1]`
after `sweeploc build-site site_packs/mall --level 1`.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np
import shapely

import sweeploc_cli.api as sweeploc
from sweeploc_cli.sim.clip import SimParams, simulate_clip, sweep_clearance_m
from sweeploc_cli.sim.phone_exports import write_opencamera_export

REPO = Path(__file__).resolve().parent.parent


def positions(site, count: int, near_m: float, near: bool, rng) -> list[tuple[float, float]]:
    """`count` standing positions within near_m of a magnetic zone (or farther than it)."""
    zones = shapely.union_all([zone.polygon for zone in site.magnetic_zones])
    clearance = sweep_clearance_m(SimParams())
    found: list[tuple[float, float]] = []
    while len(found) < count:
        for xy in site.geometry.random_accessible_points(rng, 200, margin_m=clearance):
            distance = shapely.distance(zones, shapely.Point(*xy))
            if (distance <= near_m) == near:
                found.append((float(xy[0]), float(xy[1])))
                if len(found) == count:
                    break
    return found


def error_m(location, truth_xy) -> float | None:
    if not location.success:
        return None
    return float(np.hypot(*np.subtract(location.xy_m, truth_xy)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--site", type=Path, default=REPO / "site_packs" / "mall" / "levels" / "1")
    parser.add_argument("--queries", type=int, default=20, help="per group (20)")
    parser.add_argument("--near-m", type=float, default=5.0)
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args(argv)
    site = sweeploc.open_site(args.site)
    rng = np.random.default_rng(args.seed)
    groups = {
        "near zones": positions(site.model, args.queries, args.near_m, True, rng),
        "elsewhere": positions(site.model, args.queries, args.near_m, False, rng),
    }
    results: dict[str, dict[str, list]] = {}
    with tempfile.TemporaryDirectory(prefix="gyro-zones-") as tmp:
        n = 0
        for group, spots in groups.items():
            results[group] = {"compass": [], "fused": []}
            for at in spots:
                n += 1
                clip = Path(tmp) / f"q{n:03d}"
                truth = simulate_clip(site.model, SimParams(at=at, seed=args.seed * 1000 + n), clip)
                write_opencamera_export(clip, clip / "opencamera", n)
                compass = site.locate(clip / "video.mp4", clip / "compass.csv")
                fused = site.locate(clip / "opencamera")
                for name, where in (("compass", compass), ("fused", fused)):
                    results[group][name].append(error_m(where, truth["position_xy_m"]))
                zone = truth["compass"]["mean_zone_deflection_deg"]
                print(f"  [{n}] {group} at {at[0]:.1f},{at[1]:.1f}: zone {zone:+.1f} deg, "
                      f"compass {results[group]['compass'][-1]}, fused "
                      f"{results[group]['fused'][-1]}", file=sys.stderr, flush=True)  # fmt: skip

    def summary(values):
        done = [v for v in values if v is not None]
        return (statistics.median(done) if done else None), len(values) - len(done)

    print(f"gyro-fused vs compass-only headings, {args.site.name}, {args.queries} per group")
    medians = {}
    for group, ways in results.items():
        for name, values in ways.items():
            median, lost = summary(values)
            medians[group, name] = median
            shown = "-" if median is None else f"{median:.2f}"
            print(f"  {group:11s} {name:8s} median {shown} m, {lost} not localized")
    near_gain = 1 - medians["near zones", "fused"] / medians["near zones", "compass"]
    far_change = medians["elsewhere", "fused"] / medians["elsewhere", "compass"] - 1
    print(f"target: near zones fused >= 30% below compass: {near_gain:.0%} "
          f"{'PASS' if near_gain >= 0.30 else 'MISS'}")  # fmt: skip
    print(
        f"target: elsewhere no loss: {far_change:+.0%} {'PASS' if far_change <= 0.05 else 'MISS'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
