"""A data set of simulated queries spread over a site, like the paper's test locations."""

from __future__ import annotations

import logging
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import replace
from pathlib import Path

import numpy as np

from sweeploc_cli.core.executors import dask_pool, local_pool
from sweeploc_cli.core.files import ensure_writable_dir, write_json_atomic
from sweeploc_cli.errors import InputError
from sweeploc_cli.sim.clip import SimParams, check_room_to_turn, simulate_clip, sweep_clearance_m
from sweeploc_cli.sim.phone_exports import ExportOptions, simulate_recording

log = logging.getLogger(__name__)
DATASET_SCHEMA = "sweeploc.dataset"
MIN_VISIBLE_LANDMARKS = 2  # a tester stands where logos can be seen: at least two in range


def spread_positions(site, n: int, rng, clearance_m: float) -> np.ndarray:
    """n standing points spread evenly over the accessible area (farthest-point sampling)."""
    geometry = site.geometry
    pool = geometry.random_accessible_points(rng, max(40 * n, 400), margin_m=clearance_m)
    keep = [len(geometry.visible_landmarks(p)) >= MIN_VISIBLE_LANDMARKS for p in pool]
    pool = pool[np.asarray(keep, bool)]
    if len(pool) < n:
        log.warning(
            "%s: fewer than %d standing points see %d landmarks; using any accessible points",
            site.name,
            n,
            MIN_VISIBLE_LANDMARKS,
        )
        pool = geometry.random_accessible_points(rng, max(40 * n, 400), margin_m=clearance_m)
    chosen = [int(rng.integers(len(pool)))]
    nearest = np.linalg.norm(pool - pool[chosen[0]], axis=1)
    while len(chosen) < n:
        nxt = int(np.argmax(nearest))
        chosen.append(nxt)
        nearest = np.minimum(nearest, np.linalg.norm(pool - pool[nxt], axis=1))
    return pool[chosen]


def refuse_existing_dataset(out_dir: Path) -> None:
    """An InputError when out_dir already holds a data set: never replace one silently."""
    if (Path(out_dir) / "dataset.json").exists():
        raise InputError(
            f"{out_dir} already holds a data set (dataset.json); pass --force to replace it"
        )


def simulate_query(
    site_folder: Path, params: SimParams, out: Path, fmt: str, export, level: str | None = None
):
    """One query of the data set rendered into `out` (on level `level` of a site with
    several: `site_folder` is that level's); its dataset.json entry. A function of its
    arguments alone, so any worker process can run it."""
    from sweeploc_cli.models.site import load_site

    site = load_site(site_folder)
    name = out.name
    if fmt == "simple":
        truth = simulate_clip(site, params, out, force=True)  # the set's own
        files = {"video": "video.mp4", "compass": "compass.csv"}
    else:
        truth = simulate_recording(site, params, out, fmt, export, force=True)
        written = truth["recording"]["files"]
        files = {"recording": written[0] if fmt == "sensorlogger-zip" else "."}
    return {
        "id": name,
        "path": name,
        **files,
        "truth": "truth.json",
        **({} if level is None else {"level": level}),
        "position_xy_m": truth["position_xy_m"],
        "frame_count": truth["frame_count"],
        "landmarks_in_sequence": len(truth["landmark_sequence"]),
    }


def make_dataset(
    site,
    out_dir: Path,
    queries: int,
    seed: int,
    base: SimParams,
    progress=None,
    force: bool = False,
    fmt: str = "simple",
    export: ExportOptions | None = None,
    jobs: int = 1,
    scheduler: str | None = None,
    venue_name: str | None = None,
) -> dict:
    """Simulate `queries` clips into out_dir/qNNN/ and list them in out_dir/dataset.json;
    `site` is one site pack, or the (level id, site pack) pairs of a site with several levels
    (named `venue_name`), whose queries take the levels in turn;
    `fmt` other than "simple" writes each as that phone app's recording (phone_exports.py).
    jobs > 1 renders the clips in a local pool of processes, scheduler on a Dask cluster's
    workers (core/executors.py); every clip is the same whichever renders it.

    `progress(1)` is called after each query.

    dataset.json is written last, so an interrupted run never looks like a finished data set;
    a data set already in out_dir is an InputError unless `force`, and then its dataset.json
    is removed before the first clip is rendered, so an interrupted replacement never lists
    old and new clips together. A folder without dataset.json (an interrupted run) is
    simply written again.
    """
    base.validate()
    if seed < 0:
        raise InputError(f"--seed: must not be negative, got {seed}")
    levels = list(site) if isinstance(site, list | tuple) else [(None, site)]
    for _, level_site in levels:  # before the output folder exists
        check_room_to_turn(level_site, sweep_clearance_m(base))
    if not force:
        refuse_existing_dataset(out_dir)
    out_dir = ensure_writable_dir(Path(out_dir))
    (out_dir / "dataset.json").unlink(missing_ok=True)
    rng = np.random.default_rng(seed)
    # Query i is on level i mod L, so every prefix of the set has the levels in turn.
    spread = [
        spread_positions(s, len(range(j, queries, len(levels))), rng, sweep_clearance_m(base))
        for j, (_, s) in enumerate(levels)
    ]
    at = [
        (levels[i % len(levels)], spread[i % len(levels)][i // len(levels)]) for i in range(queries)
    ]
    jobs_to_do = [
        (
            Path(level_site.folder),
            replace(base, at=(float(xy[0]), float(xy[1])), seed=seed * 100003 + i),
            out_dir / f"q{i:03d}",
            fmt,
            export or ExportOptions(),
            level_id,
        )
        for i, ((level_id, level_site), xy) in enumerate(at)
    ]
    entries: list[dict | None] = [None] * len(jobs_to_do)
    if jobs <= 1 and scheduler is None:
        for i, job in enumerate(jobs_to_do):
            entries[i] = simulate_query(*job)
            if progress:
                progress(1)
    else:
        pool = (
            dask_pool(scheduler, 1, [*(Path(s.folder) for _, s in levels), out_dir])
            if scheduler is not None
            else local_pool(jobs, 1)
        )
        with pool as executor:
            pending = {executor.submit(simulate_query, *job): i for i, job in enumerate(jobs_to_do)}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    entries[pending.pop(future)] = future.result()
                    if progress:
                        progress(1)
    dataset = {
        "schema": DATASET_SCHEMA,
        "schema_version": 1,
        "name": out_dir.name,
        "site": venue_name or levels[0][1].name,
        **({"levels": [lv for lv, _ in levels]} if levels[0][0] is not None else {}),
        "seed": seed,
        "simulation": {k: v for k, v in vars(base).items() if k not in ("at", "seed")},
        "format": fmt,
        "queries": [entry for entry in entries if entry is not None],
    }
    if not force:
        refuse_existing_dataset(out_dir)  # another run finished one here meanwhile
    write_json_atomic(out_dir / "dataset.json", dataset)
    return dataset
