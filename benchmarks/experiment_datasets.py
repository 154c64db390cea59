"""Derived evaluation data sets for the paper's parameter sweeps (paper 7.1).

Each transform reads one query folder of a data set (video.mp4, compass.csv, truth.json, as
`sweeploc make-dataset` writes them: docs/datasets.md, docs/truth.md) and writes the changed
files of a new query folder; `derive_dataset` applies one to the first N queries of a data set
and symlinks the files it leaves alone, so a derived set costs only what it changes:

- `add_compass_noise`: zero-mean Gaussian noise on every compass reading (Fig. 21: "adding
  noise with different standard deviation values to the measured values");
- `trim_clip`: a seeded random window of the video and its compass readings (Fig. 18:
  "randomly selecting continuous part of the videos and the corresponding compass readings");
- `resize_clip`: every frame up- or downsampled, with the truth's boxes and camera (Fig. 12
  and 19: "we upsample and downsample each frame");
- `rerender_clip`: the same query simulated again with other simulation parameters (Fig. 15:
  the same positions and seeds without pedestrians).

A derived set is reused while its recipe (source, transform, parameters) is unchanged; asking
for more queries adds only the missing ones. Query folders are written under a `.partial-`
name and renamed into place, and dataset.json is written last.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import fields, replace
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

from sweeploc_cli.core.files import write_json_atomic
from sweeploc_cli.errors import InputError

DATASET_SCHEMA = "sweeploc.dataset"
QUERY_FILES = ("video", "compass", "truth")
DEFAULT_NAMES = {"video": "video.mp4", "compass": "compass.csv", "truth": "truth.json"}


# -- reading ---------------------------------------------------------------------------------


def read_dataset(root: Path) -> dict:
    """dataset.json of a finished data set; InputError saying what to do when there is none."""
    index = Path(root) / "dataset.json"
    if not index.is_file():
        state = "is incomplete (still being rendered?)" if Path(root).is_dir() else "is missing"
        raise InputError(f"data set {root} {state}: no dataset.json")
    raw = json.loads(index.read_text())
    if raw.get("schema") != DATASET_SCHEMA:
        raise InputError(f"{index} is not a SweepLoc data set")
    return raw


def query_paths(root: Path, entry: dict) -> dict[str, Path]:
    folder = Path(root) / str(entry.get("path") or entry["id"])
    return {k: folder / str(entry.get(k) or DEFAULT_NAMES[k]) for k in QUERY_FILES}


def read_compass_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, heading_deg) of a simple `t_s,heading_deg` log (what the simulator writes)."""
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    if not rows or [c.strip() for c in rows[0]] != ["t_s", "heading_deg"]:
        raise InputError(f"{path}: expected the simple t_s,heading_deg compass format")
    values = np.array([[float(a), float(b)] for a, b in rows[1:]], float).reshape(-1, 2)
    return values[:, 0], values[:, 1]


def write_compass_csv(path: Path, t_s: np.ndarray, heading_deg: np.ndarray) -> None:
    """The simulator's format: 4 decimals of seconds, 3 of degrees in [0, 360)."""
    heading = np.mod(np.asarray(heading_deg, float), 360.0)
    lines = ["t_s,heading_deg"]
    lines += [
        f"{t:.4f},{h if h < 359.9995 else 0.0:.3f}" for t, h in zip(t_s, heading, strict=True)
    ]
    Path(path).write_text("\n".join(lines) + "\n")


# -- transforms of one query -----------------------------------------------------------------


