"""Load on `sweeploc serve` against the targets of issue 15, on loopback only.

Starts `sweeploc serve --site SITE` on 127.0.0.1 (a free port) as its own process, waits until
its workers are up, then, in one run:

    levels      for 1, 2, 4 and 8 concurrent clients, REQUESTS real sweeps each level
                (video.mp4 + compass.csv of a `make-dataset` folder, taken in turn): throughput,
                p50/p95 of the whole request, the server's own time from the end of the upload
                to the answer (its Server-Timing header), and failed requests
    memory      the workers' RSS (from /proc) before and after --rss-requests requests in a row

and prints each target with PASS/MISS:

    upload end -> answer, 1 client       median <= 1.0 s
    4 clients                            p95 <= 3 x the single client's p95, no failure
    --rss-requests requests in a row     every worker's RSS grows < 10 %

Every request goes to 127.0.0.1; the run is bounded by the request counts and --max-minutes.
Run: `python benchmarks/serve_load.py [--data DIR] [--site SITE] [--requests 16]
[--rss-requests 200] [--workers N]` after `sweeploc build-site site_packs/food_plaza`. With no
--data it makes 8 food-plaza sweeps (800x600, 6-8 s) in a temporary folder. Progress goes to
stderr, the figures to stdout.
"""

from __future__ import annotations

import argparse
import itertools
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx2 as httpx

REPO = Path(__file__).resolve().parent.parent
DEFAULT_SITE = REPO / "site_packs" / "food_plaza"
LEVELS = (1, 2, 4, 8)


def main() -> None:
    args = parse_args()
    deadline = time.monotonic() + 60 * args.max_minutes
    with tempfile.TemporaryDirectory() as scratch:
        data = args.data or make_sweeps(args.site, Path(scratch) / "sweeps")
        sweeps = load_sweeps(data)
        with running_server(args) as (url, server):
            results = {c: run_level(url, sweeps, c, args.requests, deadline) for c in LEVELS}
            before = worker_rss(server.pid)
            memory = run_level(url, sweeps, 1, args.rss_requests, deadline)
            after = worker_rss(server.pid)
    report(results, memory, before, after, args)


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--site", type=Path, default=DEFAULT_SITE)
    parser.add_argument("--data", type=Path, help="a make-dataset folder (default: make 8)")
    parser.add_argument("--requests", type=int, default=16, help="requests per level")
    parser.add_argument("--rss-requests", type=int, default=200)
    parser.add_argument("--workers", type=int, default=None, help="sweeploc serve --workers")
    parser.add_argument("--threads", type=int, default=None, help="sweeploc serve --threads")
    parser.add_argument("--max-minutes", type=float, default=30)
    return parser.parse_args()


# -- the sweeps and the server ---------------------------------------------------------------


def make_sweeps(site: Path, out: Path) -> Path:
    print(f"making 8 sweeps of {site.name} in {out}", file=sys.stderr)
    command = [sys.executable, "-m", "sweeploc_cli", "make-dataset", str(site)]
    command += ["--queries", "8", "--seed", "1", "--out", str(out)]
    subprocess.run(command, check=True)
    return out


def load_sweeps(data: Path) -> list[tuple[str, bytes, bytes]]:
    folders = sorted(p.parent for p in data.glob("*/video.mp4"))
    if not folders:
        sys.exit(f"{data} has no */video.mp4 (make it with sweeploc make-dataset)")
    return [
        (f.name, (f / "video.mp4").read_bytes(), (f / "compass.csv").read_bytes()) for f in folders
    ]


class running_server:
    """`sweeploc serve` in its own process on a free loopback port, until the block ends."""

    def __init__(self, args):
        self.args = args

    def __enter__(self):
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        command = [sys.executable, "-m", "sweeploc_cli", "serve", "--site", str(self.args.site)]
        command += ["--host", "127.0.0.1", "--port", str(port)]
        if self.args.workers:
            command += ["--workers", str(self.args.workers)]
        if self.args.threads:
            command += ["--threads", str(self.args.threads)]
        # Requests up to the level's count may wait in the queue: a 429 is not what is measured.
        command += ["--queue", str(max(LEVELS) * 2)]
        self.process = subprocess.Popen(command, stderr=subprocess.DEVNULL)
        url = f"http://127.0.0.1:{port}"
        started = time.monotonic()
        while time.monotonic() - started < 120:
            try:
                if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                    print(f"server up in {time.monotonic() - started:.1f} s", file=sys.stderr)
                    return url, self.process
            except httpx.TransportError:
                time.sleep(0.2)
            if self.process.poll() is not None:
                sys.exit("sweeploc serve exited before it answered /healthz")
        self.process.kill()
        sys.exit("sweeploc serve did not answer /healthz within 120 s")

    def __exit__(self, *exc):
        self.process.terminate()
        try:
            self.process.wait(20)
        except subprocess.TimeoutExpired:
            self.process.kill()


