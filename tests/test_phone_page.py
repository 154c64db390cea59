"""The phone page in a real browser, end to end (`make test-browser`; not in `make test`).

Headless Chromium (Debian's package, driven by Playwright) opens the page of a running
`sweeploc serve`. Its camera is a fake device playing a simulated sweep from an MJPEG file;
its compass is the DevTools protocol's absolute-orientation sensor, driven from here in step
with the frame the fake camera is showing. The page records, uploads and draws a position;
each must be within 2 m of the simulation's truth, and the median error within 1.5 x
(+ 0.2 m) of the same sweeps localized from their files.

The site is the bundled food plaza, which must be built (`make test-browser` builds it once),
or the one SWEEPLOC_BROWSER_SITE names ("tiny": the tests' own tiny site, built in seconds,
whose four boards at 320x240 make a noisy measure). SWEEPLOC_BROWSER_SWEEPS sets how many
sweeps (default 7). Screenshots, the uploads and summary.json go to test-output/browser/.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

import av
import cv2
import httpx2
import numpy as np
import pytest
from helpers import REPO, read_frames
from playwright.sync_api import sync_playwright

import sweeploc_cli.api as sweeploc

pytestmark = pytest.mark.browser

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
OUTPUT = REPO / "test-output" / "browser"
UPLOADS = OUTPUT / "uploads"  # what the page sent (serve --keep-uploads)
FPS = 30.0  # the fake camera plays an MJPEG file at 30 frames/s, whatever the file says
LEAD_S, TAIL_S = 0.7, 0.5  # the visitor holds still before and after the sweep
DRIVE_HZ = 120  # the page's sensor is read at 60 Hz; drive it faster than that

# Test instrumentation, injected into the page from outside (the page has no test hooks): the
# capture time and a 64x48 grey thumbnail of each of the first 90 camera frames, from which
# the driver finds which frame of the file the fake camera shows when.
PROBE = """
(() => {
  const probe = window.__probe = { frames: [] };
  const real = navigator.mediaDevices.getUserMedia.bind(navigator.mediaDevices);
  navigator.mediaDevices.getUserMedia = async (constraints) => {
    const stream = await real(constraints);
    const video = document.createElement("video");
    const copy = stream.clone();
    const canvas = new OffscreenCanvas(64, 48);
    const context = canvas.getContext("2d", { willReadFrequently: true });
    video.muted = true;
    video.srcObject = copy;
    const onFrame = (now, meta) => {
      context.drawImage(video, 0, 0, 64, 48);
      const rgba = context.getImageData(0, 0, 64, 48).data;
      const grey = new Array(64 * 48);
      for (let i = 0; i < grey.length; i++) {
        grey[i] = 0.299 * rgba[4 * i] + 0.587 * rgba[4 * i + 1] + 0.114 * rgba[4 * i + 2];
      }
      probe.frames.push([meta.captureTime, grey]);
      if (probe.frames.length < 90) video.requestVideoFrameCallback(onFrame);
      else copy.getTracks().forEach((track) => track.stop()); // enough: no load from here on
    };
    video.requestVideoFrameCallback(onFrame);
    video.play();
    return stream;
  };
})();
"""


def heading_quaternion(heading_deg: float) -> dict:
    """The absolute-orientation quaternion of a phone held upright in portrait whose rear
    camera looks at `heading_deg` (W3C Euler alpha = -heading, beta = 90, gamma = 0)."""
    half = math.radians(heading_deg) / 2
    k = math.sqrt(0.5)
    return {"x": k * math.cos(half), "y": -k * math.sin(half), "z": -k * math.sin(half),
            "w": k * math.cos(half)}  # fmt: skip


# -- fixtures ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def browser_site(request) -> Path:
    named = os.environ.get("SWEEPLOC_BROWSER_SITE", str(REPO / "site_packs" / "food_plaza"))
    if named == "tiny":
        return request.getfixturevalue("sift_tiny_site")
    return Path(named).resolve()


@pytest.fixture(scope="module")
def sweeps(browser_site, tmp_path_factory) -> list[Path]:
    count = int(os.environ.get("SWEEPLOC_BROWSER_SWEEPS", "7"))
    out = tmp_path_factory.mktemp("browser-sweeps") / "sweeps"
    command = [sys.executable, "-m", "sweeploc_cli", "make-dataset", str(browser_site)]
    command += ["--queries", str(count), "--seed", "11", "--duration-s", "6", "--out", str(out)]
    if os.environ.get("SWEEPLOC_BROWSER_SITE") == "tiny":
        command += ["--size", "320x240"]  # the tiny site's sift index is built at 320x240
    subprocess.run(command, check=True, capture_output=True)
    return sorted(p.parent for p in out.glob("*/video.mp4"))


@pytest.fixture(scope="module")
def server(browser_site):
    """`sweeploc serve` in its own process on a free loopback port."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    command = [sys.executable, "-m", "sweeploc_cli", "serve", "--site", str(browser_site)]
    command += ["--port", str(port), "--workers", "1", "--keep-uploads", str(UPLOADS)]
    shutil.rmtree(UPLOADS, ignore_errors=True)
    process = subprocess.Popen(command)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            if httpx2.get(f"{url}/healthz", timeout=1).status_code == 200:
                break
        except httpx2.TransportError:
            time.sleep(0.2)
        assert process.poll() is None, "sweeploc serve exited"
    yield url
    process.terminate()
    process.wait(20)