def add_compass_noise(
    source: dict[str, Path],
    out: Path,
    std_deg: float,
    correlation_s: float,
    rng: np.random.Generator,
) -> dict:
    """compass.csv with zero-mean Gaussian noise of std `std_deg` added to each reading,
    wrapped to [0, 360).

    correlation_s 0: independent per reading (white). Above 0: an Ornstein-Uhlenbeck process
    with that time constant (every reading still N(0, std^2)), so that the pipeline's
    +-0.2 s compass smoothing cannot average it away and each key frame gets its own error,
    like the per-landmark errors of the paper's model.
    """
    t_s, heading = read_compass_csv(source["compass"])
    noise = rng.normal(0.0, std_deg, len(heading)) if std_deg > 0 else np.zeros(len(heading))
    if std_deg > 0 and correlation_s > 0:  # exact OU steps for irregular intervals
        keep = np.exp(-np.diff(t_s) / correlation_s)
        for k in range(1, len(noise)):
            noise[k] = keep[k - 1] * noise[k - 1] + math.sqrt(1 - keep[k - 1] ** 2) * noise[k]
    write_compass_csv(out / DEFAULT_NAMES["compass"], t_s, heading + noise)
    return {}


def trim_clip(
    source: dict[str, Path], out: Path, length_s: float, rng: np.random.Generator
) -> dict:
    """A random window of round(length_s * fps) frames: video re-encoded (mp4v, same fps and
    size), compass readings inside the window shifted to start at 0, truth reindexed.

    A clip shorter than the window is kept whole.
    """
    truth = json.loads(source["truth"].read_text())
    fps, count = float(truth["fps"]), int(truth["frame_count"])
    length = max(1, min(count, int(round(length_s * fps))))
    start = int(rng.integers(0, count - length + 1))
    _copy_frames(source["video"], out / DEFAULT_NAMES["video"], start, length, fps, None)
    t0, t1 = start / fps, (start + length) / fps  # the log reaches one frame past the last
    t_s, heading = read_compass_csv(source["compass"])
    keep = (t_s >= t0 - 1e-6) & (t_s <= t1 + 1e-6)
    write_compass_csv(out / DEFAULT_NAMES["compass"], t_s[keep] - t0, heading[keep])
    truth["frames"] = [
        {**f, "index": f["index"] - start, "t_s": round((f["index"] - start) / fps, 5)}
        for f in truth["frames"]
        if start <= f["index"] < start + length
    ]
    truth["landmark_sequence"] = [
        {**e, "frame": e["frame"] - start, "t_s": round((e["frame"] - start) / fps, 4)}
        for e in truth["landmark_sequence"]
        if start <= e["frame"] < start + length
    ]
    truth["frame_count"] = length
    truth["duration_s"] = round(length / fps, 4)
    truth["compass"] = {**truth.get("compass", {}), "samples": int(keep.sum())}
    _note(truth, {"trim": {"length_s": length_s, "start_frame": start, "frames": length}})
    write_json_atomic(out / DEFAULT_NAMES["truth"], truth)
    return {"frame_count": length, "landmarks_in_sequence": len(truth["landmark_sequence"])}


def resize_clip(source: dict[str, Path], out: Path, size: tuple[int, int]) -> dict:
    """Every frame resized to `size` (INTER_AREA down, INTER_LINEAR up); the truth's boxes,
    camera size, focal length and principal point scaled with it."""
    truth = json.loads(source["truth"].read_text())
    width, height = truth["camera"]["size_px"]
    sx, sy = size[0] / width, size[1] / height
    fps = float(truth["fps"])
    _copy_frames(source["video"], out / DEFAULT_NAMES["video"], 0, None, fps, tuple(size))

    def scaled(box):  # pixel centres at integer coordinates: u' = (u + 0.5) s - 0.5
        x, y, w, h = box
        return [
            round((x + 0.5) * sx - 0.5, 2),
            round((y + 0.5) * sy - 0.5, 2),
            round(w * sx, 2),
            round(h * sy, 2),
        ]

    for frame in truth["frames"]:
        for board in frame.get("landmarks", ()):
            board["box_xywh"] = scaled(board["box_xywh"])
    camera = truth["camera"]
    camera["size_px"] = [int(size[0]), int(size[1])]
    camera["focal_px"] = round(camera["focal_px"] * sx, 4)
    camera["principal_point_px"] = [(size[0] - 1) / 2, (size[1] - 1) / 2]
    _note(truth, {"resize": {"from_px": [width, height], "to_px": list(size)}})
    write_json_atomic(out / DEFAULT_NAMES["truth"], truth)
    return {}


