"""Detector family `cnn`: a two-stage CNN detector trained from scratch on the site survey.

Paper 4.1 fine-tunes Faster R-CNN (VGG-16) on a GPU. No pretrained weights are available
here and a laptop CPU must train it in minutes, so the same two stages are small networks
(cnn_model.py, measured and explained in docs/detector-cnn.md):

1. BoardLocator finds class-agnostic board boxes on the frame scaled to `work_width`
   (heatmap peaks + edge distances, CenterNet/FCOS style; the RPN's job);
2. CropClassifier scores each box crop over the K landmarks + background (Fast R-CNN's
   classification head). classify() runs this alone, which is how tracked ROIs are scored
   (paper 4.3).

Both are saved in one `cnn.pt` (torch.save of plain dicts and tensors; see
`save_weights`), loadable with `torch.load(weights_only=True)`; a user may train on another
machine with build-site and pass the file with `--set detect.weights=PATH`.
"""

from __future__ import annotations

import importlib.util
import json
import logging
import os
import time
from pathlib import Path

import numpy as np

from sweeploc_cli.errors import InputError
from sweeploc_cli.vision.cnn_runtime import TwoStageCnn

log = logging.getLogger(__name__)

DETECTOR_VERSION = 1
WEIGHTS_FILE = "cnn.pt"
WEIGHTS_FORMAT = "sweeploc.cnn-detector"
WEIGHTS_FORMAT_VERSION = 1

DEFAULT_PARAMS = {
    "seed": 0,
    "work_width": 512,  # frames are scaled to this width for the locator
    "reference_width": 800,  # augmentation lengths (box heights, blur) are in px of this width
    "crop_size": [32, 64],  # classifier input (height, width)
    "crop_margin": 0.15,  # context added on each side of a box, share of its size
    "max_blur": 26.0,  # longest horizontal motion blur drawn, reference px (sweeps: <= 22)
    "jitter": 0.12,  # box error drawn for classifier crops, share of the box size
    "cut_probability": 0.2,  # share of classifier crops cut by a frame edge (cnn_augment)
    "holdout": 0.0,  # share of survey photos held out to measure the classifier
    "locator_width": 24,
    "locator_canvas": [320, 256],  # training mosaic size (width, height), work px
    "locator_scales": [0.18, 1.0],  # mosaic tile scale range: survey boards -> sweep sizes
    "locator_epochs": 10,
    "locator_steps_per_epoch": 50,
    "locator_batch": 12,
    "locator_lr": 3e-3,
    "negative_min_score": 0.2,  # locator boxes kept as hard negatives for the classifier
    "classifier_width": 20,
    "classifier_blocks": [1, 1, 1, 1],  # 3x3 convs per stage (widths w, 2w, 4w, 8w)
    # Optimizer steps, not epochs: an epoch is one pass over the survey's boxes, so a survey
    # with fewer boxes per landmark (the mall's 19 against the food plaza's 33) got half the
    # training at 30 epochs, and its crops were classified 80% right against 91% at 1,100
    # steps; crops cut by a frame edge want 2,200 (docs/detector-cnn.md).
    "classifier_steps": 2200,
    "classifier_batch": 128,
    "classifier_lr": 3e-3,
    "weight_decay": 5e-4,
    "label_smoothing": 0.05,
    # Share of background crops in a classifier epoch: 0.25 let the classifier trained on
    # cut crops take twice as much of a sweep's background for boards (docs/detector-cnn.md).
    "background_share": 0.4,
}
DEFAULT_OPTIONS = {
    "weights": None,  # a cnn.pt to use instead of FOLDER/cnn.pt
    "threads": None,  # torch/onnxruntime threads; default: OMP_NUM_THREADS if set, else all cores
    "max_boxes": 30,  # locator peaks kept per frame
    "min_objectness": 0.1,  # locator peaks below this are not candidates
    "nms_iou": 0.5,
    "engine": "onnx",  # run the networks with onnxruntime (no torch import: 2.5 s) or "torch"
}


