"""The cnn detector on its own: training time, detection and classification on sweep frames.

Trains the cnn family on a survey (default: the food plaza's full survey, 825 photos) into
`--work`, then reads every `--frame-step`-th frame of the simulated sweeps `--queries` (default
q030-q049, the development queries; q000-q029 are the held-out benchmark) and prints:

- training time per phase and the build metrics (losses, held-out accuracy if --holdout);
- detection at delta (0.5 on 1 - p_background): recall of the truth boards at least
  `--min-box-px` (12) tall with visible_fraction >= 0.5 (a hit: IoU >= 0.5 or the detection's
  centre inside the truth box), precision, false positives per frame (detections that touch no
  truth board at all), and box IoU of the hits;
- classification by classify() on the truth boxes of those boards: top-1 accuracy over the K
  landmarks, also with the boxes jittered by +-10% (tracked boxes are imprecise), and how often
  background wins;
- milliseconds per detect() and per classify() of 4 boxes.

Run: `python benchmarks/cnn_detector.py [--work DIR] [--reuse] [--queries 30-49]`; the data
set is rendered on first use (benchmarks/pipeline_accuracy.py), the survey with
`sweeploc survey` (see docs/datasets.md) or `--survey`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from sweep_frames import sweep_frames

from sweeploc_cli.geometry.boxes import iou_matrix

REPO = Path(__file__).resolve().parent.parent
DATASET = REPO / "benchmarks" / ".cache" / "food_plaza-50-seed1"


def parse_range(text: str) -> list[int]:
    low, _, high = text.partition("-")
    return list(range(int(low), int(high or low) + 1))


def centre_inside(dets: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(n, m): the centre of detection i lies in truth box j."""
    if not len(dets) or not len(truth):
        return np.zeros((len(dets), len(truth)), bool)
    cx = dets[:, 0:1] + dets[:, 2:3] / 2
    cy = dets[:, 1:2] + dets[:, 3:4] / 2
    t = truth[None]
    return (
        (cx >= t[..., 0]) & (cx <= t[..., 0] + t[..., 2])
        & (cy >= t[..., 1]) & (cy <= t[..., 1] + t[..., 3])
    )  # fmt: skip


def jitter(boxes: np.ndarray, rng, amount: float) -> np.ndarray:
    w, h = boxes[:, 2:3], boxes[:, 3:4]
    shift = rng.uniform(-amount, amount, (len(boxes), 2)) * np.concatenate([w, h], 1)
    size = np.concatenate([w, h], 1) * np.exp(rng.uniform(-amount, amount, (len(boxes), 2)))
    centre = boxes[:, :2] + np.concatenate([w, h], 1) / 2 + shift
    return np.concatenate([centre - size / 2, size], 1).astype(np.float32)


