"""The landmark-detector contract shared by detect, track and identify (paper 4.1, 4.3).

A detector belongs to one site: it scores image regions over that site's K landmarks plus a
background class. Each detector family (cnn, sift) is a module with

    DETECTOR_VERSION: int            bump when built files or outputs change
    DEFAULT_PARAMS: dict             build parameters (enter the cache key)
    build(site, survey, out_dir, params, progress) -> dict
        train or index from the SurveyData into the empty folder out_dir; returns metrics
        (e.g. training loss, held-out accuracy) for detector.json
    load(folder, landmark_ids, options) -> LandmarkDetector
        options: run-time settings from the detect stage's conf (may be empty)

listed in FAMILIES so that build-site can find it without importing torch for sift.
"""

from __future__ import annotations

import importlib
import importlib.util
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from typing import Protocol

import numpy as np

FAMILIES = {
    "cnn": "sweeploc_cli.vision.cnn_detector",
    "sift": "sweeploc_cli.vision.sift_detector",
}


# What building a family needs beyond the runtime install (`pip install 'sweeploc[train]'`).
BUILD_REQUIRES = {"cnn": "torch"}


def build_unavailable(name: str) -> str | None:
    """Why family `name` cannot be built in this install, or None when it can."""
    module = BUILD_REQUIRES.get(name)
    if module is None or importlib.util.find_spec(module) is not None:
        return None
    return (
        f"building the {name} detector needs {module}, which this install lacks; "
        "install it with: pip install 'sweeploc[train]'"
    )


def family(name: str):
    """The module of detector family `name` (imported on first use: torch is slow to load)."""
    if name not in FAMILIES:
        raise KeyError(f"unknown detector {name!r}; choose from {', '.join(FAMILIES)}")
    return importlib.import_module(FAMILIES[name])


class LandmarkDetector(ABC):
    """Finds and scores landmark boards in BGR frames for one site's K landmarks.

    Boxes are (x, y, w, h) pixels of the frame given (top-left corner and size). Probability
    rows have K + 1 columns in `landmark_ids` order, the last being background, and sum to 1.
    """

    name: str = "detector"

    def __init__(self, landmark_ids: list[str]):
        self.landmark_ids = list(landmark_ids)

    @property
    def num_classes(self) -> int:
        """K + 1."""
        return len(self.landmark_ids) + 1

    @abstractmethod
    def detect(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """All candidate boards: boxes (D, 4) float32 and probs (D, K+1) float32.

        No confidence threshold is applied here: the detect stage applies delta to
        1 - background probability.
        """

    @abstractmethod
    def classify(self, frame_bgr: np.ndarray, boxes_xywh: np.ndarray) -> np.ndarray:
        """Probabilities (B, K+1) float32 for the given boxes, without running detection."""

    def pixels_needed(self, boxes_xywh: np.ndarray) -> np.ndarray | None:
        """The image regions (B, 4) x0, y0, x1, y1 that `classify` reads for these boxes, or
        None when it may read anywhere (then a caller holding only part of the frame must
        decode it whole)."""
        return None

    def classify_batch(
        self, frames_and_boxes: Iterable[tuple[np.ndarray, np.ndarray]]
    ) -> list[np.ndarray]:
        """`classify` over many frames, one result per (frame, boxes) in order. A detector
        with a network scores them together (one batch is cheaper than many small ones);
        each frame is used as it arrives and need not be kept."""
        return [self.classify(frame, boxes) for frame, boxes in frames_and_boxes]


class BuildProgress(Protocol):
    """What a detector build reports to (a rich progress bar in the CLI)."""

    def task(self, description: str, total: int) -> Callable[..., None]:
        """Start a task; the returned advance(n=1, info="") moves it on and shows info."""


class NullProgress:
    """A BuildProgress that shows nothing (tests, library use)."""

    def task(self, description: str, total: int) -> Callable[..., None]:
        return lambda n=1, info="": None


def empty_detections(num_classes: int) -> tuple[np.ndarray, np.ndarray]:
    """No boxes, in the shapes detect() returns."""
    return np.zeros((0, 4), np.float32), np.zeros((0, num_classes), np.float32)
