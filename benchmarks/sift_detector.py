"""The sift detector family measured on simulated sweep frames (docs/detector-sift.md).

Builds (or reuses) the sift index of a site from its survey, then on every `--step`-th frame
of the chosen queries prints: index build time; detection recall of boards at least 12 px
tall with visible_fraction >= 0.5, at delta (a board counts when a detection with
1 - p_background >= delta has IoU >= 0.5 with it or its centre inside it), by board height;
false positives per frame (detections on no board at all) and precision; top-1 accuracy of
classify() on the truth boxes, exact and jittered by +-10 %; ms per detect() and per
classify() box.

Run: `python benchmarks/sift_detector.py [--survey DIR] [--queries 30-49] [--step 10]
[--set ratio=0.9 ...] [--json OUT]`. Queries q030-q049 are the development queries; q000-q029
are held out for the final benchmark (never tune on them).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from sweep_frames import sweep_frames

from sweeploc_cli.geometry.boxes import iou

REPO = Path(__file__).resolve().parent.parent
CACHE = Path(__file__).resolve().parent / ".cache"
HEIGHT_BINS = [12, 20, 30, 45, 60, np.inf]  # board height bins, px at 800x600


def ensure_survey(site, folder: Path | None) -> Path:
    if folder is not None:
        return folder
    folder = CACHE / f"{site.name}-survey-15-seed0"
    if not (folder / "annotations.json").is_file():
        from sweeploc_cli.sim.survey import survey_site

        print(f"rendering the survey into {folder} ...", file=sys.stderr)
        survey_site(site, folder, 15, 0)
    return folder


def ensure_index(site, survey, params: dict, rebuild: bool) -> tuple[Path, dict]:
    from sweeploc_cli.vision import sift_detector
    from sweeploc_cli.vision.detector import NullProgress

    spec = json.dumps([sift_detector.DETECTOR_VERSION, params, survey.digest], sort_keys=True)
    folder = CACHE / f"sift-{site.name}-{hashlib.sha256(spec.encode()).hexdigest()[:8]}"
    metrics_path = folder / "metrics.json"
    if metrics_path.is_file() and not rebuild:
        return folder, json.loads(metrics_path.read_text())
    folder.mkdir(parents=True, exist_ok=True)
    print(f"building the sift index into {folder} ...", file=sys.stderr)
    metrics = sift_detector.build(site, survey, folder, params, NullProgress())
    metrics_path.write_text(json.dumps(metrics))
    return folder, metrics


def hits(box, truth_box) -> bool:
    cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
    tx, ty, tw, th = truth_box
    return iou(box, truth_box) >= 0.5 or (tx <= cx <= tx + tw and ty <= cy <= ty + th)


def eligible(board) -> bool:
    return board["box_xywh"][3] >= 12 and board["visible_fraction"] >= 0.5


def height_bin(board) -> int:
    return int(np.searchsorted(HEIGHT_BINS, board["box_xywh"][3], side="right") - 1)


class Tally:
    """Counts per board-height bin."""

    def __init__(self):
        self.n = np.zeros(len(HEIGHT_BINS) - 1)
        self.ok = np.zeros(len(HEIGHT_BINS) - 1)

    def add(self, board, ok: bool) -> None:
        b = height_bin(board)
        self.n[b] += 1
        self.ok[b] += bool(ok)

    def rates(self) -> list[float]:
        return [
            round(float(o / n), 3) if n else float("nan")
            for o, n in zip(self.ok, self.n, strict=True)
        ]

    def total(self) -> float:
        return round(float(self.ok.sum() / max(1.0, self.n.sum())), 3)


def measure(detector, ids, frames, delta: float, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    found, found_right = Tally(), Tally()
    cls_exact, cls_jitter = Tally(), Tally()
    detect_ms, classify_ms = [], []
    frames_seen = kept = false_pos = 0
    for _, _, frame, boards in frames:
        frames_seen += 1
        t0 = time.perf_counter()
        boxes, probs = detector.detect(frame)
        detect_ms.append(1000 * (time.perf_counter() - t0))
        keep = (1.0 - probs[:, -1]) >= delta
        boxes, probs = boxes[keep], probs[keep]
        kept += len(boxes)
        on_board = np.zeros(len(boxes), bool)
        for board in boards:
            matching = [j for j in range(len(boxes)) if hits(boxes[j], board["box_xywh"])]
            on_board[matching] = True
            if eligible(board):
                k = ids.index(board["landmark"])
                found.add(board, bool(matching))
                found_right.add(board, any(probs[j, :-1].argmax() == k for j in matching))
        false_pos += int((~on_board).sum())
        chosen = [b for b in boards if eligible(b)]
        if chosen:
            truth_boxes = np.array([b["box_xywh"] for b in chosen], np.float32)
            jitter = rng.uniform(-0.1, 0.1, truth_boxes.shape).astype(np.float32)
            jittered = truth_boxes + jitter * truth_boxes[:, [2, 3, 2, 3]]
            t0 = time.perf_counter()
            exact = detector.classify(frame, truth_boxes)
            classify_ms.append(1000 * (time.perf_counter() - t0) / len(chosen))
            shaken = detector.classify(frame, jittered)
            for board, row, row_j in zip(chosen, exact, shaken, strict=True):
                k = ids.index(board["landmark"])
                cls_exact.add(board, row[:-1].argmax() == k)
                cls_jitter.add(board, row_j[:-1].argmax() == k)
    return {
        "frames": frames_seen,
        "boards": int(found.n.sum()),
        "boards_per_bin": found.n.astype(int).tolist(),
        "recall": found.total(),
        "recall_by_height": found.rates(),
        "recall_right_landmark": found_right.total(),
        "detections_per_frame": round(kept / max(1, frames_seen), 3),
        "false_positives_per_frame": round(false_pos / max(1, frames_seen), 3),
        "precision": round(1 - false_pos / max(1, kept), 3),
        "classify_top1": cls_exact.total(),
        "classify_top1_by_height": cls_exact.rates(),
        "classify_top1_jitter10": cls_jitter.total(),
        "classify_top1_jitter10_by_height": cls_jitter.rates(),
        "detect_ms_median": round(float(np.median(detect_ms)), 1),
        "classify_ms_per_box_median": round(float(np.median(classify_ms)), 2),
    }


def parse_range(text: str) -> list[int]:
    if "-" in text:
        lo, hi = (int(v) for v in text.split("-"))
        return list(range(lo, hi + 1))
    return [int(v) for v in text.split(",")]


def parse_sets(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        out[key] = json.loads(value)
    return out


def main(argv=None) -> int:
    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.vision import sift_detector
    from sweeploc_cli.vision.survey_data import SurveyData

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--site", default=str(REPO / "site_packs/food_plaza"))
    parser.add_argument("--survey", type=Path, default=None, help="default: rendered, cached")
    parser.add_argument("--dataset", type=Path, default=CACHE / "food_plaza-50-seed1")
    parser.add_argument("--queries", default="30-49", help="e.g. 30-49 or 3,5,8")
    parser.add_argument("--step", type=int, default=10, help="every step-th frame")
    parser.add_argument("--delta", type=float, default=0.5)
    parser.add_argument("--param", action="append", default=[], help="build KEY=JSON")
    parser.add_argument("--set", action="append", default=[], help="run-time option KEY=JSON")
    parser.add_argument("--rebuild", action="store_true")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args(argv)

    site = load_site(args.site)
    ids = [lm.id for lm in site.landmarks]
    survey = SurveyData.load(ensure_survey(site, args.survey), ids)
    params = {**sift_detector.DEFAULT_PARAMS, **parse_sets(args.param)}
    folder, build_metrics = ensure_index(site, survey, params, args.rebuild)
    options = parse_sets(args.set)
    t0 = time.perf_counter()
    detector = sift_detector.load(folder, ids, options)
    load_s = time.perf_counter() - t0
    frames = sweep_frames(args.dataset, parse_range(args.queries), args.step)
    figures = measure(detector, ids, frames, args.delta)
    report = {
        "site": site.name,
        "survey_photos": len(survey.images),
        "index": str(folder),
        "build": build_metrics,
        "load_s": round(load_s, 2),
        "opencv_threads": cv2.getNumThreads(),
        "queries": args.queries,
        "step": args.step,
        "delta": args.delta,
        "options": detector.options,
        **figures,
    }
    bins = [f"{lo}-{hi}" for lo, hi in zip(HEIGHT_BINS[:-2], HEIGHT_BINS[1:-1], strict=True)] + [
        "60+"
    ]
    print(
        f"sift index: {build_metrics['references']} references, "
        f"{build_metrics['descriptors']} descriptors, built in {build_metrics['build_s']} s; "
        f"loaded in {load_s:.2f} s"
    )
    print(
        f"{figures['frames']} frames of queries {args.queries} (every {args.step}th), "
        f"{figures['boards']} boards >= 12 px, visible >= 0.5; delta {args.delta}"
    )
    print(f"{'board height px':24s}" + "".join(f"{b:>8s}" for b in bins) + f"{'all':>8s}")
    print(
        f"{'boards':24s}"
        + "".join(f"{n:8d}" for n in figures["boards_per_bin"])
        + f"{figures['boards']:8d}"
    )
    for label, key in (
        ("detection recall", "recall"),
        ("classify top-1", "classify_top1"),
        ("classify top-1 +-10%", "classify_top1_jitter10"),
    ):
        print(
            f"{label:24s}"
            + "".join(f"{v:8.3f}" for v in figures[f"{key}_by_height"])
            + f"{figures[key]:8.3f}"
        )
    print(
        f"recall with the right landmark {figures['recall_right_landmark']:.3f}; "
        f"{figures['detections_per_frame']} detections/frame, "
        f"{figures['false_positives_per_frame']} false positives/frame, "
        f"precision {figures['precision']:.3f}"
    )
    print(
        f"detect {figures['detect_ms_median']} ms/frame (800x600), classify "
        f"{figures['classify_ms_per_box_median']} ms/box (medians, "
        f"{cv2.getNumThreads()} OpenCV threads)"
    )
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