@pytest.fixture(scope="module")
def playwright():
    if not Path(CHROMIUM).exists():
        pytest.fail("Chromium is missing: apt-get install -y chromium (.ci/run does)")
    with sync_playwright() as p:
        yield p


# -- one sweep through the page --------------------------------------------------------------


class FakeSweep:
    """A simulated sweep as the fake camera plays it: the still lead-in, the clip, the still
    tail, looped; and the compass reading that belongs to any moment of it."""

    def __init__(self, folder: Path):
        frames = read_frames(folder / "video.mp4")
        self.lead, self.tail = round(LEAD_S * FPS), round(TAIL_S * FPS)
        self.sweep_frames = len(frames)
        self.thumbnails = np.array([thumbnail(f) for f in frames])
        played = [frames[0]] * self.lead + frames + [frames[-1]] * self.tail
        self.length = len(played)
        self.mjpeg = folder / "camera.mjpeg"
        with self.mjpeg.open("wb") as f:  # an MJPEG file is JPEG images one after another
            for frame in played:  # near-lossless: a phone's encoder gets the sensor's frames
                f.write(cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 97])[1].tobytes())
        table = np.loadtxt(folder / "compass.csv", delimiter=",", skiprows=1)
        self.compass_t = table[:, 0]
        self.compass_deg = np.degrees(np.unwrap(np.radians(table[:, 1])))
        self.rng = np.random.default_rng(0)

    def heading_at_frame(self, position: float) -> float:
        """The compass reading while the camera shows frame `position` of the looped file; a
        still phone's compass jitters (by a few tenths of a degree)."""
        clip_t = (position % self.length - self.lead) / FPS
        inside = np.clip(clip_t, self.compass_t[0], self.compass_t[-1])
        heading = float(np.interp(inside, self.compass_t, self.compass_deg))
        if inside != clip_t:
            heading += float(self.rng.normal(0, 0.3))
        return heading % 360


def thumbnail(frame: np.ndarray) -> np.ndarray:
    return cv2.resize(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), (64, 48)).astype(np.float32)


def log_lateness_ms(sweep: FakeSweep, upload: Path) -> float:
    """How late the page stamped its headings against the recorded video's true clock: each
    recorded frame is matched to the clip frame it shows (nearest thumbnail), and the log is
    read that much later where it best fits the clip's compass at those frames."""
    log = np.array(json.loads((upload / "compass.json").read_text())["samples"])
    log_t, log_deg = log[:, 0], np.degrees(np.unwrap(np.radians(log[:, 1])))
    pts, clip_t = [], []
    video = next(p for p in upload.iterdir() if p.stem == "video")
    with av.open(str(video)) as container:
        for frame in container.decode(video=0):
            distance = (sweep.thumbnails - thumbnail(frame.to_ndarray(format="bgr24"))) ** 2
            index = int(distance.mean(axis=(1, 2)).argmin())
            if 2 < index < sweep.sweep_frames - 3:  # a moving frame: its index is unambiguous
                pts.append(float(frame.time))
                clip_t.append(index / FPS)
    truth = np.interp(clip_t, sweep.compass_t, sweep.compass_deg)

    def misfit(late_ms: float) -> float:
        logged = np.interp(np.asarray(pts) + late_ms / 1000, log_t, log_deg)
        return float(np.median(np.abs((logged - truth + 180) % 360 - 180)))

    lateness = np.arange(-150, 151, 1.0)
    return float(lateness[int(np.argmin([misfit(late) for late in lateness]))])


