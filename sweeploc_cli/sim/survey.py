"""The offline site survey: photos of every board from places that can see it, with COCO boxes.

This is what a surveyor does in a real venue (paper 7.1: ~15 photos per landmark) and what
`build-site` trains on; each photo's viewpoint is recorded for the MoVIPS-like baseline.
"""

from __future__ import annotations

import os
from concurrent.futures import as_completed
from pathlib import Path

import cv2
import numpy as np

from sweeploc_cli.core.files import staged_output, write_json_atomic
from sweeploc_cli.geometry.camera import Intrinsics
from sweeploc_cli.paths import safe_file_name
from sweeploc_cli.sim.clip import strip_for_poses
from sweeploc_cli.sim.frames import FrameMaker, random_photometry
from sweeploc_cli.sim.pedestrians import spawn_pedestrians
from sweeploc_cli.sim.scene import scene_for
from sweeploc_cli.sim.truth import Pose, candidate_boards, visible_boards

MIN_VISIBLE_FRACTION = 0.25
MIN_BOX_SIDE_PX = 6
COCO_SCHEMA = "sweeploc.survey"
# 2: every photo has its own random stream, so photos render in parallel (issue 18).
SURVEY_RENDERER_VERSION = 2
PARALLEL_MIN_PHOTOS = 600  # below this, starting worker processes (a scene each) costs more


def _viewpoint(site, scene, index, rng):
    """A standing point that sees board `index` from a random distance and angle."""
    geometry = site.geometry
    signs = scene.signs
    for attempt in range(400):
        wide = attempt > 200  # relax towards any point that sees the board
        distance = float(np.exp(rng.uniform(np.log(1.5), np.log(22.0 if wide else 14.0))))
        angle = np.radians(rng.uniform(-70, 70) if wide else rng.uniform(-55, 55))
        f = signs.facing[index]
        direction = np.array(
            [
                f[0] * np.cos(angle) + f[1] * np.sin(angle),
                -f[0] * np.sin(angle) + f[1] * np.cos(angle),
            ]
        )
        xy = signs.centre[index] + distance * direction
        if not geometry.is_accessible(xy):
            continue
        if site.accessible_area.boundary.distance(_point(xy)) < 0.3:
            continue
        if geometry.line_of_sight(xy, signs.centre[index]):
            return xy
    return None


def _point(xy):
    import shapely

    return shapely.Point(xy)


def survey_site(
    site,
    out_dir: Path,
    per_landmark: int = 15,
    seed: int = 0,
    size=None,
    progress=None,
    jobs: int | None = None,
) -> dict:
    """Render the survey into out_dir (images/ and annotations.json); return the COCO dict.

    Each photo draws from its own random stream (`photo_rng`), so `jobs` processes render
    the same survey as one; jobs=None uses every core for a survey big enough to repay
    starting them.
    """
    size = size or (site.camera.width_px, site.camera.height_px)
    size = (int(size[0]), int(size[1]))
    n_landmarks = len(site.landmarks)
    if jobs is None:
        many = n_landmarks * per_landmark >= PARALLEL_MIN_PHOTOS
        jobs = (os.cpu_count() or 1) if many else 1
    jobs = max(1, min(int(jobs), n_landmarks))
    photos: dict[int, list[dict | None]] = {}
    with staged_output(out_dir) as stage:
        (stage / "images").mkdir()

        def keep(index: int, rendered: list[dict | None]) -> None:
            # JPEGs are written as they arrive; the boxes wait to be numbered in order.
            for k, photo in enumerate(rendered):
                if photo is not None:
                    (stage / _file_name(site, index, k)).write_bytes(photo.pop("jpeg"))
            photos[index] = rendered
            if progress:
                progress(per_landmark)

        if jobs == 1:
            scene = scene_for(site)
            for index in range(n_landmarks):
                keep(index, landmark_photos(site, scene, index, per_landmark, seed, size))
        else:
            from sweeploc_cli.core.executors import local_pool

            folder = Path(site.folder)
            with local_pool(jobs, 1) as pool:
                pending = {
                    pool.submit(_render_in_worker, folder, i, per_landmark, seed, size): i
                    for i in range(n_landmarks)
                }
                for future in as_completed(pending):
                    keep(pending[future], future.result())
        coco = _coco(site, photos, size, seed, per_landmark)
        write_json_atomic(stage / "annotations.json", coco)
    return coco


