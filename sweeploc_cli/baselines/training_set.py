"""What goes into a baseline database: the training photos, their features, their metadata.

`image_database.py` decides when to build and where the result lives; this module computes
it: the seeded choice of training photos per landmark, SIFT per photo (the target board's box
for Sextant, the whole photo for MoVIPS), the arrays saved in the NPZ, and Sextant's
benchmark selection.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sweeploc_cli.baselines.features import Features, crop_features, sift_features
from sweeploc_cli.json_reader import read_json_file

SELECTION_NEIGHBOURS = 16  # k-NN per descriptor when scoring photos against each other


def no_viewpoints_message(survey_folder) -> str:
    return (
        f"survey {survey_folder} lacks camera viewpoints (images[].viewpoint.xy_m); "
        "the MoVIPS-like baseline needs geo-tagged survey photos"
    )


def survey_has_viewpoints(survey_folder) -> bool:
    """Whether every photo of the survey's annotations.json records its viewpoint."""
    try:
        coco = read_json_file(Path(survey_folder) / "annotations.json")
        return all(viewpoint_xy(entry.get("viewpoint")) for entry in coco["images"])
    except (OSError, ValueError, KeyError, TypeError):
        return False


def training_photos(survey, per_landmark: int, seed: int) -> list[tuple[int, object, np.ndarray]]:
    """(landmark index, photo, target box xywh) for `per_landmark` random photos per landmark.

    A photo belongs to the landmark it was aimed at (the survey's target_landmark) or, when
    that is not recorded, to its largest annotated board; it needs that board's box.
    """
    rng = np.random.default_rng(seed)
    by_landmark: dict[int, list[tuple[object, np.ndarray]]] = {}
    for photo in survey.images:
        if not len(photo.labels):
            continue
        target = photo.target
        if target is None:
            areas = photo.boxes[:, 2] * photo.boxes[:, 3]
            target = int(photo.labels[int(np.argmax(areas))])
        rows = np.flatnonzero(photo.labels == target)
        if not len(rows):
            continue
        box = photo.boxes[rows[np.argmax(photo.boxes[rows, 2] * photo.boxes[rows, 3])]]
        by_landmark.setdefault(int(target), []).append((photo, box))
    chosen = []
    for k in range(len(survey.landmark_ids)):
        candidates = by_landmark.get(k, [])
        if not candidates:
            continue
        take = min(per_landmark, len(candidates))
        for i in sorted(rng.choice(len(candidates), take, replace=False)):
            chosen.append((k, *candidates[int(i)]))
    return chosen


def photo_features(name: str, params: dict, photo, box) -> Features:
    image = photo.read()
    if name == "sextant":
        return crop_features(
            image,
            box,
            float(params["box_margin"]),
            float(params["min_height_px"]),
            int(params["max_features"]),
            float(params["contrast"]),
        )
    return sift_features(image, int(params["max_features"]))


def viewpoint_xy(viewpoint) -> list | None:
    if not isinstance(viewpoint, dict):
        return None
    xy = viewpoint.get("xy_m")
    if not isinstance(xy, (list, tuple)) or len(xy) != 2:
        return None
    try:
        values = [float(v) for v in xy]
    except (TypeError, ValueError):
        return None
    return values if all(np.isfinite(values)) else None


def stack_arrays(photos, features, landmarks, site, survey_folder: Path) -> dict[str, np.ndarray]:
    coco_ids = _coco_ids(survey_folder)
    files = [Path(p.path).relative_to(survey_folder).as_posix() for _, p, _ in photos]
    counts = np.array([len(f) for f in features], np.int64)
    start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    focal, viewpoints, box_image, box_xywh, box_landmark = [], [], [], [], []
    for i, (_, photo, _) in enumerate(photos):
        hfov = (photo.viewpoint or {}).get("hfov_deg") or site.camera.hfov_deg
        focal.append((photo.width / 2) / np.tan(np.radians(float(hfov)) / 2))
        viewpoints.append(viewpoint_xy(photo.viewpoint) or [np.nan, np.nan])
        box_image.extend([i] * len(photo.labels))
        box_xywh.extend(photo.boxes.tolist())
        box_landmark.extend(photo.labels.tolist())
    return {
        "descriptors": np.concatenate([f.descriptors for f in features]).astype(np.uint8),
        "keypoints_xy": np.concatenate([f.xy for f in features]).astype(np.float32),
        "image_start": start,
        "image_landmark": landmarks,
        "image_id": np.array([coco_ids.get(f, -1) for f in files], np.int32),
        "image_file": np.array(files),
        "focal_px": np.array(focal, np.float32),
        "viewpoint_xy": np.array(viewpoints, np.float64).reshape(-1, 2),
        "box_image": np.array(box_image, np.int32),
        "box_xywh": np.array(box_xywh, np.float32).reshape(-1, 4),
        "box_landmark": np.array(box_landmark, np.int32),
    }


def _coco_ids(survey_folder) -> dict[str, int]:
    """{file_name: COCO image id} (SurveyData keeps the photos but not their ids)."""
    coco = read_json_file(Path(survey_folder) / "annotations.json")
    return {str(entry["file_name"]): int(entry["id"]) for entry in coco["images"]}


def sextant_benchmarks(arrays: dict, landmarks: np.ndarray, params: dict) -> np.ndarray:
    from sweeploc_cli.baselines.benchmark_selection import select_benchmarks, similarity_matrix
    from sweeploc_cli.baselines.descriptor_index import DescriptorIndex

    descriptors = arrays["descriptors"]
    image_of = np.repeat(np.arange(len(landmarks)), np.diff(arrays["image_start"]))
    index = DescriptorIndex(descriptors)
    neighbours, distances = index.knn(descriptors, SELECTION_NEIGHBOURS + 1)
    # A photo is compared with the others only: drop neighbours from its own photo.
    own = (neighbours >= 0) & (image_of[np.maximum(neighbours, 0)] == image_of[:, None])
    neighbours, distances = _compact(
        np.where(own, -1, neighbours), np.where(own, np.inf, distances)
    )
    similarity = similarity_matrix(image_of, landmarks, neighbours, distances, params["ratio"])
    return select_benchmarks(similarity, landmarks, int(params["benchmarks"]))


def _compact(neighbours: np.ndarray, distances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each row sorted by distance with the dropped (-1, inf) entries moved to the end."""
    order = np.argsort(distances, axis=1, kind="stable")
    return np.take_along_axis(neighbours, order, 1), np.take_along_axis(distances, order, 1)
