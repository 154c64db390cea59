"""The paper's evaluation metrics (7.1), per query and summed over a variant's queries.

A metric the query's truth cannot support (no landmark sequence, no per-frame boxes) is None
for that query and is left out of the variant's mean; a variant with no such query gets null.
"""

from __future__ import annotations

import math

import numpy as np

from sweeploc_cli.geometry.regions import region_d2

# A key frame's ROI names a landmark if its centre lies in that landmark's truth box grown by
# this share of the box on each side: detector boxes are a little looser than the truth's.
KEY_BOX_GROW = 0.25
# T of paper 7.1 counts the landmarks a detector could find: seen at least this large and
# this unhidden in some frame (a 5 px board far away is in view, but nobody could name it).
RECALL_MIN_BOX_PX = 12.0
RECALL_MIN_VISIBLE = 0.5


RECALL_DISTANCES_M = (0.25, 0.5, 1.0, 5.0)
# The stated coverages eval checks the reported covariance against: the truth should fall in
# the 68% (about 1 sigma) and the 95% regions of that share of the localized queries.
COVERAGE_LEVELS = (0.68, 0.95)
# Errors above these (m) that a locator reported as confident are counted (issue 17).
CONFIDENT_ERROR_M = (5.0, 10.0)
# The stated coverages of the reliability plot (stated against observed).
RELIABILITY_LEVELS = tuple(round(0.05 * k, 2) for k in range(1, 20)) + (0.99,)


def mahalanobis2(estimate, truth_xy, covariance) -> float | None:
    """The squared Mahalanobis distance of the error under the reported 2x2 covariance (m2),
    or None without a usable (positive definite) covariance. The truth lies inside the
    region of stated coverage p exactly when this is at most chi2_2(p) = -2 ln(1 - p)."""
    if estimate is None or covariance is None:
        return None
    cov = np.asarray(covariance, float)
    if cov.shape != (2, 2) or not np.all(np.isfinite(cov)):
        return None
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        return None
    error = np.subtract(estimate, truth_xy)
    return float(error @ np.linalg.solve(cov, error))


def chi2_2(p: float) -> float:
    """The p-quantile of chi-square with 2 degrees of freedom (a 2-D Gaussian's regions)."""
    return region_d2(p)


def coverage(
    distances2: list[float], dofs: list[float | None] | None = None, levels=COVERAGE_LEVELS
) -> dict[str, float | None]:
    """{"68": share, ...}: the share of the queries whose truth lies in each stated region;
    dofs: each query's regions' degrees of freedom (None: Gaussian, as without `dofs`)."""
    d2 = np.asarray(distances2, float)
    dofs = dofs if dofs is not None else [None] * len(d2)
    inside = {p: [d <= region_d2(p, dof) for d, dof in zip(d2, dofs, strict=True)] for p in levels}
    return {f"{100 * p:g}": _round(np.mean(inside[p])) if len(d2) else None for p in levels}


def lcs_length(a: list, b: list) -> int:
    """Length of the longest common subsequence (dynamic programming, O(len a * len b))."""
    previous = [0] * (len(b) + 1)
    for x in a:
        current = [0]
        for j, y in enumerate(b):
            current.append(previous[j] + 1 if x == y else max(previous[j + 1], current[j]))
        previous = current
    return previous[-1]


def identification_accuracy(true_sequence: list, found: list) -> float | None:
    """|LCS(s, s_hat)| / |s| (paper 7.1); None when the true sequence is empty or unknown."""
    if not true_sequence:
        return None
    return lcs_length(list(true_sequence), list(found)) / len(true_sequence)


def landmarks_in_video(
    frames: list[dict], scale: float = 1.0, min_box_px: float = RECALL_MIN_BOX_PX
) -> set[str]:
    """T_i of paper 7.1: landmarks shown large and unhidden enough to be found in some frame.

    scale: working pixels per truth pixel (videos over 1024 px are shrunk as they are read).
    """
    return {
        board["landmark"]
        for frame in frames
        for board in frame.get("landmarks", ())
        if min(board["box_xywh"][2:]) * scale >= min_box_px
        and board.get("visible_fraction", 1.0) >= RECALL_MIN_VISIBLE
    }


def keyframe_hits(observations: list[dict], frames: list[dict], scale: float = 1.0) -> set[str]:
    """tp_i of paper 7.1: the landmarks whose truth box holds some key frame's ROI centre."""
    by_index = {frame["index"]: frame for frame in frames}
    found = set()
    for obs in observations:
        frame = by_index.get(obs["key_frame"])
        if frame is None:
            continue
        x, y, w, h = (v / scale for v in obs["box_xywh"])
        cx, cy = x + w / 2, y + h / 2
        for board in frame.get("landmarks", ()):
            bx, by, bw, bh = board["box_xywh"]
            gx, gy = KEY_BOX_GROW * bw, KEY_BOX_GROW * bh
            if bx - gx <= cx <= bx + bw + gx and by - gy <= cy <= by + bh + gy:
                found.add(board["landmark"])
                break
    return found


