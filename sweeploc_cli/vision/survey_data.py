"""Read a site survey (COCO boxes over photos of the landmarks) for training and indexing.

The layout is what `sweeploc survey` writes (docs/datasets.md#survey); a real venue supplies
its own photos in the same layout. Category names must be the site's landmark ids.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

import sweeploc_cli.models.opencv_logs  # noqa: F401 - OpenCV's own lines off stderr
from sweeploc_cli.errors import InputError
from sweeploc_cli.json_reader import parse_json, read_json_bytes


@dataclass
class SurveyImage:
    """One photo: boxes (n, 4) float32 xywh px, labels (n,) int64 landmark index (site order)."""

    path: Path
    width: int
    height: int
    boxes: np.ndarray
    labels: np.ndarray
    target: int | None = None  # the landmark the photo was aimed at, if recorded
    viewpoint: dict | None = None  # the surveyed camera pose, if recorded

    def read(self) -> np.ndarray:
        from sweeploc_cli.models.logos import too_many_pixels

        too_big = too_many_pixels(self.path)
        if too_big:
            raise InputError(f"survey photo: {too_big}")
        image = cv2.imread(str(self.path), cv2.IMREAD_COLOR)
        if image is None:
            raise InputError(f"survey photo {self.path} cannot be read as an image")
        return image


@dataclass
class SurveyData:
    folder: Path
    landmark_ids: list[str]
    images: list[SurveyImage] = field(default_factory=list)
    digest: str = ""

    @classmethod
    def load(cls, folder: str | Path, landmark_ids: list[str]) -> SurveyData:
        """Read folder/annotations.json; every problem is one InputError line."""
        folder = Path(folder)
        path = folder / "annotations.json"
        try:
            raw = read_json_bytes(path)
            coco = parse_json(raw)
        except FileNotFoundError:
            raise InputError(f"survey {folder} has no annotations.json") from None
        except (OSError, ValueError) as exc:
            raise InputError(f"survey annotations {path} cannot be read: {exc}") from None
        try:
            return cls._parse(folder, coco, landmark_ids, raw)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"survey annotations {path} are malformed ({exc!r})") from None

    @classmethod
    def _parse(cls, folder, coco, landmark_ids, raw) -> SurveyData:
        index = {lm: i for i, lm in enumerate(landmark_ids)}
        category = {}
        for cat in coco["categories"]:
            if cat["name"] not in index:
                raise InputError(f"survey category {cat['name']!r} is not a landmark of this site")
            category[int(cat["id"])] = index[cat["name"]]
        boxes: dict[int, list] = {}
        for ann in coco["annotations"]:
            x, y, w, h = (float(v) for v in ann["bbox"])
            if w > 0 and h > 0:
                boxes.setdefault(int(ann["image_id"]), []).append(
                    (x, y, w, h, category[int(ann["category_id"])])
                )
        digest = hashlib.sha256(raw)
        images = []
        for entry in coco["images"]:
            path = folder / entry["file_name"]
            if not path.is_file():
                raise InputError(f"survey photo {path} is listed but missing")
            digest.update(path.read_bytes())
            rows = boxes.get(int(entry["id"]), [])
            target = entry.get("target_landmark")
            images.append(
                SurveyImage(
                    path=path,
                    width=int(entry["width"]),
                    height=int(entry["height"]),
                    boxes=np.array([r[:4] for r in rows], np.float32).reshape(-1, 4),
                    labels=np.array([r[4] for r in rows], np.int64),
                    target=index.get(target) if target is not None else None,
                    viewpoint=entry.get("viewpoint"),
                )
            )
        if not images:
            raise InputError(f"survey {folder} has no photos")
        return cls(Path(folder), list(landmark_ids), images, digest.hexdigest())

    def split(self, holdout: float, seed: int = 0) -> tuple[list[SurveyImage], list[SurveyImage]]:
        """A seeded (train, held-out) split of the photos, for measuring a detector."""
        rng = np.random.default_rng(seed)
        order = rng.permutation(len(self.images))
        n_out = int(round(holdout * len(self.images)))
        held = {int(i) for i in order[:n_out]}
        train = [im for i, im in enumerate(self.images) if i not in held]
        return train, [im for i, im in enumerate(self.images) if i in held]
