"""How often the cnn classifier names a sweep's boards right, by where they sit in the frame.

identify keeps one key frame per tracked board; this benchmark takes the key-frame boxes of
an eval's runs that fall on a board of the query's true landmark sequence (`truth.json`), crops
them exactly as the detector does, and prints the classifier's top-1 accuracy and mean
negative log-likelihood of the true landmark, overall and by the box centre's third of the
frame height. Near, high boards sit in the top third, often cut by the frame's edge.
A classifier that names more boards may also take more background for boards, which adds
false sightings, so it also prints how much of the background it accepts: of the built
locator's boxes in every 8th frame that lie on no true board (grown by 25 %), the share the
classifier does not call background, and their mean 1 - p(background).

With `--train PARAMS` it first trains a classifier on the site's survey with those
`cnn_detector.DEFAULT_PARAMS` overrides (a JSON object; the built locator mines the hard
negatives) and scores that one instead, so recipes compare on the same crops:

    python benchmarks/keyframe_naming.py --site site_packs/mall --level 1 \\
        --eval EVAL_DIR --data DATA_DIR [--eval ... --data ...] [--train '{"cut_probability": 0}']

EVAL_DIR is an `sweeploc eval --report` folder of DATA_DIR (a `make-dataset` folder).
Training takes minutes (about 4-8 at the mall on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from sweeploc_cli.vision import cnn_detector
from sweeploc_cli.vision.cnn_crops import extract_crops

THIRDS = ("top", "middle", "bottom")
KEY_FRAME_SLACK = 6  # frames between a truth crossing and identify's key frame
BACKGROUND_STEP = 8  # every how many frames the background boxes are taken


def truth_key_frames(eval_dir: Path, data_dir: Path) -> dict:
    """{(query, key frame): [(box, landmark), ...]} for identify's observations whose
    key-frame box lies on a board of the true sequence."""
    wanted: dict = {}
    for run in sorted((eval_dir / "runs").iterdir()):
        identify = sorted(run.glob("identify/*/identify.json"))
        truth_file = data_dir / run.name / "truth.json"
        if not identify or not truth_file.is_file():
            continue
        observations = json.loads(identify[0].read_text())["observations"]
        truth = json.loads(truth_file.read_text())
        frames = {f["index"]: f for f in truth["frames"]}
        for o in observations:  # every observation on a truth board (a board cut in
            # fragments gives several)
            for crossing in truth["landmark_sequence"]:
                near = abs(o["key_frame"] - crossing["frame"]) <= KEY_FRAME_SLACK
                frame = frames.get(o["key_frame"], {})
                if near and _on_board(o["box_xywh"], frame, crossing["landmark"]):
                    wanted.setdefault((run.name, o["key_frame"]), []).append(
                        (o["box_xywh"], crossing["landmark"])
                    )
                    break
    return wanted


def _on_board(box, frame: dict, landmark: str) -> bool:
    """Whether the box's centre lies on the landmark's truth box in that frame."""
    cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
    for board in frame.get("landmarks", []):
        x, y, w, h = board["box_xywh"]
        if board["landmark"] == landmark and x <= cx <= x + w and y <= cy <= y + h:
            return True
    return False


def crops_of(data_dir: Path, wanted: dict, crop_size, margin: float):
    """(crops, landmarks, thirds): each wanted box cropped from its decoded key frame."""
    crops, landmarks, thirds = [], [], []
    for query in sorted({q for q, _ in wanted}):
        frames = {f: v for (q, f), v in wanted.items() if q == query}
        capture = cv2.VideoCapture(str(data_dir / query / "video.mp4"))
        index = 0
        while frames:
            ok, image = capture.read()
            if not ok:
                break
            for box, landmark in frames.pop(index, []):
                crops.append(extract_crops(image, np.array([box]), crop_size, margin)[0])
                landmarks.append(landmark)
                centre = (box[1] + box[3] / 2) / image.shape[0]
                thirds.append(min(2, int(centre * 3)))
            index += 1
        capture.release()
    return np.stack(crops), landmarks, np.array(thirds)


def background_crops(data_dir: Path, queries: set[str], detector, crop_size, margin):
    """Crops of the locator's boxes in every BACKGROUND_STEP-th frame that lie on no board
    of truth.json (a box whose centre is within a board's box grown by 25 % counts as on it)."""
    crops = []
    for query in sorted(queries):
        truth = json.loads((data_dir / query / "truth.json").read_text())
        frames = {f["index"]: f for f in truth["frames"]}
        capture = cv2.VideoCapture(str(data_dir / query / "video.mp4"))
        index = -1
        while True:
            ok, image = capture.read()
            index += 1
            if not ok:
                break
            if index % BACKGROUND_STEP:
                continue
            boards = [b["box_xywh"] for b in frames.get(index, {}).get("landmarks", [])]
            for box in detector.board_boxes(image):
                if not any(_near(box, board) for board in boards):
                    crops.append(extract_crops(image, box[None], crop_size, margin)[0])
        capture.release()
    return crops


def _near(box, board) -> bool:
    cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
    x, y, w, h = board
    return x - w / 4 <= cx <= x + 1.25 * w and y - h / 4 <= cy <= y + 1.25 * h


def trained_classifier(build: Path, landmark_ids: list[str], locator, overrides: dict):
    """A classifier trained on the build's survey with `overrides`; the built `locator`
    mines its hard negatives."""
    from sweeploc_cli.vision import cnn_train
    from sweeploc_cli.vision.detector import NullProgress
    from sweeploc_cli.vision.survey_data import SurveyData

    detector_dir = build / "detectors" / "cnn"
    survey_dir = json.loads((detector_dir / "detector.json").read_text())["survey"]
    params = {**cnn_detector.DEFAULT_PARAMS, **overrides}
    survey = SurveyData.load(survey_dir, landmark_ids)
    data = cnn_train.prepare_images(
        list(survey.images), params["reference_width"], params["work_width"]
    )
    negatives = cnn_train.mine_hard_negatives(locator, data, params, NullProgress())
    model, metrics = cnn_train.train_classifier(
        data, negatives, len(landmark_ids), params, NullProgress()
    )
    print(f"trained: train accuracy {metrics['classifier_train_accuracy']}", file=sys.stderr)
    return model


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--site", type=Path, required=True)
    parser.add_argument("--level", default=None)
    parser.add_argument("--eval", type=Path, action="append", required=True)
    parser.add_argument("--data", type=Path, action="append", required=True)
    parser.add_argument("--train", default=None, help="JSON DEFAULT_PARAMS overrides")
    args = parser.parse_args()
    if len(args.eval) != len(args.data):
        parser.error("give one --data for each --eval")
    for eval_dir in args.eval:
        if not (eval_dir / "runs").is_dir():
            parser.error(f"{eval_dir} is not an eval report folder (no runs/ in it)")
    import torch

    from sweeploc_cli.vision.cnn_model import to_tensor

    build = args.site / ("levels/" + args.level if args.level else "") / "build"
    meta = json.loads((build / "detectors" / "cnn" / "detector.json").read_text())
    ids = list(meta["landmark_ids"])
    params = {**cnn_detector.DEFAULT_PARAMS, **json.loads(args.train or "{}")}
    parts = []
    for eval_dir, data_dir in zip(args.eval, args.data, strict=True):
        wanted = truth_key_frames(eval_dir, data_dir)
        parts.append(crops_of(data_dir, wanted, tuple(params["crop_size"]), params["crop_margin"]))
    # The torch networks: its locator finds the background boxes, its classifier is scored.
    detector = cnn_detector.load_weights_file(
        build / "detectors" / "cnn" / cnn_detector.WEIGHTS_FILE, ids, {"engine": "torch"}
    )
    background = [
        crop
        for (eval_dir, data_dir) in zip(args.eval, args.data, strict=True)
        for crop in background_crops(
            data_dir,
            {run.name for run in (eval_dir / "runs").iterdir()},
            detector,
            tuple(params["crop_size"]),
            params["crop_margin"],
        )
    ]
    crops = np.concatenate([p[0] for p in parts])
    labels = np.array([ids.index(lm) for p in parts for lm in p[1]])
    thirds = np.concatenate([p[2] for p in parts])
    classifier = detector.classifier
    if args.train is not None:
        classifier = trained_classifier(build, ids, detector.locator, json.loads(args.train))
    with torch.inference_mode():
        probs = torch.softmax(classifier(to_tensor(crops)), 1).numpy()
        rest = np.stack(background)
        p_background = np.concatenate(
            [
                torch.softmax(classifier(to_tensor(rest[i : i + 512])), 1)[:, -1].numpy()
                for i in range(0, len(rest), 512)
            ]
        )
    right = probs.argmax(1) == labels
    nll = -np.log(probs[np.arange(len(labels)), labels] + 1e-9)
    print(f"{'boxes':>8s} {'n':>5s} {'top-1':>7s} {'nll':>6s}")
    rows = [("all", np.ones(len(right), bool))]
    rows += [(name, thirds == k) for k, name in enumerate(THIRDS)]
    for name, inside in rows:
        if inside.any():
            accuracy, loss = right[inside].mean(), nll[inside].mean()
            print(f"{name:>8s} {inside.sum():5d} {accuracy:7.1%} {loss:6.3f}")
    accepted = (p_background < 0.5).mean()
    print(
        f"background: {len(rest)} boxes, accepted {accepted:.1%} "
        f"(1 - p(background) > 0.5), mean 1 - p(background) {(1 - p_background).mean():.3f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