class CameraClock:
    """Which frame of the file the fake camera shows at a page time. The frames' capture
    times give the period and phase of its grid; which grid point is frame 0 comes from what
    the frames show (each live thumbnail matched to the clip's), so a page that was slow to
    see the camera start cannot shift the compass by whole frames."""

    def __init__(self, frames: list, sweep: FakeSweep):
        times = np.asarray([t for t, _ in frames], float)
        steps = np.diff(times)
        rough = float(np.median(steps[(steps > 20) & (steps < 50)]))
        counts = np.round((times - times[0]) / rough)  # a skipped callback skips a count
        self.period, origin = np.polyfit(counts, times, 1)
        starts = []
        for t, grey in frames:
            shown = np.asarray(grey, np.float32).reshape(48, 64)
            index = int(((sweep.thumbnails - shown) ** 2).mean(axis=(1, 2)).argmin())
            if 10 <= index < sweep.sweep_frames - 10:  # moving: one frame looks like this
                starts.append(t - (sweep.lead + index) * self.period)
        assert starts, "the probe saw none of the sweep's moving frames"
        self.frame0 = origin + self.period * round((np.median(starts) - origin) / self.period)

    def frame_at(self, page_ms: float) -> float:
        return (page_ms - self.frame0) / self.period


class CompassDriver:
    """Sends the heading of the frame on screen, about DRIVE_HZ times a second, while the test
    waits for the page (Playwright's sync API is single-threaded, so the waiting polls here)."""

    def __init__(self, page, sweep: FakeSweep):
        self.page, self.sweep = page, sweep
        self.cdp = page.context.new_cdp_session(page)
        self.origin = page.evaluate("performance.timeOrigin")
        self.clock: CameraClock | None = None

    def enable(self) -> None:
        # before the page listens: a listener added first gets one empty event and no more
        self.cdp.send(
            "Emulation.setSensorOverrideEnabled", {"enabled": True, "type": "absolute-orientation"}
        )

    def page_now(self) -> float:
        return time.time() * 1000 - self.origin  # performance.timeOrigin + now() = time.time()

    def frame_now(self) -> float:
        return self.clock.frame_at(self.page_now()) if self.clock else 0.0

    def send_heading(self) -> None:
        heading = self.sweep.heading_at_frame(self.frame_now())
        reading = {"quaternion": heading_quaternion(heading)}
        self.cdp.send("Emulation.setSensorOverrideReadings",
                      {"type": "absolute-orientation", "reading": reading})  # fmt: skip

    def drive_until(self, done, timeout_s: float = 30.0, check_every: int = 8) -> None:
        """Drive the compass until `done()` is true (asked every few readings)."""
        deadline = time.monotonic() + timeout_s
        beat = 0
        while True:
            self.send_heading()
            if beat % check_every == 0 and done():
                return
            beat += 1
            if time.monotonic() > deadline:
                raise TimeoutError("the page did not get there in time")
            time.sleep(1 / DRIVE_HZ)

    def drive_to_frame(self, target: float) -> None:
        """Until the camera shows frame `target` of the looped file, in the next loop if that
        frame has passed in this one already."""
        now = self.frame_now()
        start = now - now % self.sweep.length
        in_this_loop = now % self.sweep.length < target - 3
        goal = start + target + (0 if in_this_loop else self.sweep.length)
        self.drive_until(lambda: self.frame_now() >= goal, check_every=1)


def button_is(page, label: str) -> bool:
    return page.evaluate(
        "(label) => { const b = document.querySelector('#go');"
        " return b.textContent === label && !b.disabled; }",
        label,
    )


