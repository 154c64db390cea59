"""Sextant's image matching: a pivot's ROI against every landmark's benchmark photos.

Each benchmark photo is matched on its own (ratio test, then RANSAC verification); a landmark
scores the inlier count of its best benchmark, and landmarks are ranked by score. The
filter verifies with a similarity transform: motion-blurred ROIs keep only a handful of
matches, and 4 points consistent with a 2-point model are evidence where a homography
fits any 4. Matching photo by photo keeps Lowe's ratio test meaningful, and 3 x 55 small board
crops cost only milliseconds each.
"""

from __future__ import annotations

import numpy as np

from sweeploc_cli.baselines.features import Features, ratio_matches, verified_inliers


def rank_landmarks(
    query: Features, database, min_inliers: int, model: str = "homography"
) -> list[tuple[int, int]]:
    """[(landmark index, inliers)] of the landmarks with a verified match, best first."""
    best: dict[int, int] = {}
    if len(query) < 2:
        return []
    for i in np.flatnonzero(database.benchmark):
        train = database.features(int(i))
        matches = ratio_matches(query.descriptors, train.descriptors)
        inliers = verified_inliers(query.xy, train.xy, matches, min_inliers, model)
        if len(inliers):
            landmark = int(database.image_landmark[i])
            best[landmark] = max(best.get(landmark, 0), len(inliers))
    return sorted(best.items(), key=lambda item: (-item[1], item[0]))