def rerender_clip(source: dict[str, Path], out: Path, site_folder: str, overrides: dict) -> dict:
    """The query simulated again at its own position and seed with `overrides` changed (the
    simulator draws each part of a clip from its own seed, so e.g. pedestrians=0 keeps the
    sweep, the compass errors and the lighting)."""
    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.sim.clip import SimParams, simulate_clip

    truth = json.loads(source["truth"].read_text())
    names = {f.name for f in fields(SimParams)}
    params = {k: v for k, v in truth["params"].items() if k in names}
    for key in ("at", "size"):
        if params.get(key) is not None:
            params[key] = tuple(params[key])
    params = replace(SimParams(**params), **overrides)
    rendered = simulate_clip(load_site(Path(site_folder)), params, out)
    return {"landmarks_in_sequence": len(rendered["landmark_sequence"])}


def _copy_frames(src: Path, dst: Path, start: int, count: int | None, fps: float, size) -> int:
    """Frames [start, start + count) of src (all when count is None), resized to `size`
    if given, encoded into dst as the simulator encodes (mp4v)."""
    from sweeploc_cli.sim.video_writer import VideoSink

    capture = cv2.VideoCapture(str(src))
    if not capture.isOpened():
        raise InputError(f"cannot read video {src}")
    written, index, sink = 0, 0, None
    try:
        while count is None or written < count:
            ok, frame = capture.read()
            if not ok:
                break
            if index >= start:
                if size is not None and (frame.shape[1], frame.shape[0]) != tuple(size):
                    shrink = size[0] < frame.shape[1]
                    method = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
                    frame = cv2.resize(frame, tuple(size), interpolation=method)
                if sink is None:
                    sink = VideoSink(dst, fps, (frame.shape[1], frame.shape[0]))
                sink.write(frame)
                written += 1
            index += 1
    finally:
        capture.release()
        if sink is not None:
            sink.close()
    if written == 0 or (count is not None and written < count):
        raise InputError(f"video {src} has fewer frames than its truth.json says")
    return written


def _note(truth: dict, step: dict) -> None:
    """Record a transform in truth.json's `derived` list (the order they were applied)."""
    truth["derived"] = [*truth.get("derived", []), step]


# -- whole data sets ------------------------------------------------------------------------


def derive_dataset(
    source: Path,
    out: Path,
    recipe: dict,
    transform: Callable[..., dict],
    limit: int | None = None,
    jobs: int = 1,
) -> Path:
    """out/ with the first `limit` queries of `source` passed through `transform`.

    transform(source_paths, out_folder, *args) writes the files it changes into out_folder
    and returns updates for the query's dataset.json entry; `recipe` = {"transform": name,
    "args": [...], ...} names it and its arguments (JSON values), and per-query randomness
    comes from a generator seeded with (recipe["seed"], query number) when a seed is given.
    """
    source, out = Path(source), Path(out)
    base = read_dataset(source)
    entries = base["queries"][:limit] if limit else base["queries"]
    stamp = {"source": str(source.resolve()), **recipe}
    done = _existing_entries(out, stamp)
    todo = [(n, e) for n, e in enumerate(entries) if e["id"] not in done]
    out.mkdir(parents=True, exist_ok=True)
    tasks = [(source, out, n, entry, recipe, transform) for n, entry in todo]
    for entry in _map(_derive_query, tasks, jobs):
        done[entry["id"]] = entry
    kept = sorted(done.values(), key=lambda e: e["id"])  # the source's order: q000, q001, ...
    dataset = {
        **{k: v for k, v in base.items() if k not in ("queries", "derived_from")},
        "name": out.name,
        "derived_from": stamp,
        "queries": kept,
    }
    write_json_atomic(out / "dataset.json", dataset)
    return out


