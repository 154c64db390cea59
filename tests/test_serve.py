"""`sweeploc serve`: the API answers a good sweep with locate's JSON and every bad upload with
its status and a JSON error (no trace, no path); the pool bounds the work; uploads vanish."""

import fractions
import json
import os
import shutil
import signal
import socket
import ssl
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET

import av
import httpx2
import pytest
from fastapi.testclient import TestClient
from helpers import TINY_SITE, read_frames, run_cli_subprocess

from sweeploc_cli.errors import InputError
from sweeploc_cli.models.site import load_site
from sweeploc_cli.serve.app import ServeConfig, create_app, scrub
from sweeploc_cli.serve.heading_log import write_compass_csv
from sweeploc_cli.serve.workers import WorkerPool

LOCATE = "/v1/sites/tiny/locate"


@pytest.fixture(scope="module")
def pool(sift_tiny_site):
    """One worker with the tiny site loaded, shared by every app of this module."""
    pool = WorkerPool({"tiny": sift_tiny_site}, workers=1, queue=1, threads=1)
    pool.start()
    yield pool
    pool.stop()


@pytest.fixture(scope="module")
def site_model(sift_tiny_site):
    return load_site(sift_tiny_site)


def client_for(pool, site_model, tmp_path, **options) -> TestClient:
    config = ServeConfig(sites={"tiny": site_model}, upload_dir=tmp_path, **options)
    return TestClient(create_app(config, pool), raise_server_exceptions=False)


@pytest.fixture
def client(pool, site_model, tmp_path):
    with client_for(pool, site_model, tmp_path) as c:
        yield c
    assert list(tmp_path.iterdir()) == [], "an upload folder was left behind"


def sweep_files(clip, video_name="sweep.mp4", compass=None):
    return {
        "video": (video_name, (clip / "video.mp4").read_bytes(), "video/mp4"),
        "compass": ("compass.csv", compass or (clip / "compass.csv").read_bytes(), "text/csv"),
    }


def heading_log(clip) -> bytes:
    """The tiny clip's compass log as the web page sends it."""
    rows = (clip / "compass.csv").read_text().split()[1:]
    samples = [[float(t), float(h)] for t, h in (row.split(",") for row in rows)]
    log = {"schema": "sweeploc.browser_headings", "schema_version": 1, "samples": samples}
    return json.dumps({**log, "source": "test", "timing": {"method": "test"}}).encode()


def assert_error(response, status: int, code: str, *words: str) -> dict:
    assert response.status_code == status, response.text
    error = response.json()["error"]
    assert error["status"] == status and error["code"] == code, error
    text = response.text
    assert "Traceback" not in text and "/tmp" not in text and "/work" not in text, text
    for word in words:
        assert word in error["message"], error
    return error


# -- what works --------------------------------------------------------------------------


def test_a_sweep_is_answered_with_the_json_of_locate(client, tiny_clip):
    response = client.post(LOCATE, files=sweep_files(tiny_clip))
    assert response.status_code == 200, response.text
    where = response.json()
    assert where["success"], where["reason"]
    assert abs(where["xy_m"][0] - 3.0) < 1.0 and abs(where["xy_m"][1] - 5.0) < 1.0
    assert {"landmarks", "uncertainty_m", "timings_s", "stages"} <= set(where)


def test_the_pages_heading_log_is_read_like_a_compass_csv(client, tiny_clip):
    from_csv = client.post(LOCATE, files=sweep_files(tiny_clip)).json()
    files = sweep_files(tiny_clip)
    files["compass"] = ("headings.json", heading_log(tiny_clip), "application/json")
    from_page = client.post(LOCATE, files=files)
    assert from_page.status_code == 200, from_page.text
    assert from_page.json()["xy_m"] == pytest.approx(from_csv["xy_m"], abs=1e-3)
    assert from_page.json()["compass_log"]["source"] == "test"