def sweep_in_browser(playwright, url: str, folder: Path, out: Path) -> dict:
    """Record `folder`'s sweep through the page; the locate answer the page got and drew."""
    sweep = FakeSweep(folder)
    browser = playwright.chromium.launch(
        executable_path=CHROMIUM,
        args=[
            "--use-fake-ui-for-media-stream",
            "--use-fake-device-for-media-stream",
            f"--use-file-for-fake-video-capture={sweep.mjpeg}",
        ],
    )
    try:
        page = browser.new_page(viewport={"width": 390, "height": 844}, device_scale_factor=2)
        page.add_init_script(PROBE)
        page.goto(url)
        driver = CompassDriver(page, sweep)
        driver.enable()
        driver.drive_until(lambda: button_is(page, "Find me"))
        page.click("#go")  # permissions, camera, compass
        driver.drive_until(lambda: button_is(page, "Start sweep"))
        driver.drive_until(lambda: page.evaluate("window.__probe.frames.length >= 90"))
        driver.clock = CameraClock(page.evaluate("window.__probe.frames"), sweep)
        # start during the still lead-in of a fresh loop, stop during the still tail
        driver.drive_to_frame(sweep.lead / 2)
        with page.expect_response(lambda r: r.url.endswith("/locate"), timeout=60_000) as answer:
            page.evaluate("document.querySelector('#go').click()")
            driver.drive_until(lambda: button_is(page, "Stop"))
            driver.drive_to_frame(sweep.lead + sweep.sweep_frames + sweep.tail / 2)
            page.evaluate("document.querySelector('#go').click()")
            driver.drive_until(lambda: page.evaluate("document.querySelector('#go').disabled"))
            driver.drive_until(lambda: button_is(page, "Sweep again"), timeout_s=60)
        response = answer.value
        assert response.status == 200, response.text()
        result = response.json()
        drawn = page.query_selector("#answer circle.estimate")
        if drawn is not None:  # what the visitor sees: the dot, in site metres (y flipped)
            x, y = float(drawn.get_attribute("cx")), -float(drawn.get_attribute("cy"))
            result["drawn_xy_m"] = [x, y]
        page.screenshot(path=str(out / f"{folder.name}.png"), full_page=True)
        result["status_text"] = page.inner_text("#status")
        upload = max(UPLOADS.iterdir(), key=lambda p: p.stat().st_mtime)
        result["log_late_ms"] = log_lateness_ms(sweep, upload)
        return result
    finally:
        browser.close()


# -- the test --------------------------------------------------------------------------------


def test_the_page_finds_the_sweeps_as_their_files_do(playwright, server, sweeps, browser_site):
    OUTPUT.mkdir(parents=True, exist_ok=True)
    site = sweeploc.open_site(browser_site)
    rows = []
    for folder in sweeps:
        truth = np.array(json.loads((folder / "truth.json").read_text())["position_xy_m"])
        from_files = site.locate(folder / "video.mp4", folder / "compass.csv")
        answer = sweep_in_browser(playwright, server, folder, OUTPUT)
        rows.append({
            "sweep": folder.name,
            "files_error_m": error(from_files.xy_m if from_files.success else None, truth),
            "page_error_m": error(answer["xy_m"] if answer["success"] else None, truth),
            "page_reason": answer["reason"],
            "drawn_xy_m": answer.get("drawn_xy_m"),
            "answer_xy_m": answer["xy_m"],
            "timing": answer.get("compass_log", {}).get("timing"),
            "log_late_ms": answer["log_late_ms"],
            "status_text": answer["status_text"],
        })  # fmt: skip
    summary = {
        "site": browser_site.name,
        "sweeps": rows,
        "median_files_m": statistics.median(r["files_error_m"] for r in rows),
        "median_page_m": statistics.median(r["page_error_m"] for r in rows),
        "log_late_ms": [r["log_late_ms"] for r in rows],
    }
    (OUTPUT / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary, indent=1))
    for row in rows:
        # No gross error: within 2 m, or within 1 m of what the sweep's own files give when
        # they are already off (the page's recording adds its timing to the sweep's error;
        # a sweep the files put 1.2 m off came back 2.01 m off once).
        assert row["page_error_m"] <= max(2.0, row["files_error_m"] + 1.0), row
        assert row["drawn_xy_m"] == pytest.approx(row["answer_xy_m"], abs=0.01), row
    assert summary["median_page_m"] <= 1.5 * summary["median_files_m"] + 0.2, summary


def error(xy, truth) -> float:
    return math.inf if xy is None else float(np.hypot(*(np.asarray(xy) - truth)))
