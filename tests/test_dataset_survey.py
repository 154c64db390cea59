import json

import cv2
import numpy as np
from helpers import TINY_SITE, run_cli


def test_make_dataset_writes_queries_with_truth(tmp_path):
    out = tmp_path / "D"
    res = run_cli(
        "make-dataset",
        TINY_SITE,
        "--queries",
        "3",
        "--seed",
        "5",
        "--out",
        out,
        "--size",
        "160x120",
        "--duration-s",
        "1",
        "--pedestrians",
        "1",
    )
    assert res.returncode == 0, res.stderr
    dataset = json.loads((out / "dataset.json").read_text())
    assert dataset["schema"] == "sweeploc.dataset" and len(dataset["queries"]) == 3
    positions = []
    for q in dataset["queries"]:
        folder = out / q["path"]
        truth = json.loads((folder / "truth.json").read_text())
        assert truth["position_xy_m"] == q["position_xy_m"]
        assert (folder / "video.mp4").stat().st_size > 0
        assert (folder / "compass.csv").read_text().startswith("t_s,heading_deg\n")
        positions.append(q["position_xy_m"])
    # Spread out, not clustered: farthest-point sampling keeps queries apart.
    p = np.array(positions)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(3, 1)]
    assert d.min() > 2.0


def test_survey_writes_photos_with_coco_boxes(tmp_path):
    out = tmp_path / "S"
    res = run_cli(
        "survey", TINY_SITE, "--per-landmark", "3", "--size", "320x240", "--out", out, "--json"
    )
    assert res.returncode == 0, res.stderr
    coco = json.loads((out / "annotations.json").read_text())
    assert len(coco["images"]) == 12 and len(coco["categories"]) == 4
    by_image = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    targets_boxed = 0
    for image in coco["images"]:
        photo = cv2.imread(str(out / image["file_name"]))
        assert photo.shape == (240, 320, 3)
        assert set(image["viewpoint"]) >= {"xy_m", "heading_deg", "pitch_deg", "camera_height_m"}
        cats = {
            coco["categories"][a["category_id"] - 1]["name"] for a in by_image.get(image["id"], [])
        }
        targets_boxed += image["target_landmark"] in cats
        for a in by_image.get(image["id"], []):
            x, y, w, h = a["bbox"]
            assert 0 <= x and 0 <= y and x + w <= 320 and y + h <= 240
    # The photo is taken of its target: nearly always it is in the picture (people may hide it).
    assert targets_boxed >= 10


def test_survey_is_the_same_from_one_process_or_two(tmp_path):
    """Each photo has its own random stream (issue 18), so a pool renders the same survey."""
    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.sim.survey import survey_site

    site = load_site(TINY_SITE)
    one = survey_site(site, tmp_path / "one", 2, 7, (96, 72), jobs=1)
    two = survey_site(load_site(TINY_SITE), tmp_path / "two", 2, 7, (96, 72), jobs=2)
    assert one == two and len(one["images"]) == 8
    for image in one["images"]:
        name = image["file_name"]
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()
    # Photo k of a landmark does not depend on how many photos per landmark were asked for.
    fewer = survey_site(load_site(TINY_SITE), tmp_path / "fewer", 1, 7, (96, 72), jobs=1)
    firsts = [i["viewpoint"] for i in one["images"] if i["file_name"].endswith("_00.jpg")]
    assert [i["viewpoint"] for i in fewer["images"]] == firsts
