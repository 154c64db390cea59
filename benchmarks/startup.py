"""Start-up cost of a fresh process: `sweeploc --help`, and everything `locate` imports before
it reads the video (the CLI, the API, every registered stage plugin, OpenCV).

Run: `python benchmarks/startup.py [--runs N] [--python PATH]`. PATH is the interpreter of the
install to measure (default this one), e.g. a runtime-only venv made from the wheel
(docs/install.md). Prints the median and the range of N fresh processes, and whether torch
was imported (it must not be: a built cnn runs from ONNX).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

LOCATE_IMPORTS = """
import sys, time
started = time.perf_counter()
import sweeploc_cli.cli.main, sweeploc_cli.site_runtime
from sweeploc_cli.core.registry import stage_registry
stage_registry()
import cv2
print(time.perf_counter() - started, "torch" in sys.modules)
"""


def fresh_seconds(command: list[str]) -> float:
    started = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--python", default=sys.executable)
    args = parser.parse_args()
    help_s = [
        fresh_seconds([args.python, "-m", "sweeploc_cli", "--help"]) for _ in range(args.runs)
    ]
    imports, torch = [], False
    for _ in range(args.runs):
        out = subprocess.run(
            [args.python, "-c", LOCATE_IMPORTS], check=True, capture_output=True, text=True
        ).stdout.split()
        imports.append(float(out[0]))
        torch |= out[1] == "True"
    for label, values in (
        ("sweeploc --help (whole process)", help_s),
        ("locate's imports", imports),
    ):
        print(
            f"{label:34s} median {statistics.median(values):.2f} s "
            f"(min {min(values):.2f}, max {max(values):.2f}, {args.runs} runs)"
        )
    print(f"torch imported by locate's imports: {'yes (a defect)' if torch else 'no'}")


if __name__ == "__main__":
    main()