def worker_rss(server_pid: int) -> dict[int, float]:
    """MiB of resident memory of each worker process (the server's children but the
    multiprocessing resource tracker, which holds no site)."""
    rss = {}
    for pid in child_pids(server_pid):
        status = Path(f"/proc/{pid}/status").read_text()
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        if b"resource_tracker" in cmdline:
            continue
        kb = next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS"))
        rss[pid] = kb / 1024
    return rss


def child_pids(pid: int) -> list[int]:
    children = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        children += [int(p) for p in text]
    return children


# -- the load --------------------------------------------------------------------------------


def run_level(url: str, sweeps, clients: int, requests: int, deadline: float) -> dict:
    """`requests` locate requests from `clients` concurrent clients."""
    turn = itertools.cycle(sweeps)
    lock = threading.Lock()
    rows: list[dict] = []

    def one(client: httpx.Client) -> None:
        with lock:
            name, video, compass = next(turn)
        files = {"video": ("sweep.mp4", video, "video/mp4"), "compass": ("c.csv", compass)}
        started = time.perf_counter()
        try:
            response = client.post(f"{url}/v1/sites/{site_name(url)}/locate", files=files)
            status = response.status_code
            timing = response.headers.get("server-timing", "")
            server_s = float(timing.split("dur=")[1]) / 1000 if "dur=" in timing else None
        except httpx.HTTPError as exc:
            status, server_s = f"{type(exc).__name__}", None
        rows.append({"s": time.perf_counter() - started, "status": status, "server_s": server_s})

    def client_loop(count: int) -> None:
        with httpx.Client(timeout=120) as client:
            for _ in range(count):
                if time.monotonic() > deadline:
                    return
                one(client)

    shares = [requests // clients + (i < requests % clients) for i in range(clients)]
    started = time.perf_counter()
    with ThreadPoolExecutor(clients) as pool:
        list(pool.map(client_loop, shares))
    wall = time.perf_counter() - started
    done = [r for r in rows if r["status"] == 200]
    latencies = sorted(r["s"] for r in done)
    server = sorted(r["server_s"] for r in done if r["server_s"] is not None)
    print(f"{clients} client(s): {len(done)}/{len(rows)} ok in {wall:.1f} s", file=sys.stderr)
    return {
        "clients": clients,
        "requests": len(rows),
        "failed": len(rows) - len(done),
        "throughput": len(done) / wall if wall else 0.0,
        "p50": percentile(latencies, 50),
        "p95": percentile(latencies, 95),
        "server_p50": percentile(server, 50),
        "statuses": sorted({str(r["status"]) for r in rows}),
    }


_site_names: dict[str, str] = {}


def site_name(url: str) -> str:
    if url not in _site_names:
        _site_names[url] = httpx.get(f"{url}/v1/sites").json()["sites"][0]["name"]
    return _site_names[url]


def percentile(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    if len(values) == 1:
        return values[0]
    return statistics.quantiles(values, n=100, method="inclusive")[int(q) - 1]


# -- the report ------------------------------------------------------------------------------


def report(results: dict, memory: dict, before: dict, after: dict, args) -> None:
    print(f"sweeploc serve under load: {os.cpu_count()} cores, loopback, {args.site.name}")
    print("clients  requests  failed  req/s   p50 s   p95 s   upload end->answer p50 s")
    for r in results.values():
        print(
            f"{r['clients']:>7}  {r['requests']:>8}  {r['failed']:>6}  {r['throughput']:5.2f}  "
            f"{r['p50']:6.2f}  {r['p95']:6.2f}  {r['server_p50']:6.2f}"
        )
    growth = {pid: after.get(pid, float("nan")) / mib - 1 for pid, mib in before.items()}
    print(f"{memory['requests']} requests in a row ({memory['failed']} failed): worker RSS")
    for pid, mib in before.items():
        print(f"  worker {pid}: {mib:.0f} -> {after.get(pid, float('nan')):.0f} MiB "
              f"({100 * growth[pid]:+.1f} %)")  # fmt: skip
    single, four = results[1], results[4]
    checks = [
        ("upload end -> answer, 1 client, median <= 1.0 s", single["server_p50"] <= 1.0,
         f"{single['server_p50']:.2f} s"),
        ("4 clients: p95 <= 3 x single, no failure",
         four["p95"] <= 3 * single["p95"] and four["failed"] == 0,
         f"{four['p95']:.2f} s vs 3 x {single['p95']:.2f} s, {four['failed']} failed"),
        (f"{memory['requests']} requests: RSS growth < 10 % per worker",
         bool(growth) and all(g < 0.10 for g in growth.values()) and set(before) == set(after),
         ", ".join(f"{100 * g:+.1f} %" for g in growth.values())),
    ]  # fmt: skip
    for name, ok, figure in checks:
        print(f"{'PASS' if ok else 'MISS'}  {name}: {figure}")


if __name__ == "__main__":
    main()
