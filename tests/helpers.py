"""What the tests share: the bundled test data and two ways to run the CLI.

`run_cli` runs `sweeploc ARGS` in this process (fast: no interpreter start, no plugin
reload); `run_cli_subprocess` starts a fresh interpreter, as a user's shell would, for the
few smoke tests of exit codes and stderr.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path

DATA = Path(__file__).parent / "data"
TINY_SITE = DATA / "tiny_site"
REPO = Path(__file__).parent.parent
PLUGINS = Path(__file__).parent / "plugins"


@dataclass
class CliResult:
    """What a finished `sweeploc` run left: as subprocess.CompletedProcess names it."""

    returncode: int
    stdout: str
    stderr: str


def run_cli(*args, cwd=None) -> CliResult:
    """Run `sweeploc ARGS` in this process, capturing stdout, stderr and the exit code.

    An exception that escapes `main` becomes exit 1 with its traceback on stderr, as it would
    in a shell, so the tests that forbid tracebacks still see one.
    """
    from sweeploc_cli.cli.main import main

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    code = 0
    saved_argv = sys.argv
    sys.argv = ["sweeploc", *argv]
    try:
        with (
            contextlib.chdir(cwd or REPO),
            contextlib.redirect_stdout(out),
            contextlib.redirect_stderr(err),
        ):
            try:
                main(argv)
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            except Exception:  # noqa: BLE001 - reported like an uncaught error in a shell
                err.write(traceback.format_exc())
                code = 1
    finally:
        sys.argv = saved_argv
    return CliResult(code, out.getvalue(), err.getvalue())


def run_cli_subprocess(*args, cwd=None, env=None) -> subprocess.CompletedProcess:
    """Run `sweeploc ARGS` in a fresh interpreter, as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "sweeploc_cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd or REPO,
        timeout=300,
        env={**os.environ, **(env or {})},
    )


def write_site(folder: Path, raw: dict) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "site.json").write_text(json.dumps(raw))
    return folder


def one_error_line(result) -> str:
    """The single `Error:` line of a failed run (the test fails if there is not exactly one)."""
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("Error:")]
    assert len(errors) == 1, result.stderr
    assert "Traceback" not in result.stderr, result.stderr
    return errors[0]


def read_frames(video: Path) -> list:
    """Every frame of a video, decoded by OpenCV (BGR arrays)."""
    import cv2

    capture = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    capture.release()
    return frames