def evaluate(detector, frames, delta: float, min_box_px: float, detect_every: int = 1) -> dict:
    """Detection and classification figures over the frames (see the module docstring)."""
    index_of = {lm: i for i, lm in enumerate(detector.landmark_ids)}
    rng = np.random.default_rng(0)
    counts = dict(boards=0, found=0, dets=0, true_dets=0, fp=0, frames=0, det_frames=0)
    hit_iou, exact, jittered, background, detect_ms, classify_ms = [], [], [], [], [], []
    per_size: dict[str, list] = {"12-20": [], "20-40": [], "40+": []}
    for n, (_, _, frame, landmarks) in enumerate(frames):
        counts["frames"] += 1
        all_truth = np.array([lm["box_xywh"] for lm in landmarks], np.float32).reshape(-1, 4)
        wanted = [
            lm
            for lm in landmarks
            if lm["visible_fraction"] >= 0.5 and lm["box_xywh"][3] >= min_box_px
        ]
        truth = np.array([lm["box_xywh"] for lm in wanted], np.float32).reshape(-1, 4)
        labels = np.array([index_of[lm["landmark"]] for lm in wanted], np.int64)
        if len(truth):
            four = np.resize(truth, (4, 4))  # the frame's boxes, repeated or cut to 4
            started = time.perf_counter()
            detector.classify(frame, four)
            classify_ms.append((time.perf_counter() - started) * 1000)
            probs = detector.classify(frame, truth)
            top = probs[:, :-1].argmax(1)
            exact += list(top == labels)
            background += list(probs.argmax(1) == probs.shape[1] - 1)
            for ok, h in zip(top == labels, truth[:, 3], strict=True):
                per_size["12-20" if h < 20 else "20-40" if h < 40 else "40+"].append(ok)
            probs = detector.classify(frame, jitter(truth, rng, 0.10))
            jittered += list(probs[:, :-1].argmax(1) == labels)
        if n % detect_every:
            continue
        counts["det_frames"] += 1
        started = time.perf_counter()
        boxes, probs = detector.detect(frame)
        detect_ms.append((time.perf_counter() - started) * 1000)
        keep = (1.0 - probs[:, -1]) >= delta
        boxes = boxes[keep]
        counts["dets"] += len(boxes)
        match = (iou_matrix(boxes, truth) >= 0.5) | centre_inside(boxes, truth)
        counts["boards"] += len(truth)
        counts["found"] += int(match.any(0).sum()) if len(boxes) else 0
        if len(boxes) and len(truth):
            best = iou_matrix(boxes, truth).max(0)
            hit_iou += list(best[match.any(0)])
        touches = (iou_matrix(boxes, all_truth) >= 0.1) | centre_inside(boxes, all_truth)
        counts["true_dets"] += int(touches.any(1).sum()) if len(all_truth) else 0
        counts["fp"] += int((~touches.any(1)).sum()) if len(all_truth) else len(boxes)

    def share(values):
        return round(float(np.mean(values)), 4) if len(values) else None

    return {
        "frames": counts["frames"],
        "detect_frames": counts["det_frames"],
        "boards": counts["boards"],
        "recall": round(counts["found"] / max(1, counts["boards"]), 4),
        "precision": round(counts["true_dets"] / max(1, counts["dets"]), 4),
        "false_positives_per_frame": round(counts["fp"] / max(1, counts["det_frames"]), 3),
        "hit_iou_median": round(float(np.median(hit_iou)), 3) if hit_iou else None,
        "classified_boxes": len(exact),
        "top1_accuracy": share(exact),
        "top1_accuracy_jitter10": share(jittered),
        "top1_by_height_px": {k: share(v) for k, v in per_size.items()},
        "background_wins": share(background),
        "ms_per_detect": round(float(np.median(detect_ms)), 1) if detect_ms else None,
        "ms_per_classify_4_boxes": round(float(np.median(classify_ms)), 2) if classify_ms else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--site", type=Path, default=REPO / "site_packs" / "food_plaza")
    parser.add_argument("--survey", type=Path, default=Path("/tmp/fp_survey"))
    parser.add_argument("--dataset", type=Path, default=DATASET)
    parser.add_argument("--work", type=Path, default=REPO / "benchmarks" / ".cache" / "cnn")
    parser.add_argument("--reuse", action="store_true", help="use WORK/cnn.pt if it exists")
    parser.add_argument("--queries", default="30-49")
    parser.add_argument("--frame-step", type=int, default=6)
    parser.add_argument("--detect-every", type=int, default=1, help="detect on every n-th frame")
    parser.add_argument("--delta", type=float, default=0.5)
    parser.add_argument("--min-box-px", type=float, default=12.0)
    parser.add_argument("--holdout", type=float, default=0.0)
    parser.add_argument("--set", action="append", default=[], metavar="PARAM=JSON")
    args = parser.parse_args()

    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.vision import cnn_detector
    from sweeploc_cli.vision.survey_data import SurveyData

    site = load_site(args.site)
    ids = [lm.id for lm in site.landmarks]
    args.work.mkdir(parents=True, exist_ok=True)
    report: dict = {}
    if not (args.reuse and (args.work / cnn_detector.WEIGHTS_FILE).is_file()):
        params = {"holdout": args.holdout}
        for item in args.set:
            key, _, value = item.partition("=")
            params[key] = json.loads(value)
        survey = SurveyData.load(args.survey, ids)
        started = time.perf_counter()
        metrics = cnn_detector.build(site, survey, args.work, params, _PrintProgress())
        report["build_wall_s"] = round(time.perf_counter() - started, 1)
        report["build"] = metrics
        (args.work / "metrics.json").write_text(json.dumps(metrics, indent=1))
    detector = cnn_detector.load(args.work, ids, {})
    frames = sweep_frames(
        args.dataset, parse_range(args.queries), args.frame_step, args.frame_step // 2
    )
    report["sweeps"] = evaluate(detector, frames, args.delta, args.min_box_px, args.detect_every)
    print(json.dumps(report, indent=1))


class _PrintProgress:
    """A BuildProgress that prints each step's info to stderr."""

    def task(self, description: str, total: int):
        def advance(n=1, info=""):
            if info:
                print(f"{description}: {info}", file=sys.stderr, flush=True)

        return advance


if __name__ == "__main__":
    main()
