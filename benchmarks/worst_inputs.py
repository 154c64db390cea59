"""Peak memory and time of the worst inputs SweepLoc still accepts (issue 12).

Each case runs one `sweeploc` command in a fresh process on an input just inside a limit of
docs/reliability.md (and one just outside, which must be refused cheaply), and reads that
process's peak resident memory (its VmHWM, read as it exits). A small baseline command shows
what the interpreter and the imports alone take.

Run: `python benchmarks/worst_inputs.py [--only NAME ...] [--keep DIR]`. Prints one row per
case: exit code, peak RSS (MB), wall time (s) and the first stderr line.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent
TINY_SITE = REPO / "tests" / "data" / "tiny_site"


# The child reports its own peak: VmHWM belongs to the exec'd process alone, while the
# kernel's ru_maxrss also counts the forked copy of this (large) parent before the exec.
CHILD = """
import atexit, sys
def peak():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            open(sys.argv[1], "w").write(line.split()[1])
atexit.register(peak)
from sweeploc_cli.cli.main import main
main(sys.argv[2:])
"""


def run(command: list[str]) -> tuple[int, float, float, str]:
    """(exit code, peak RSS in MB, wall seconds, first stderr line) of one fresh process."""
    started = time.perf_counter()
    with tempfile.TemporaryFile() as err, tempfile.NamedTemporaryFile("r") as peak:
        code = subprocess.run(
            [sys.executable, "-c", CHILD, peak.name, *command],
            stdout=subprocess.DEVNULL,
            stderr=err,
            cwd=REPO,
            check=False,
        ).returncode
        wall = time.perf_counter() - started
        err.seek(0)
        lines = [line for line in err.read().decode(errors="replace").splitlines() if line.strip()]
        peak_kb = float(peak.read() or "nan")
    first = next((line for line in lines if line.startswith("Error")), lines[0] if lines else "")
    return code, peak_kb / 1024, wall, first[:110]


def write_mjpeg(path: Path, size: tuple[int, int], frames: int, fps: float) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (size[1], size[0], 3), np.uint8)  # noise: the hardest to decode
    for _ in range(frames):
        writer.write(frame)
    writer.release()
    return path


ROW_BYTES = 21  # "%012.3f,%07.3f\n": fixed width, so a size limit maps to a row count


def write_compass(path: Path, seconds: float, hz: float = 100.0) -> Path:
    t = np.arange(0, seconds, 1 / hz)
    with path.open("w") as fh:
        fh.write("t_s,heading_deg\n")
        np.savetxt(fh, np.column_stack([t, (t * 40.0) % 360]), fmt="%012.3f,%07.3f")
    return path


def site_with(folder: Path, change) -> Path:
    shutil.copytree(TINY_SITE, folder, ignore=shutil.ignore_patterns("build"), dirs_exist_ok=True)
    raw = json.loads((folder / "site.json").read_text())
    change(folder, raw)
    (folder / "site.json").write_text(json.dumps(raw))
    return folder


def png_logo(folder: Path, raw: dict, side: int) -> None:
    cv2.imwrite(str(folder / "big.png"), np.zeros((side, side, 3), np.uint8))
    raw["landmarks"][0]["logo"] = {"source": "image", "path": "big.png"}


def json_at_limit(folder: Path, raw: dict, megabytes: float) -> None:
    """The shape that parses into the most memory per byte: a list of empty lists."""
    count = int(megabytes * 2**20 / 3)
    text = json.dumps(raw)[:-1] + ', "padding": [' + "[]," * (count - 1) + "[]]}"
    (folder / "site.json").write_text(text)


def cases(tmp: Path, built: Path) -> dict[str, list[str]]:
    built_s = str(built)
    found: dict[str, list[str]] = {
        "baseline: validate-site tiny": ["validate-site", str(TINY_SITE)]
    }

    def site_json(megabytes):
        folder = tmp / f"json-{megabytes}"
        shutil.copytree(
            TINY_SITE, folder, ignore=shutil.ignore_patterns("build"), dirs_exist_ok=True
        )
        json_at_limit(folder, json.loads((TINY_SITE / "site.json").read_text()), megabytes)
        return str(folder)

    found["site.json 31.9 MB of [] (limit 32)"] = ["validate-site", site_json(31.9)]
    found["site.json 33 MB (refused)"] = ["validate-site", site_json(33)]
    for side, label in ((7071, "logo 7071x7071 = 50.0 MP PNG"), (7100, "logo 7100x7100 (refused)")):
        folder = site_with(tmp / f"logo-{side}", lambda f, r, s=side: png_logo(f, r, s))
        found[label] = ["validate-site", str(folder)]
    found["simulate 7,200 frames 16x16"] = [
        "simulate", built_s, "--size", "16x16", "--duration-s", "120", "--fps", "60",
        "--exposure-s", "0", "--out", str(tmp / "sim-frames"),
    ]  # fmt: skip
    found["simulate 3840x2160 (4K), 2 frames"] = [
        "simulate", built_s, "--size", "3840x2160", "--duration-s", "1", "--fps", "2",
        "--out", str(tmp / "sim-big"),
    ]  # fmt: skip
    found["simulate 500 pedestrians"] = [
        "simulate", built_s, "--pedestrians", "500", "--out", str(tmp / "sim-peds"),
    ]  # fmt: skip
    compass = write_compass(tmp / "compass.csv", 10.0)
    video = write_mjpeg(tmp / "big.avi", (9000, 5500), 40, 30)  # 49.5 MP, 1.3 s
    found["locate 9000x5500 (49.5 MP) x 40 frames"] = [
        "locate", str(video), str(compass), "--site", built_s, "--work", str(tmp / "run-big"),
    ]  # fmt: skip
    video = write_mjpeg(tmp / "long.avi", (320, 240), 7200, 60)
    found["locate 7,200 frames 320x240"] = [
        "locate", str(video), str(write_compass(tmp / "long.csv", 121.0)), "--site", built_s,
        "--work", str(tmp / "run-long"),
    ]  # fmt: skip
    rows = (16 * 2**20 - 16) // ROW_BYTES - 100  # just inside the 16 MB limit
    big_log = write_compass(tmp / "huge.csv", rows / 100.0)
    short = write_mjpeg(tmp / "short.avi", (320, 240), 90, 30)
    found[f"compass log {big_log.stat().st_size / 2**20:.1f} MB (limit 16)"] = [
        "locate", str(short), str(big_log), "--site", built_s, "--work", str(tmp / "run-log"),
    ]  # fmt: skip
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="run the cases whose name contains one of these")
    parser.add_argument("--keep", type=Path, help="work in this folder and keep it")
    args = parser.parse_args()
    tmp = args.keep or Path(tempfile.mkdtemp(prefix="sweeploc-worst-"))
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        built = tmp / "built"
        if not built.exists():
            shutil.copytree(TINY_SITE, built, ignore=shutil.ignore_patterns("build"))
            code, *_ = run(["build-site", str(built), "--sweeps", "2000", "--detector", "sift"])
            if code:
                raise SystemExit("build-site of the tiny site failed")
        for output in [*tmp.glob("run-*"), *tmp.glob("sim-*")]:  # outputs of an earlier run
            shutil.rmtree(output)
        print(f"{'case':44} {'exit':>4} {'peak MB':>8} {'wall s':>7}  first line")
        for name, command in cases(tmp, built).items():
            if args.only and not any(word in name for word in args.only):
                continue
            code, peak, wall, line = run(command)
            print(f"{name:44} {code:>4} {peak:8.0f} {wall:7.1f}  {line}", flush=True)
    finally:
        if args.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
