"""track=kcf (detect on compass start frames, track with KCF) against track=iou (every frame).

For each simulated food-plaza query, runs two pipelines on the oracle detector:
  iou: detect=oracle on every frame + track=iou (the frame-wise reference)
  kcf: detect=oracle schedule=compass (start frames only) + track=kcf
  kcf_every (with --kcf-every): detect=oracle on every frame + track=kcf
and prints per clip and in total: the track stage's time, KCF updates, frames detected on,
tracked-box agreement with the ground truth (IoU of each ROI with the true box of its
sequence's landmark), purity (share of ROIs on their sequence's landmark), sequences per true
landmark crossing and crossings missed, and downstream (identify=tenengrad, filter=hmm,
locate=robust) the LCS identification accuracy and the location error.

Run: `python benchmarks/track_kcf.py [--queries 30-49] [--confusion 0 0.15] [--jobs 1]
[--set scale=0.25 ...]`. Queries q030-q049 are the development set; q000-q029 are held out.
Stage times are wall clock; with --jobs > 1 they include contention.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from sweeploc_cli.evaluate.metrics import identification_accuracy, position_error_m  # noqa: E402
from sweeploc_cli.geometry.boxes import iou

REPO = Path(__file__).resolve().parent.parent
DATASET = REPO / "benchmarks" / ".cache" / "food_plaza-50-seed1"
SITE = REPO / "site_packs" / "food_plaza"
MIN_VISIBLE, MIN_BOX_PX, GAP_FRAMES = 0.5, 12.0, 5  # what detect=oracle can see (its defaults)


def crossings(truth: dict) -> list[tuple[str, int, int]]:
    """(landmark, first, last frame) of each run in which a board is detectable."""
    runs: dict[str, list[list[int]]] = {}
    for frame in truth["frames"]:
        for board in frame["landmarks"]:
            if board["visible_fraction"] < MIN_VISIBLE or min(board["box_xywh"][2:]) < MIN_BOX_PX:
                continue
            spans = runs.setdefault(board["landmark"], [])
            if spans and frame["index"] - spans[-1][1] <= GAP_FRAMES:
                spans[-1][1] = frame["index"]
            else:
                spans.append([frame["index"], frame["index"]])
    return [(lm, a, b) for lm, spans in runs.items() for a, b in spans if b > a]


def track_quality(track, truth: dict) -> dict:
    """Box agreement, purity and fragmentation of a track artifact against the truth."""
    boxes_at = {
        f["index"]: {b["landmark"]: b["box_xywh"] for b in f["landmarks"]} for f in truth["frames"]
    }
    arrays = track.arrays
    seq, frames, boxes = arrays["sequence"], arrays["frame_index"], arrays["box_xywh"]
    best_lm = []  # per ROI: the true board it overlaps best (IoU >= 0.3), or None
    for f, box in zip(frames.tolist(), boxes.tolist(), strict=True):
        scored = [(iou(box, tb), lm) for lm, tb in boxes_at.get(f, {}).items()]
        top = max(scored, default=(0.0, None))
        best_lm.append(top[1] if top[0] >= 0.3 else None)
    ious, pure = [], 0
    owner = {}
    for s in np.unique(seq):
        rows = np.flatnonzero(seq == s)
        labels = [best_lm[r] for r in rows if best_lm[r] is not None]
        owner[int(s)] = max(set(labels), key=labels.count) if labels else None
        for r in rows:
            tb = boxes_at.get(int(frames[r]), {}).get(owner[int(s)])
            ious.append(iou(boxes[r].tolist(), tb) if tb is not None else 0.0)
            pure += best_lm[r] is not None and best_lm[r] == owner[int(s)]
    runs = crossings(truth)
    pieces, missed = [], 0
    for lm, a, b in runs:
        found = {
            int(seq[r])
            for r in range(len(seq))
            if a <= frames[r] <= b and best_lm[r] == lm and owner[int(seq[r])] == lm
        }
        pieces.append(len(found))
        missed += not found
    ious = np.array(ious)
    return {
        "rois": len(seq),
        "box_iou": float(ious.mean()) if len(ious) else None,
        "box_iou50": float((ious >= 0.5).mean()) if len(ious) else None,
        "purity": pure / len(seq) if len(seq) else None,
        "crossings": len(runs),
        "seq_per_crossing": float(np.mean([p for p in pieces if p])) if any(pieces) else None,
        "missed_crossings": missed,
    }


def run_query(args) -> list[dict]:
    query_dir, confusions, kcf_conf, with_every = args
    from sweeploc_cli.core.pipeline import run_pipeline
    from sweeploc_cli.core.registry import stage_registry
    from sweeploc_cli.core.selection import resolve_selection
    from sweeploc_cli.query import Query, open_context

    reg = stage_registry()
    truth = json.loads((query_dir / "truth.json").read_text())
    true_sequence = [e["landmark"] for e in truth["landmark_sequence"]]
    ctx = open_context(Query(SITE, query_dir / "video.mp4", query_dir / "compass.csv"))
    rows = []
    for confusion in confusions:
        variants = {
            "iou": ({"detect": "oracle", "track": "iou"}, {"detect": {"confusion": confusion}}),
            "kcf": (
                {"detect": "oracle", "track": "kcf"},
                {"detect": {"confusion": confusion, "schedule": "compass"}, "track": kcf_conf},
            ),
        }
        if with_every:  # KCF fed by every-frame detections (what `locate` does by default)
            variants["kcf_every"] = (
                {"detect": "oracle", "track": "kcf"},
                {"detect": {"confusion": confusion}, "track": kcf_conf},
            )
        for variant, (choice, settings) in variants.items():
            result = run_pipeline(ctx, resolve_selection(reg, choice, settings), None, reg)
            loc = result.artifacts["locate"].data
            found = [o["landmark"] for o in result.artifacts["filter"].data["observations"]]
            track = result.artifacts["track"]
            rows.append(
                {
                    "query": query_dir.name,
                    "confusion": confusion,
                    "variant": variant,
                    "track_s": result.records["track"].elapsed_s,
                    "detected_frames": len(result.artifacts["detect"].data["frames_processed"]),
                    "kcf_updates": track.data.get("kcf_updates", 0),
                    "error_m": position_error_m(loc["xy_m"], truth["position_xy_m"])
                    if loc["success"]
                    else None,
                    "identification": identification_accuracy(true_sequence, found),
                    **track_quality(track, truth),
                }
            )
    return rows


def query_range(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def fmt(value, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def summarise(rows: list[dict]) -> None:
    print(
        "| confusion | tracker | track s (median / max) | KCF updates | detected frames "
        "| box IoU | IoU>=0.5 | purity | seq/crossing | missed | LCS id. | mean err m "
        "| median | p90 | success |"
    )
    print("|" + "---|" * 15)
    for confusion in sorted({r["confusion"] for r in rows}):
        for variant in ("iou", "kcf", "kcf_every"):
            rs = [r for r in rows if r["confusion"] == confusion and r["variant"] == variant]
            if not rs:
                continue
            errors = np.array([r["error_m"] for r in rs if r["error_m"] is not None])

            def mean(key, rs=rs):
                values = [r[key] for r in rs if r[key] is not None]
                return float(np.mean(values)) if values else None

            times = [r["track_s"] for r in rs]
            missed = sum(r["missed_crossings"] for r in rs)
            total = sum(r["crossings"] for r in rs)
            print(
                f"| {confusion:g} | {variant} | {np.median(times):.3f} / {max(times):.3f} "
                f"| {mean('kcf_updates'):.0f} | {mean('detected_frames'):.1f} "
                f"| {fmt(mean('box_iou'), '.3f')} | {fmt(mean('box_iou50'), '.1%')} "
                f"| {fmt(mean('purity'), '.1%')} | {fmt(mean('seq_per_crossing'), '.2f')} "
                f"| {missed}/{total} | {fmt(mean('identification'), '.1%')} "
                f"| {fmt(errors.mean() if len(errors) else None, '.2f')} "
                f"| {fmt(np.median(errors) if len(errors) else None, '.2f')} "
                f"| {fmt(np.percentile(errors, 90) if len(errors) else None, '.2f')} "
                f"| {len(errors)}/{len(rs)} |"
            )


def per_clip(rows: list[dict]) -> None:
    print(
        "| query | confusion | tracker | track s | KCF updates | box IoU | seq/crossing | LCS ",
        end="",
    )
    print("| err m |")
    print("|" + "---|" * 9)
    for r in rows:
        print(
            f"| {r['query']} | {r['confusion']:g} | {r['variant']} | {r['track_s']:.3f} "
            f"| {r['kcf_updates']} | {fmt(r['box_iou'], '.3f')} "
            f"| {fmt(r['seq_per_crossing'], '.2f')} | {fmt(r['identification'], '.0%')} "
            f"| {fmt(r['error_m'], '.2f')} |"
        )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", default="30-49", help="query numbers, e.g. 30-49")
    parser.add_argument("--confusion", type=float, nargs="+", default=[0.0, 0.15])
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--set", nargs="*", default=[], help="track.kcf settings KEY=VALUE")
    parser.add_argument(
        "--kcf-every", action="store_true", help="also run track=kcf on every-frame detections"
    )
    args = parser.parse_args(argv)
    kcf_conf = {k: json.loads(v) for k, v in (s.split("=", 1) for s in args.set)}
    queries = [DATASET / f"q{n:03d}" for n in query_range(args.queries)]
    missing = [q for q in queries if not (q / "truth.json").is_file()]
    if missing:
        print(f"missing queries ({missing[0]}); run benchmarks/pipeline_accuracy.py once first")
        return 1
    jobs = [(q, args.confusion, kcf_conf, args.kcf_every) for q in queries]
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            rows = [r for rs in pool.map(run_query, jobs) for r in rs]
    else:
        rows = [r for job in jobs for r in run_query(job)]
    per_clip(rows)
    print(f"{len(queries)} queries, track.kcf settings {kcf_conf or 'default'}")
    summarise(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