def test_sites_plan_and_health(client, site_model):
    sites = client.get("/v1/sites").json()["sites"]
    assert sites == [
        {
            "name": "tiny",
            "title": site_model.name,
            "landmarks": len(site_model.landmarks),
            "floor_area_m2": round(site_model.boundary.area, 1),
            "built": True,
        }
    ]
    detail = client.get("/v1/sites/tiny").json()
    assert [lm["id"] for lm in detail["landmarks"]] == [lm.id for lm in site_model.landmarks]
    svg = client.get("/v1/sites/tiny/plan.svg")
    assert svg.headers["content-type"].startswith("image/svg+xml")
    root = ET.fromstring(svg.text)
    marks = root.findall(".//{http://www.w3.org/2000/svg}g[@class='landmark']")
    assert len(marks) == len(site_model.landmarks)
    assert client.get("/healthz").json()["status"] == "ok"
    paths = client.get("/openapi.json").json()["paths"]
    assert {"/v1/sites", "/v1/sites/{site}/locate", "/healthz"} <= set(paths)
    page = client.get("/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert "default-src 'self'" in page.headers["content-security-policy"]


def test_cors_is_off_unless_an_origin_is_named(pool, site_model, tmp_path, client):
    asked = {"Origin": "https://elsewhere.example"}
    assert "access-control-allow-origin" not in client.get("/v1/sites", headers=asked).headers
    with client_for(pool, site_model, tmp_path, cors=["https://elsewhere.example"]) as open_one:
        allowed = open_one.get("/v1/sites", headers=asked).headers
        assert allowed["access-control-allow-origin"] == "https://elsewhere.example"


# -- what is refused -----------------------------------------------------------------------


def test_each_bad_upload_has_its_status_and_json_error(client, tiny_clip):
    compass = ("compass.csv", (tiny_clip / "compass.csv").read_bytes(), "text/csv")
    video = ("sweep.mp4", (tiny_clip / "video.mp4").read_bytes(), "video/mp4")
    assert_error(client.post(LOCATE), 415, "not_multipart")
    assert_error(client.post(LOCATE, files={"compass": compass}), 400, "no_video")
    empty = {"video": ("sweep.mp4", b"", "video/mp4"), "compass": compass}
    assert_error(client.post(LOCATE, files=empty), 400, "no_video")
    noise = {"video": ("sweep.mp4", bytes(range(256)) * 64, "video/mp4"), "compass": compass}
    assert_error(client.post(LOCATE, files=noise), 422, "bad_input", "sweep.mp4", "cannot be read")
    text = {"video": ("sweep.mp4", b"just some text\n" * 100, "video/mp4"), "compass": compass}
    assert_error(client.post(LOCATE, files=text), 422, "bad_input", "sweep.mp4")
    assert_error(client.post(LOCATE, files={"video": video}), 400, "no_compass")
    first_second = b"\n".join((tiny_clip / "compass.csv").read_bytes().split(b"\n")[:12])
    short = sweep_files(tiny_clip, compass=first_second)
    assert_error(client.post(LOCATE, files=short), 422, "bad_input", "compass.csv", "cover")
    garbage = {"video": video, "compass": ("headings.json", b'{"schema": "x"}', "text/plain")}
    assert_error(client.post(LOCATE, files=garbage), 422, "bad_input", "headings.json")
    odd = sweep_files(tiny_clip)
    assert_error(client.post(LOCATE, files=odd, data={"prior": "1,2"}), 422, "bad_field")
    assert_error(client.post(LOCATE, files=odd, data={"wat": "1"}), 400, "bad_multipart")


def test_unknown_sites_and_paths_in_the_site_name_are_404(client, tiny_clip):
    for url in (
        "/v1/sites/nowhere/locate",
        "/v1/sites/..%2F..%2Fetc/locate",
        "/v1/sites/../tiny/locate",
        "/v1/sites/%2e%2e/locate",
    ):
        response = client.post(url, files=sweep_files(tiny_clip))
        assert_error(response, 404, response.json()["error"]["code"])
    assert_error(client.get("/v1/sites/nowhere/plan.svg"), 404, "unknown_site")


def test_size_and_duration_caps(pool, site_model, tmp_path, tiny_clip):
    with client_for(pool, site_model, tmp_path, max_upload_bytes=10_000) as small:
        big = small.post(LOCATE, files=sweep_files(tiny_clip))
        assert_error(big, 413, "too_large", "0.01 MB")
    with client_for(pool, site_model, tmp_path, max_clip_s=2.0) as short:
        assert_error(short.post(LOCATE, files=sweep_files(tiny_clip)), 422, "clip_too_long")
    assert list(tmp_path.iterdir()) == []


@pytest.fixture
def live_server(pool, site_model, tmp_path):
    """The app on a real socket (uvicorn on 127.0.0.1, a free port), upload timeout 1 s."""
    import uvicorn

    config = ServeConfig(sites={"tiny": site_model}, upload_dir=tmp_path, upload_timeout_s=1.0)
    server = uvicorn.Server(
        uvicorn.Config(create_app(config, pool), host="127.0.0.1", port=0, log_level="warning")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    yield port
    server.should_exit = True
    thread.join(10)
    assert list(tmp_path.iterdir()) == [], "an upload folder was left behind"


def test_a_slow_upload_is_cut_off(live_server):
    """A client that trickles its body is answered 408 once the upload timeout passes."""
    head = (
        f"POST {LOCATE} HTTP/1.1\r\nHost: 127.0.0.1\r\n"
        "Content-Type: multipart/form-data; boundary=x\r\nContent-Length: 100000\r\n\r\n"
        "--x\r\nContent-Disposition: form-data; name=video; filename=a.mp4\r\n\r\n"
    )
    started = time.perf_counter()
    answer = b""
    with socket.create_connection(("127.0.0.1", live_server), timeout=10) as sock:
        sock.sendall(head.encode())
        sock.settimeout(0.1)
        while b"}}" not in answer and time.perf_counter() - started < 8:  # the JSON's end
            try:
                sock.sendall(b"0" * 10)  # 100 bytes a second
                answer += sock.recv(65536)
            except TimeoutError:
                pass
    elapsed = time.perf_counter() - started
    status, _, rest = answer.partition(b"\r\n")
    assert status.startswith(b"HTTP/1.1 408"), answer[:200]
    assert b"upload_timeout" in rest and 0.9 < elapsed < 4, elapsed


def test_a_full_queue_is_429_with_retry_after(client, pool, tiny_clip):
    taken = 0
    try:
        while pool.admitted < pool.capacity:
            pool.admit()
            taken += 1
        busy = client.post(LOCATE, files=sweep_files(tiny_clip))
        assert_error(busy, 429, "busy")
        assert int(busy.headers["retry-after"]) >= 1
    finally:
        for _ in range(taken):
            pool.release()
    assert client.post(LOCATE, files=sweep_files(tiny_clip)).status_code == 200


def test_the_health_check_answers_while_a_query_runs(client, tiny_clip):
    answers = []
    query = threading.Thread(
        target=lambda: answers.append(client.post(LOCATE, files=sweep_files(tiny_clip)))
    )
    query.start()
    seen_running = False
    while query.is_alive():
        started = time.perf_counter()
        health = client.get("/healthz").json()
        assert time.perf_counter() - started < 0.5
        seen_running |= health["running"] == 1
        time.sleep(0.02)
    query.join()
    assert answers[0].status_code == 200 and seen_running


def test_messages_lose_their_paths():
    names = {"/tmp/sweeploc-upload-x/video.mp4": "sweep.mp4", "/tmp/sweeploc-upload-x": "upload"}
    message = "video /tmp/sweeploc-upload-x/video.mp4 cannot be read; see /srv/sites/a/build"
    assert scrub(message, names) == "video sweep.mp4 cannot be read; see build"


# -- the page's heading log ----------------------------------------------------------------


def test_a_heading_log_becomes_a_compass_csv(tmp_path):
    log = {
        "schema": "sweeploc.browser_headings",
        "schema_version": 1,
        "source": "deviceorientationabsolute",
        "samples": [[0.5, 370.0], [-0.2, 10.0], [0.5, 11.0], [1.0, -5.0]],
        "timing": {"method": "capture time", "nested": {"no": 1}, "period_ms": 33.3},
    }
    notes = write_compass_csv(json.dumps(log).encode(), tmp_path / "c.csv")
    rows = (tmp_path / "c.csv").read_text().split()
    assert rows == ["t_s,heading_deg", "-0.200000,10.0000", "0.500000,10.0000", "1.000000,355.0000"]
    assert notes == {
        "source": "deviceorientationabsolute",
        "samples": 3,
        "timing": {"method": "capture time", "period_ms": 33.3},
    }


HEAD = b'"schema": "sweeploc.browser_headings", "schema_version": 1'


@pytest.mark.parametrize(
    ("log", "words"),
    [
        (b"not json", "not valid JSON"),
        (b'{"schema": "other"}', "sweeploc.browser_headings"),
        (b'{"schema": "sweeploc.browser_headings", "schema_version": 2}', "schema_version 2"),
        (b"{" + HEAD + b', "samples": []}', "no samples"),
        (b"{" + HEAD + b', "samples": [[1]]}', "[t_s, heading_deg]"),
        (b"{" + HEAD + b', "samples": [[1, 1e999]]}', "finite"),
        (b"{" + HEAD + b', "samples": [[true, 1]]}', "finite"),
        (b"{" + HEAD + b', "samples": [[9999, 1]]}', "an hour"),
    ],
)
def test_a_bad_heading_log_is_one_clear_line(tmp_path, log, words):
    with pytest.raises(InputError, match="heading log up.json") as refused:
        write_compass_csv(log, tmp_path / "c.csv", "up.json")
    assert words in str(refused.value) and "\n" not in str(refused.value)
    assert not (tmp_path / "c.csv").exists()


# -- the command ---------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_serve_over_https_with_the_documented_certificate(sift_tiny_site, tmp_path):
    """docs/serve.md's openssl recipe, for 127.0.0.1, and `serve --certfile --keyfile`."""

    def openssl(*args):
        subprocess.run(["openssl", *args], cwd=tmp_path, check=True, capture_output=True)

    openssl(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-days",
        "825",
        "-subj",
        "/CN=SweepLoc local CA",
        "-keyout",
        "ca.key",
        "-out",
        "ca.crt",
    )
    openssl(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-subj",
        "/CN=127.0.0.1",
        "-keyout",
        "server.key",
        "-out",
        "server.csr",
    )
    (tmp_path / "san.txt").write_text("subjectAltName=IP:127.0.0.1\nextendedKeyUsage=serverAuth\n")
    openssl("x509", "-req", "-in", "server.csr", "-CA", "ca.crt", "-CAkey", "ca.key",
            "-CAcreateserial", "-days", "825", "-extfile", "san.txt",
            "-out", "server.crt")  # fmt: skip
    port = free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "sweeploc_cli", "serve", "--site", str(sift_tiny_site),
         "--port", str(port), "--workers", "1", "--certfile", str(tmp_path / "server.crt"),
         "--keyfile", str(tmp_path / "server.key")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    trusted = ssl.create_default_context(cafile=str(tmp_path / "ca.crt"))
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                health = httpx2.get(f"https://127.0.0.1:{port}/healthz", verify=trusted)
                break
            except httpx2.TransportError:
                assert server.poll() is None and time.monotonic() < deadline
                time.sleep(0.2)
        assert health.json()["status"] == "ok"
        with pytest.raises(httpx2.TransportError):  # plain HTTP is not answered
            httpx2.get(f"http://127.0.0.1:{port}/healthz")
    finally:
        server.terminate()
        try:
            out, err = server.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()
            out, err = server.communicate()
            raise AssertionError(err.decode()[-3000:]) from None
    assert out == b"", "stdout is for results; the server's log goes to stderr"
    assert b"GET /healthz" in err


def test_serve_refuses_what_it_cannot_serve(tmp_path):
    unbuilt = tmp_path / "tiny"
    shutil.copytree(TINY_SITE, unbuilt, ignore=shutil.ignore_patterns("build"))
    for args, words in [
        (["--site", str(unbuilt)], "no site can be served"),
        (["--site", str(unbuilt), "--certfile", "x.pem"], "--certfile and --keyfile go together"),
        (["--site", str(tmp_path / "nowhere")], "nowhere"),
    ]:
        result = run_cli_subprocess("serve", *args, "--port", str(free_port()))
        assert result.returncode == 2, result.stderr
        assert words in result.stderr and "Traceback" not in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1, result.stderr


def browser_like(clip, path, codec: str, live: bool):
    """The clip re-encoded as a browser records it: frames dropped here and there (so the
    frame rate varies) and each kept frame at its own time in ms; `live`: WebM without a
    duration, as MediaRecorder writes it."""
    images = read_frames(clip / "video.mp4")
    with av.open(str(path), "w", options={"live": "1"} if live else {}) as out:
        stream = out.add_stream(codec, rate=30)
        stream.width, stream.height, stream.pix_fmt = (
            images[0].shape[1],
            images[0].shape[0],
            "yuv420p",
        )
        stream.codec_context.time_base = fractions.Fraction(1, 1000)
        for index, image in enumerate(images):
            if index % 7 == 3:  # a dropped frame leaves a 67 ms gap
                continue
            frame = av.VideoFrame.from_ndarray(image, format="bgr24")
            frame.pts, frame.time_base = round(index * 1000 / 30), fractions.Fraction(1, 1000)
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


@pytest.mark.parametrize(("name", "codec", "live"), [("sweep.webm", "libvpx", True),
                                                     ("sweep.mp4", "libx264", False)])  # fmt: skip
def test_browser_recordings_are_read_with_their_own_frame_times(
    client, tiny_clip, tmp_path_factory, name, codec, live
):
    """Chrome's WebM (VP8, no duration, irregular frame times) and Safari's MP4 (H.264)."""
    video = browser_like(tiny_clip, tmp_path_factory.mktemp("recorded") / name, codec, live)
    files = sweep_files(tiny_clip)
    files["video"] = (name, video.read_bytes(), "video/webm" if live else "video/mp4")
    answer = client.post(LOCATE, files=files)
    assert answer.status_code == 200, answer.text
    assert answer.json()["success"], answer.json()["reason"]
    assert abs(answer.json()["xy_m"][0] - 3.0) < 1.0 and abs(answer.json()["xy_m"][1] - 5.0) < 1.0


def test_a_worker_that_dies_is_replaced(sift_tiny_site, site_model, tmp_path, tiny_clip):
    """A worker killed outright (as the kernel's OOM killer does) costs its query a 503;
    the pool is replaced while the server keeps answering, and the next queries work."""
    own = WorkerPool({"tiny": sift_tiny_site}, workers=1, queue=1, threads=1)
    own.start()
    try:
        with client_for(own, site_model, tmp_path) as c:
            for pid in list(own.pids):
                os.kill(pid, signal.SIGKILL)
            lost = c.post(LOCATE, files=sweep_files(tiny_clip))
            assert_error(lost, 503, "restarting")
            deadline = time.monotonic() + 60
            while True:
                assert c.get("/healthz").status_code == 200
                answer = c.post(LOCATE, files=sweep_files(tiny_clip))
                if answer.status_code == 200 or time.monotonic() > deadline:
                    break
                assert_error(answer, 503, "restarting")
                time.sleep(0.5)
            assert answer.status_code == 200 and answer.json()["success"]
            assert own.admitted == 0
    finally:
        own.stop()


# -- a site with several levels ------------------------------------------------------------


@pytest.fixture(scope="module")
def two_level_site(sift_tiny_site, tmp_path_factory):
    """The built tiny site as both levels of one site (its build copied: each level has one)."""
    folder = tmp_path_factory.mktemp("served-levels") / "tower"
    for level in ("1", "2"):
        shutil.copytree(sift_tiny_site, folder / "levels" / level)
    levels = [
        {"id": "1", "name": "Ground", "ordinal": 0, "path": "levels/1"},
        {"id": "2", "name": "Roof", "ordinal": 1, "path": "levels/2"},
    ]
    manifest = {"schema": "sweeploc.site", "schema_version": 2, "name": "tower", "levels": levels}
    (folder / "site.json").write_text(json.dumps(manifest))
    return folder


def test_a_site_with_levels_lists_them_draws_each_and_answers_with_the_level(
    two_level_site, tmp_path, tiny_clip
):
    from sweeploc_cli.cli.serve import _load_sites

    config = ServeConfig(sites=_load_sites([two_level_site]), upload_dir=tmp_path)
    pool = WorkerPool({"tower": two_level_site}, workers=1, queue=1, threads=1)
    pool.start()
    try:
        with TestClient(create_app(config, pool), raise_server_exceptions=False) as client:
            entry = client.get("/v1/sites").json()["sites"][0]
            assert entry["built"] and [lv["id"] for lv in entry["levels"]] == ["1", "2"]
            assert entry["levels"][1]["name"] == "Roof"
            detail = client.get("/v1/sites/tower", params={"level": "2"}).json()
            assert detail["level"] == "2" and detail["plan"]["svg"].endswith("plan.svg?level=2")
            assert client.get("/v1/sites/tower").json()["level"] == "1"  # the lowest
            svg = client.get(detail["plan"]["svg"])
            assert svg.status_code == 200 and svg.text.startswith("<svg")
            assert_error(client.get("/v1/sites/tower/plan.svg?level=9"), 404, "unknown_level")
            url = "/v1/sites/tower/locate"
            chosen = client.post(url, files=sweep_files(tiny_clip)).json()
            assert chosen["success"] and chosen["level"]["chosen_by"] == "score"
            assert set(chosen["level"]["scores"]) == {"1", "2"}
            given = client.post(url, files=sweep_files(tiny_clip), data={"level": "2"}).json()
            assert given["level"] == {**given["level"], "id": "2", "chosen_by": "given"}
            wrong = client.post(url, files=sweep_files(tiny_clip), data={"level": "9"})
            assert_error(wrong, 404, "unknown_level", "its levels are 1, 2")
    finally:
        pool.stop()
