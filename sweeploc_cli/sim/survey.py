"""The offline site survey: photos of every board from places that can see it, with COCO boxes.

This is what a surveyor does in a real venue (paper 7.1: ~15 photos per landmark) and what
`build-site` trains on; each photo's viewpoint is recorded for the MoVIPS-like baseline.
"""

from __future__ import annotations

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
    site, out_dir: Path, per_landmark: int = 15, seed: int = 0, size=None, progress=None
) -> dict:
    """Render the survey into out_dir (images/ and annotations.json); return the COCO dict."""
    scene = scene_for(site)
    size = size or (site.camera.width_px, site.camera.height_px)
    K = Intrinsics(int(size[0]), int(size[1]), site.camera.hfov_deg)
    rng = np.random.default_rng(seed)
    images, annotations = [], []
    with staged_output(out_dir) as stage:
        (stage / "images").mkdir()
        for index, landmark in enumerate(site.landmarks):
            for k in range(per_landmark):
                xy = _viewpoint(site, scene, index, rng)
                if xy is None:
                    if progress:
                        progress(1)
                    continue
                record = _photo(site, scene, K, index, xy, rng)
                # ids a/b and a_b must not share a file (issue 12, finding 9)
                name = f"images/{safe_file_name(landmark.id)}_{k:02d}.jpg"
                cv2.imwrite(str(stage / name), record.pop("image"), [cv2.IMWRITE_JPEG_QUALITY, 92])
                image_id = len(images) + 1
                images.append(
                    {
                        "id": image_id,
                        "file_name": name,
                        "width": K.width,
                        "height": K.height,
                        **record.pop("meta"),
                    }
                )
                for box in record["boxes"]:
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
                if progress:
                    progress(1)
        coco = {
            "info": {
                "description": f"SweepLoc simulated survey of {site.name}",
                "schema": COCO_SCHEMA,
                "schema_version": 1,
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
        write_json_atomic(stage / "annotations.json", coco)
    return coco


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
