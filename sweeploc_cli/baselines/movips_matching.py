"""MoVIPS's image retrieval: the training photo most similar to the pivot frame, and the
size ratio of what they share.

1. Every query descriptor looks up its nearest neighbours among *all* training descriptors at
   once (one FLANN index) and votes for the photo of its nearest neighbour if that passes the
   ratio test against the nearest descriptor of another landmark.
2. The `verify_top` most-voted photos are matched one by one (Lowe's ratio test) and verified
   with a RANSAC homography; the photo with the most inliers wins.
3. The scale ratio comes from the inliers on one board: the annotated board of the winning
   photo that holds most of them (a survey photo often shows several boards; the distance we
   know is the one to the board the points are on), else all inliers and the photo's target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sweeploc_cli.baselines.benchmark_selection import landmark_ratio_test
from sweeploc_cli.baselines.features import Features, ratio_matches, scale_ratio, verified_inliers

BOX_MARGIN = 0.1  # a point this share of the box size outside it still counts as on the board


@dataclass
class Retrieval:
    image: int  # index of the training photo in the database
    votes: int
    inliers: int
    matches: int  # ratio-test matches before RANSAC
    landmark: int  # the board the inliers are on (site order)
    board_inliers: int
    raw_scale: float | None  # median |q_i - q_j| / |t_i - t_j| over that board's inlier pairs


def retrieve(
    query: Features,
    database,
    neighbours: int,
    ratio: float,
    verify_top: int,
    min_inliers: int,
) -> Retrieval | None:
    """The best verified training photo for the query frame's features, or None."""
    if len(query) < 4 or database.image_count == 0:
        return None
    index, rows = database.index()
    found, distances = index.knn(query.descriptors, neighbours)
    image_of = database.image_of_descriptor()
    valid = found >= 0
    neighbour_image = np.where(valid, image_of[rows[np.maximum(found, 0)]], -1)
    neighbour_landmark = np.where(
        valid, database.image_landmark[np.maximum(neighbour_image, 0)], -1
    )
    passed = landmark_ratio_test(distances, neighbour_landmark, ratio)
    votes = np.bincount(neighbour_image[passed, 0], minlength=database.image_count)
    ranked = [int(i) for i in np.lexsort((np.arange(len(votes)), -votes)) if votes[i] > 0]
    best = None
    for i in ranked[:verify_top]:
        train = database.features(i)
        matches = ratio_matches(query.descriptors, train.descriptors, ratio)
        inliers = verified_inliers(query.xy, train.xy, matches, min_inliers)
        if len(inliers) and (best is None or len(inliers) > len(best[1])):
            best = (i, inliers, len(matches))
    if best is None:
        return None
    i, inliers, match_count = best
    train = database.features(i)
    q_xy, t_xy = query.xy[inliers[:, 0]], train.xy[inliers[:, 1]]
    landmark, on_board = _board_of(database, i, t_xy)
    if on_board.sum() >= 3:
        q_xy, t_xy = q_xy[on_board], t_xy[on_board]
    return Retrieval(
        image=i,
        votes=int(votes[i]),
        inliers=len(inliers),
        matches=int(match_count),
        landmark=landmark,
        board_inliers=int(on_board.sum()),
        raw_scale=scale_ratio(q_xy, t_xy),
    )


def _board_of(database, image: int, train_xy: np.ndarray) -> tuple[int, np.ndarray]:
    """(landmark, mask of the points on it): the annotated board holding most points."""
    boxes, landmarks = database.boxes_of(image)
    target = int(database.image_landmark[image])
    best, best_mask = target, np.zeros(len(train_xy), bool)
    for (x, y, w, h), landmark in zip(boxes, landmarks, strict=True):
        mx, my = BOX_MARGIN * w, BOX_MARGIN * h
        inside = (
            (train_xy[:, 0] >= x - mx)
            & (train_xy[:, 0] <= x + w + mx)
            & (train_xy[:, 1] >= y - my)
            & (train_xy[:, 1] <= y + h + my)
        )
        if inside.sum() > best_mask.sum():
            best, best_mask = int(landmark), inside
    return best, best_mask