def build(site, survey, out_dir: Path, params: dict, progress) -> dict:
    """Train both networks on `survey` (a SurveyData) and write out_dir/cnn.pt; metrics."""
    from sweeploc_cli.vision import cnn_train

    params = {**DEFAULT_PARAMS, **params}
    landmark_ids = list(survey.landmark_ids)
    _set_threads(None)
    started = time.perf_counter()
    if params["holdout"] > 0:
        train_images, held_images = survey.split(float(params["holdout"]), int(params["seed"]))
    else:
        train_images, held_images = list(survey.images), []
    if not any(len(image.boxes) for image in train_images):
        raise InputError(f"survey {survey.folder} has no boxes to train the cnn detector on")
    data, t_prepare = cnn_train.timed(
        cnn_train.prepare_images, train_images, params["reference_width"], params["work_width"]
    )
    (locator, locator_metrics), t_locator = cnn_train.timed(
        cnn_train.train_locator, data, params, progress
    )
    negatives, t_negatives = cnn_train.timed(
        cnn_train.mine_hard_negatives, locator, data, params, progress
    )
    (classifier, classifier_metrics), t_classifier = cnn_train.timed(
        cnn_train.train_classifier, data, negatives, len(landmark_ids), params, progress
    )
    metrics = {**locator_metrics, **classifier_metrics, "hard_negatives": len(negatives)}
    if held_images:
        held = cnn_train.prepare_images(
            held_images, params["reference_width"], params["work_width"]
        )
        accuracy = cnn_train.held_out_accuracy(classifier, held, params)
        metrics["held_out_photos"] = len(held_images)
        metrics["held_out_accuracy"] = None if accuracy is None else round(accuracy, 4)
    metrics["elapsed_s"] = {
        "prepare": t_prepare,
        "locator": t_locator,
        "hard_negatives": t_negatives,
        "classifier": t_classifier,
        "total": round(time.perf_counter() - started, 2),
    }
    save_weights(Path(out_dir) / WEIGHTS_FILE, locator, classifier, landmark_ids, params)
    load(out_dir, landmark_ids)  # writes the ONNX copies locate runs on (cnn_runtime.py)
    return metrics


def save_weights(path: Path, locator, classifier, landmark_ids: list[str], params: dict) -> None:
    """The weights file: {"meta": plain values, "locator": state_dict, "classifier": ...}."""
    import torch

    meta = {
        "format": WEIGHTS_FORMAT,
        "format_version": WEIGHTS_FORMAT_VERSION,
        "detector_version": DETECTOR_VERSION,
        "landmark_ids": list(landmark_ids),
        "locator": dict(locator.hparams),
        "classifier": dict(classifier.hparams),
        "work_width": int(params["work_width"]),
        "crop_size": [int(v) for v in params["crop_size"]],
        "crop_margin": float(params["crop_margin"]),
        # Training parameters, for the record (JSON round trip keeps them plain values).
        "params": json.loads(json.dumps(params)),
    }
    state = {
        "meta": meta,
        "locator": locator.state_dict(),
        "classifier": classifier.state_dict(),
    }
    torch.save(state, path)


def load(folder, landmark_ids: list[str], options: dict | None = None) -> CnnDetector:
    """The detector in folder/cnn.pt (or options["weights"]).

    Options (all optional): weights (path of a user-supplied cnn.pt), threads (torch CPU
    threads; default OMP_NUM_THREADS if set, else all cores), max_boxes (locator peaks per
    frame, 30), min_objectness (locator score a candidate needs, 0.1), nms_iou (0.5).
    """
    options = {**DEFAULT_OPTIONS, **(options or {})}
    path = Path(options["weights"]) if options["weights"] else Path(folder) / WEIGHTS_FILE
    if options["engine"] not in ("onnx", "torch"):
        raise InputError(f"cnn engine must be 'onnx' or 'torch', not {options['engine']!r}")
    if options["engine"] == "onnx" and path.is_file():
        detector = _onnx_detector(path, landmark_ids, options)
        if detector is not None:
            return detector
    detector = load_weights_file(path, landmark_ids, options)
    if options["engine"] == "torch":
        return detector
    from sweeploc_cli.vision.cnn_runtime import write_copies

    try:  # once per weights file; then locate runs without importing torch
        write_copies(path, detector.locator, detector.classifier, detector.meta)
    except Exception as exc:  # an ONNX export failure costs speed, not results
        log.warning("cnn: cannot export %s to ONNX (%s); running it with torch", path, exc)
        return detector
    return _onnx_detector(path, landmark_ids, options) or detector


def _onnx_detector(path: Path, landmark_ids: list[str], options: dict):
    """The detector on the ONNX copies of `path`, or None when they have not been made."""
    from sweeploc_cli.vision.cnn_runtime import OnnxCnnDetector, OnnxNetworks, read_copies

    copies = read_copies(path)
    if copies is None:
        return None
    meta, locator_path, classifier_path = copies
    _check_landmarks(path, list(meta.get("landmark_ids") or []), list(landmark_ids))
    networks = OnnxNetworks(locator_path, classifier_path, options.get("threads"))
    return OnnxCnnDetector(landmark_ids, networks, meta, options)