def photo_rng(seed: int, index: int, k: int) -> np.random.Generator:
    """Photo k of landmark `index`: its own stream, the same whichever process renders it."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index, k)))


def landmark_photos(site, scene, index, per_landmark, seed, size) -> list[dict | None]:
    """Landmark `index`'s photos: per k, the JPEG bytes, boxes and viewpoint, or None when no
    standing point was found."""
    K = Intrinsics(size[0], size[1], site.camera.hfov_deg)
    photos: list[dict | None] = []
    for k in range(per_landmark):
        rng = photo_rng(seed, index, k)
        xy = _viewpoint(site, scene, index, rng)
        if xy is None:
            photos.append(None)
            continue
        record = _photo(site, scene, K, index, xy, rng)
        ok, jpeg = cv2.imencode(".jpg", record.pop("image"), [cv2.IMWRITE_JPEG_QUALITY, 92])
        if not ok:
            raise RuntimeError("OpenCV could not encode a survey photo as JPEG")
        photos.append({"jpeg": jpeg.tobytes(), **record})
    return photos


_WORKER_SITES: dict[str, tuple] = {}


def _render_in_worker(folder: Path, index, per_landmark, seed, size) -> list[dict | None]:
    """landmark_photos in a pool process, which loads the site and its scene once."""
    from sweeploc_cli.models.site import load_site

    key = str(folder)
    if key not in _WORKER_SITES:
        site = load_site(folder)
        _WORKER_SITES[key] = (site, scene_for(site))
    site, scene = _WORKER_SITES[key]
    return landmark_photos(site, scene, index, per_landmark, seed, size)


def _file_name(site, index: int, k: int) -> str:
    # ids a/b and a_b must not share a file (issue 12, finding 9)
    return f"images/{safe_file_name(site.landmarks[index].id)}_{k:02d}.jpg"


def _coco(site, photos: dict[int, list[dict | None]], size, seed: int, per_landmark: int) -> dict:
    images, annotations = [], []
    for index in range(len(site.landmarks)):
        for k, photo in enumerate(photos[index]):
            if photo is None:
                continue
            image_id = len(images) + 1
            images.append(
                {
                    "id": image_id,
                    "file_name": _file_name(site, index, k),
                    "width": size[0],
                    "height": size[1],
                    **photo["meta"],
                }
            )
            for box in photo["boxes"]:
                x, y, w, h = box["box_xywh"]
                annotations.append(
                    {
                        "id": len(annotations) + 1,
                        "image_id": image_id,
                        "category_id": site.landmark_index(box["landmark"]) + 1,
                        "bbox": [x, y, w, h],
                        "area": round(w * h, 1),
                        "iscrowd": 0,
                        "visible_fraction": box["visible_fraction"],
                    }
                )
    return {
        "info": {
            "description": f"SweepLoc simulated survey of {site.name}",
            "schema": COCO_SCHEMA,
            "schema_version": 1,
            "renderer_version": SURVEY_RENDERER_VERSION,
            "seed": seed,
            "per_landmark": per_landmark,
        },
        "images": images,
        "annotations": annotations,
        "categories": [
            {"id": i + 1, "name": lm.id, "supercategory": "landmark", "display_name": lm.name}
            for i, lm in enumerate(site.landmarks)
        ],
    }


def _photo(site, scene, K, index, xy, rng) -> dict:
    signs = scene.signs
    height = float(rng.uniform(1.3, 1.7))
    rel = signs.centre[index] - xy
    bearing = np.degrees(np.arctan2(rel[0], rel[1]))
    elevation = np.degrees(np.arctan2(signs.elevation[index] - height, np.linalg.norm(rel)))
    half_fov = K.hfov_deg / 2
    pose = Pose(
        t_s=0.0,
        heading_deg=float(bearing + rng.normal(0, 0.25 * half_fov)),
        pitch_deg=float(elevation + rng.normal(0, 3.0)),
        roll_deg=float(rng.normal(0, 3.0)),
        centre=(float(xy[0]), float(xy[1]), height),
    )
    maker = FrameMaker(scene, K, random_photometry(rng), rng)
    people = spawn_pedestrians(site.geometry, xy, int(rng.integers(0, 3)), 1.0, rng)
    # Hand-held stills: mostly sharp, sometimes shaken.
    blur = float(abs(rng.normal(0, 3.0)))
    strip = strip_for_poses(scene, maker, [pose], np.array([blur]))
    image = maker.render(strip, pose, 0.0, people, blur, 1.0)
    boxes = [
        b
        for b in visible_boards(scene, K, pose, candidate_boards(scene, xy), people)
        if b["visible_fraction"] >= MIN_VISIBLE_FRACTION
        and min(b["box_xywh"][2:]) >= MIN_BOX_SIDE_PX
    ]
    meta = {
        "target_landmark": site.landmarks[index].id,
        "viewpoint": {
            "xy_m": [round(float(v), 4) for v in xy],
            "camera_height_m": round(height, 4),
            "heading_deg": round(pose.heading_deg % 360, 4),
            "pitch_deg": round(pose.pitch_deg, 4),
            "roll_deg": round(pose.roll_deg, 4),
            "hfov_deg": K.hfov_deg,
        },
    }
    return {"image": image, "boxes": boxes, "meta": meta}