def _existing_entries(out: Path, stamp: dict) -> dict[str, dict]:
    """The finished queries of an earlier derivation with the same recipe; else wipe out/."""
    index = out / "dataset.json"
    if index.is_file():
        raw = json.loads(index.read_text())
        if raw.get("derived_from") == stamp:
            return {e["id"]: e for e in raw["queries"] if (out / e["path"]).is_dir()}
    if out.exists():
        shutil.rmtree(out)
    return {}


def _derive_query(source: Path, out: Path, n: int, entry: dict, recipe: dict, transform) -> dict:
    paths = query_paths(source, entry)
    staging = Path(tempfile.mkdtemp(prefix=f".partial-{entry['id']}-", dir=out))
    os.chmod(staging, 0o755)  # mkdtemp makes it private; the data set is for everyone
    try:
        args = list(recipe.get("args", []))
        if "seed" in recipe:
            args.append(np.random.default_rng([int(recipe["seed"]), n]))
        updates = transform(paths, staging, *args)
        for kind in QUERY_FILES:  # what the transform left alone is the source's file
            target = staging / DEFAULT_NAMES[kind]
            if not target.exists():
                os.symlink(paths[kind].resolve(), target)
        final = out / entry["id"]
        if final.exists():
            shutil.rmtree(final)
        os.replace(staging, final)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return {**entry, "path": entry["id"], **DEFAULT_NAMES, **updates}


def _map(function, tasks: list[tuple], jobs: int) -> list:
    if jobs <= 1 or len(tasks) <= 1:
        return [function(*task) for task in tasks]
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        return list(pool.map(_star, [(function, task) for task in tasks]))


def _star(item):
    function, task = item
    return function(*task)


# -- the recipes the experiments use ---------------------------------------------------------


def compass_noise_dataset(
    source, out, std_deg: float, seed: int, limit=None, jobs=1, correlation_s: float = 0.0
) -> Path:
    args = [float(std_deg), float(correlation_s)]
    recipe = {"transform": "compass_noise", "args": args, "seed": int(seed)}
    return derive_dataset(source, out, recipe, add_compass_noise, limit, jobs)


def trimmed_dataset(source, out, length_s: float, seed: int, limit=None, jobs=1) -> Path:
    recipe = {"transform": "trim", "args": [float(length_s)], "seed": int(seed)}
    return derive_dataset(source, out, recipe, trim_clip, limit, jobs)


def resized_dataset(source, out, size: tuple[int, int], limit=None, jobs=1) -> Path:
    recipe = {"transform": "resize", "args": [[int(size[0]), int(size[1])]]}
    return derive_dataset(source, out, recipe, resize_clip, limit, jobs)


def rerendered_dataset(source, out, site_folder: Path, overrides: dict, limit=None, jobs=1):
    recipe = {"transform": "rerender", "args": [str(Path(site_folder).resolve()), overrides]}
    return derive_dataset(source, out, recipe, rerender_clip, limit, jobs)


def rendered_dataset(site_folder: Path, out: Path, queries: int, seed: int) -> Path:
    """A `sweeploc make-dataset` data set, rendered (in a subprocess) unless it exists."""
    out = Path(out)
    if (out / "dataset.json").is_file():
        return out
    if out.is_dir() and any(out.iterdir()):
        raise InputError(f"data set {out} is incomplete (still being rendered?): no dataset.json")
    command = [sys.executable, "-m", "sweeploc_cli", "make-dataset", str(site_folder)]
    command += ["--queries", str(queries), "--seed", str(seed), "--out", str(out)]
    subprocess.run(command, check=True)
    return out


def name_part(value: float) -> str:
    """A number as a folder-name part: 2.0 -> '2', 0.25 -> '0.25'."""
    return f"{float(value):g}"