def load_weights_file(path, landmark_ids: list[str], options: dict | None = None) -> CnnDetector:
    """A CnnDetector from a cnn.pt; InputError if it is not one or is for other landmarks."""
    if importlib.util.find_spec("torch") is None:
        raise InputError(
            f"cnn weights {path} have no ONNX copies yet, and making them (or running the "
            "weights) needs torch: pip install 'sweeploc[train]', or rebuild the site where "
            "torch is installed"
        )
    import torch

    from sweeploc_cli.vision.cnn_model import BoardLocator, CropClassifier

    options = {**DEFAULT_OPTIONS, **(options or {})}
    path = Path(path)
    if not path.is_file():
        raise InputError(f"cnn weights: no file at {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several kinds for a file that is not its own
        raise InputError(
            f"{path} is not a SweepLoc cnn weights file ({type(exc).__name__})"
        ) from None
    meta = state.get("meta") if isinstance(state, dict) else None
    if not isinstance(meta, dict) or meta.get("format") != WEIGHTS_FORMAT:
        raise InputError(f"{path} is not a SweepLoc cnn weights file (no {WEIGHTS_FORMAT} meta)")
    if meta.get("format_version") != WEIGHTS_FORMAT_VERSION:
        raise InputError(
            f"{path} is cnn weights format version {meta.get('format_version')}; this sweeploc "
            f"reads version {WEIGHTS_FORMAT_VERSION}: retrain with build-site"
        )
    _check_landmarks(path, list(meta.get("landmark_ids") or []), list(landmark_ids))
    try:
        locator = BoardLocator(**meta["locator"])
        locator.load_state_dict(state["locator"])
        classifier = CropClassifier(**meta["classifier"])
        classifier.load_state_dict(state["classifier"])
    except (KeyError, TypeError, RuntimeError) as exc:
        raise InputError(f"{path} has damaged cnn weights ({type(exc).__name__})") from None
    locator = locator.to(memory_format=torch.channels_last).eval()  # see cnn_model.to_tensor
    classifier = classifier.to(memory_format=torch.channels_last).eval()
    return CnnDetector(landmark_ids, locator, classifier, meta, options)


def _check_landmarks(path: Path, trained: list[str], wanted: list[str]) -> None:
    if trained == wanted:
        return
    if sorted(trained) == sorted(wanted):
        raise InputError(
            f"{path} was trained for the same {len(wanted)} landmarks in another order; "
            "retrain with build-site on this site"
        )
    missing = [lm for lm in wanted if lm not in trained]
    extra = [lm for lm in trained if lm not in wanted]

    def some(ids):
        return ", ".join(ids[:5]) + (f" and {len(ids) - 5} more" if len(ids) > 5 else "")

    parts = [f"{path} was trained for {len(trained)} landmarks, the site has {len(wanted)}"]
    if missing:
        parts.append(f"not trained: {some(missing)}")
    if extra:
        parts.append(f"not in the site: {some(extra)}")
    raise InputError("; ".join(parts))


def _set_threads(threads) -> None:
    """Torch CPU threads: `threads`, else OMP_NUM_THREADS when the caller set it (parallel
    jobs: two-thread torch in two processes on two cores is several times slower than one
    thread each), else every core."""
    import torch

    if threads:
        torch.set_num_threads(int(threads))
    elif not os.environ.get("OMP_NUM_THREADS"):
        torch.set_num_threads(os.cpu_count() or 1)


class CnnDetector(TwoStageCnn):
    """The locator finds boxes, the crop classifier scores them (K landmarks + background);
    this one runs the torch networks (training, `engine=torch`)."""

    def __init__(self, landmark_ids, locator, classifier, meta: dict, options: dict):
        super().__init__(landmark_ids, meta, options)
        num_classes = classifier.hparams["num_classes"]
        if num_classes != self.num_classes:
            raise InputError(f"cnn weights have {num_classes} classes, expected {self.num_classes}")
        self.locator = locator
        self.classifier = classifier
        _set_threads(options.get("threads"))

    def locator_output(self, image_bgr: np.ndarray) -> np.ndarray:
        import torch

        from sweeploc_cli.vision.cnn_model import to_tensor

        with torch.inference_mode():
            return self.locator(to_tensor(image_bgr))[0].numpy()

    def classifier_probs(self, crops_bgr: np.ndarray) -> np.ndarray:
        import torch

        from sweeploc_cli.vision.cnn_model import to_tensor

        with torch.inference_mode():
            probs = torch.softmax(self.classifier(to_tensor(crops_bgr)), 1)
        return probs.numpy().astype(np.float32)