def keyframe_precision_recall(
    observations: list[dict], frames: list[dict] | None, scale: float = 1.0
) -> tuple[float | None, float | None]:
    """(tp / N, tp / T) for one query (paper 7.1); None where the truth or N or T is empty.

    Each landmark counts once in tp, so two key frames on one board (a split track) count as
    one hit and one miss for precision.
    """
    if frames is None:
        return None, None
    hits = keyframe_hits(observations, frames, scale)
    in_video = landmarks_in_video(frames, scale)
    precision = len(hits) / len(observations) if observations else None
    # a far board named below 12 px is a hit for precision, but T does not count it
    recall = len(hits & in_video) / len(in_video) if in_video else None
    return precision, recall


def position_error_m(estimate, truth_xy) -> float | None:
    if estimate is None:
        return None
    return math.dist(estimate, truth_xy)


def summarise(rows: list[dict]) -> dict:
    """One variant's metrics over its per-query rows (see `query_row` in runner.py)."""
    ran = [r for r in rows if r.get("error") is None]
    errors = np.array([r["error_m"] for r in ran if r["success"]], float)
    ratios = [r["error_m"] / r["crb_m"] for r in ran if r["success"] and r.get("crb_m")]
    used = [r["landmarks_used"] for r in ran if r["success"]]
    covered = [r for r in ran if r["success"] and r.get("mahalanobis2") is not None]
    localized = [r for r in ran if r["success"]]
    stage_s: dict[str, list[float]] = {}
    for r in ran:
        for kind, seconds in r["stage_s"].items():
            stage_s.setdefault(kind, []).append(seconds)

    def pct(q: float) -> float | None:
        return _round(np.percentile(errors, q)) if len(errors) else None

    return {
        "queries": len(ran),
        "failed_queries": len(rows) - len(ran),
        "localized": len(errors),
        "mean_error_m": _round(errors.mean()) if len(errors) else None,
        "median_error_m": pct(50),
        "p80_error_m": pct(80),
        "p90_error_m": pct(90),
        "success_rate": _round(len(errors) / len(ran)) if ran else None,
        # Recall at distance, as visual localization benchmarks report it: the share of the
        # queries (not localized ones count as misses) within each distance of the truth.
        "within_m": {
            f"{d:g}": _round(float(np.sum(errors <= d)) / len(ran)) if ran else None
            for d in RECALL_DISTANCES_M
        },
        "identification_accuracy": _mean(ran, "identification"),
        "keyframe_precision": _mean(ran, "keyframe_precision"),
        "keyframe_recall": _mean(ran, "keyframe_recall"),
        "landmarks_used_mean": _round(np.mean(used)) if used else None,
        "error_to_crb_mean": _round(np.mean(ratios)) if ratios else None,
        # Is the reported uncertainty honest: the truth inside the 68% and 95% regions of the
        # covariance, over the localized queries that report one.
        "coverage": coverage(
            [r["mahalanobis2"] for r in covered], [r.get("region_dof") for r in covered]
        ),
        "coverage_queries": len(covered),
        # Gross errors the locator did not mark low_confidence: what a user would trust wrongly.
        "confident_errors_over_m": {
            f"{d:g}": sum(
                1
                for r in ran
                if r["success"] and r["error_m"] > d and r.get("low_confidence") is False
            )
            for d in CONFIDENT_ERROR_M
        },  # fmt: skip
        "low_confidence_share": _round(np.mean([bool(r.get("low_confidence")) for r in localized]))
        if localized
        else None,
        "stage_median_s": {k: _round(np.median(v)) for k, v in stage_s.items()},
        **_level_accuracy(ran),
    }


def _level_accuracy(ran: list[dict]) -> dict:
    """A site with several levels: how often the level kept is the query's, over the
    localized queries (what a user is told) and over all that say their level."""
    judged = [r for r in ran if r.get("level_correct") is not None]
    if not judged:
        return {}
    localized = [r for r in judged if r["success"]]
    own = [
        r["level_runs"][r["true_level"]]
        for r in judged
        if r["true_level"] in r.get("level_runs", {})
    ]
    own_errors = [run["error_m"] for run in own if run["success"]]
    return {
        "level_accuracy": _round(np.mean([r["level_correct"] for r in localized]))
        if localized
        else None,
        "level_accuracy_all": _round(np.mean([r["level_correct"] for r in judged])),
        "level_confidence_mean": _mean(localized, "level_confidence"),
        # The same queries with their level given (--level): what choosing the level costs.
        "true_level_success_rate": _round(len(own_errors) / len(own)) if own else None,
        "true_level_median_error_m": _round(np.median(own_errors)) if own_errors else None,
    }


def _mean(rows: list[dict], key: str) -> float | None:
    values = [r[key] for r in rows if r.get(key) is not None]
    return _round(np.mean(values)) if values else None


def _round(value, decimals: int = 4) -> float:
    return round(float(value), decimals)


def error_cdf(errors) -> tuple[np.ndarray, np.ndarray]:
    """(sorted errors, cumulative share of queries): the curves of the paper's Fig. 13-14."""
    x = np.sort(np.asarray(errors, float))
    return x, np.arange(1, len(x) + 1) / max(len(x), 1)
