"""Rendering speed of the sweep simulator: frames per second on ONE core.

Target (issue 2): an 800x600 frame at 30 frames/s or faster, i.e. a 6 s clip in at most 6 s.
Run: `make bench` or `python benchmarks/render_speed.py [--site S] [--clips N] [--size WxH]`.
The time covers everything simulate does per clip (sweep, compass, strips, frames, truth,
encoding, writing) except loading the site and building its scene once.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402

cv2.setNumThreads(1)

from sweeploc_cli.models.site import load_site  # noqa: E402
from sweeploc_cli.sim.clip import SimParams, simulate_clip  # noqa: E402
from sweeploc_cli.sim.scene import scene_for  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--site", default=str(Path(__file__).parent.parent / "site_packs/food_plaza")
    )
    parser.add_argument("--clips", type=int, default=3)
    parser.add_argument("--size", default="800x600")
    parser.add_argument("--duration-s", type=float, default=6.0)
    args = parser.parse_args(argv)
    size = tuple(int(v) for v in args.size.split("x"))
    site = load_site(args.site)
    t0 = time.perf_counter()
    scene_for(site)
    print(f"site {site.name}: scene built in {time.perf_counter() - t0:.2f} s (once per process)")
    rates = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.clips):
            params = SimParams(seed=seed, size=size, duration_s=args.duration_s)
            t0 = time.perf_counter()
            truth = simulate_clip(site, params, Path(tmp) / f"c{seed}")
            elapsed = time.perf_counter() - t0
            n = truth["frame_count"]
            rates.append(n / elapsed)
            sweep = truth["sweep"]
            print(
                f"clip {seed}: {n} frames {size[0]}x{size[1]} ({sweep['sweep_deg']:.0f} deg "
                f"sweep) in {elapsed:.2f} s = {n / elapsed:.1f} frames/s "
                f"({elapsed / args.duration_s:.2f} s per second of video)"
            )
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    mean = sum(rates) / len(rates)
    print(f"mean {mean:.1f} frames/s on one core (target >= 30); peak RSS {peak_mib:.0f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
