"""filter=sextant and locate=sextant: the paper's Sextant-like baseline (7.1; docs/baselines.md).

Sextant (Gao et al.) locates a user from three photos of nearby landmarks: image matching
against 3 benchmark photos per landmark proposes the top 3 landmarks of each photo, the user
confirms the right one, and the relative angles between the three triangulate the position.
Here the three photos are three pivot key frames of the sweep (sweeploc_cli/baselines/
pivots.py), the user's confirmation comes from truth.json (`confirm=truth`) or is skipped
(`confirm=top1`), and the angles are identify's bearings (their differences only, so a
constant compass bias cancels). Never a default: it is a comparison baseline.
"""

from __future__ import annotations

import logging

import numpy as np

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.core.settings import Setting
from sweeploc_cli.core.stage import NEVER_DEFAULT, Artifact, Stage
from sweeploc_cli.errors import InputError
from sweeploc_cli.geometry.triangulation import bearings_deg, crb_position_covariance, wrap_deg
from sweeploc_cli.stagekit.filter_input import read_identify, resolve_direction
from sweeploc_cli.stagekit.floor import snap_to_accessible
from sweeploc_cli.stagekit.location_record import crb_or_none, failure, location_result
from sweeploc_cli.stagekit.locator import Locator

log = logging.getLogger(__name__)
DATABASE_SETTINGS = ("per_landmark", "benchmarks", "seed")


class SextantFilter(Stage):
    kind = "filter"
    name = "sextant"
    version = 1
    description = "Sextant-like baseline: 3 centred pivots matched by SIFT, top 3 confirmed"
    uses = ("video", "site")
    preference = NEVER_DEFAULT
    settings = (
        Setting(
            "confirm", "truth", 'or "top1": no user, the best match is taken', range="truth|top1"
        ),
        Setting("truth", None, "confirm=truth: path of truth.json; default: beside the video"),
        Setting(
            "max_offset_deg",
            8.0,
            "a pivot's ROI is at most this far off the optical axis",
            range=">=0",
        ),
        Setting(
            "min_box_px", 12.0, "... and at least this tall and wide (working-size px)", range=">=0"
        ),
        Setting(
            "min_separation_deg",
            10.0,
            "the three pivots' bearings are pairwise this far apart",
            range=">=0",
        ),
        Setting(
            "roi_margin", 0.25, "the ROI is grown by this share of its size per side", range=">=0"
        ),
        Setting(
            "roi_min_height_px",
            64.0,
            "small ROIs are upscaled to this height for SIFT",
            range=">=1",
        ),
        Setting("max_features", 500, "SIFT keypoints per pivot ROI", range=">=10"),
        Setting(
            "sift_contrast",
            0.01,
            "SIFT's contrast threshold on the ROI: motion blur lowers contrast, and 0.01 instead "
            "of OpenCV's 0.04 raised top-1 on the dev clips from 18% to 22%.",
            range=">0",
        ),
        Setting(
            "min_inliers",
            5,
            "A benchmark photo matches with at least this many inliers of a RANSAC similarity (2 "
            "points define it). Dev clips: 4 -> 50% of matched pivots right, 8/20 located; 5 -> "
            "70%, 6/20 located, mean error 18 m instead of 29; 6 -> 76%, 2/20.",
            range=">=3",
        ),
        Setting(
            "retakes",
            3,
            "A photo that matches nothing is retaken at the next best pivot, at most this often (a"
            " user whose photo finds no landmark photographs another one).",
            range=">=0",
        ),
        Setting(
            "per_landmark", 9, "database: training photos per landmark (paper 7.1)", range=">=1"
        ),
        Setting("benchmarks", 3, "database: benchmark photos kept per landmark", range=">=1"),
        Setting("seed", 0, "database: the random choice of training photos", range=">=0"),
    )

    def _database_overrides(self) -> dict:
        return {key: self.conf[key] for key in DATABASE_SETTINGS}

    def reads_clip_truth(self) -> bool:
        return self._confirm() == "truth" and self.conf["truth"] is None

    def _confirm(self) -> str:
        if self.conf["confirm"] not in ("truth", "top1"):
            raise InputError("filter.confirm must be 'truth' or 'top1'")
        return self.conf["confirm"]

    def prepare(self, ctx) -> None:
        """Build the benchmark database now if it is missing (eval calls this once)."""
        from sweeploc_cli.baselines.image_database import ensure_database

        ensure_database("sextant", ctx.site, ctx.build, self._database_overrides())

    def input_digests(self, ctx) -> dict:
        from sweeploc_cli.baselines.confirmation import truth_digest, truth_path
        from sweeploc_cli.baselines.image_database import database_identity

        identity = database_identity("sextant", ctx.site, ctx.build, self._database_overrides())
        digests = {"sextant_database": identity.key}
        if self._confirm() == "truth":
            path = truth_path(self.conf["truth"], ctx.beside_query("truth.json"), "filter")
            digests["truth"] = truth_digest(path, "filter")
        return digests

    def run(self, ctx, upstream) -> Artifact:
        from sweeploc_cli.baselines.pivots import centred_candidates, pivots_with_retakes

        confirm = self._confirm()
        observations, eta, landmark_ids = read_identify(upstream)
        direction = resolve_direction(upstream["identify"].data, observations)
        candidates = centred_candidates(
            observations, float(self.conf["max_offset_deg"]), float(self.conf["min_box_px"])
        )
        truth = self._truth(ctx) if confirm == "truth" and candidates else None
        match = self._matcher(ctx, observations, candidates)
        pivots, ranked, unmatched = pivots_with_retakes(
            candidates,
            [observations[n]["bearing_deg"] for n in candidates],
            [_box_area(observations[n]) for n in candidates],
            float(self.conf["min_separation_deg"]),
            match,
            int(self.conf["retakes"]),
        )
        records = []
        for n in pivots:
            top3 = ranked[n][:3]
            record = _record(observations[n], n, eta, landmark_ids, top3)
            if truth is not None:
                self._apply_confirmation(ctx, record, truth)
            records.append(record)
        log.info(
            "filter=sextant: %d pivots matched, %d photos matched nothing (%d candidates)",
            len(records),
            len(unmatched),
            len(candidates),
        )
        return Artifact(
            data={
                "direction": direction,
                "method": "sextant",
                "log_prob": None,
                "confirm": confirm,
                "pivots": pivots,
                "candidates": len(candidates),
                "unmatched": unmatched,
                "observations": records,
            }
        )

    def _truth(self, ctx) -> dict:
        from sweeploc_cli.baselines.confirmation import read_truth, truth_path

        path = truth_path(self.conf["truth"], ctx.beside_query("truth.json"), "filter")
        frame_count = ctx.video.info.frame_count if ctx.video is not None else None
        return read_truth(path, frame_count, "filter")

    def _matcher(self, ctx, observations, candidates):
        """match(n) -> [[landmark id, inliers], ...] best first, for candidate observation n."""
        from sweeploc_cli.baselines.features import crop_features
        from sweeploc_cli.baselines.image_database import ensure_database
        from sweeploc_cli.baselines.sextant_matching import rank_landmarks

        if not candidates:
            return lambda n: []
        database = ensure_database("sextant", ctx.site, ctx.build, self._database_overrides())
        # One pass over the video for every candidate's key frame: retakes need no re-reading.
        wanted = sorted({int(observations[n]["key_frame"]) for n in candidates})
        frames = {index: frame for index, _, frame in ctx.frames(wanted)}

        def match(n: int) -> list:
            obs = observations[n]
            frame = frames.get(int(obs["key_frame"]))
            if frame is None:
                return []
            query = crop_features(
                frame,
                obs["box_xywh"],
                float(self.conf["roi_margin"]),
                float(self.conf["roi_min_height_px"]),
                int(self.conf["max_features"]),
                float(self.conf["sift_contrast"]),
            )
            ranked = rank_landmarks(
                query, database, int(self.conf["min_inliers"]), model="similarity"
            )
            return [[database.landmark_ids[k], int(score)] for k, score in ranked]

        return match

    def _apply_confirmation(self, ctx, record, truth) -> None:
        """The user picks the true board if it is among the top 3; else the top 1 stands."""
        from sweeploc_cli.baselines.confirmation import board_at

        x, y, w, h = record["box_xywh"]
        width = ctx.camera.width if ctx.camera is not None else truth["camera"]["size_px"][0]
        true_board = board_at(truth, record["key_frame"], (x + w / 2, y + h / 2), width)
        record["true_landmark"] = true_board
        ids = [entry[0] for entry in record["top3"]]
        if true_board in ids:
            rank = ids.index(true_board)
            record["landmark"] = true_board
            record["confidence"] = 1.0
            record["confirmed"] = True
            record["confirmed_rank"] = rank + 1


def _record(obs: dict, n: int, eta, landmark_ids, top3: list) -> dict:
    """A filter record for pivot n: the top match, what identify said, and the top 3."""
    best = int(np.argmax(eta[n])) if eta.shape[1] else 0
    return {
        "index": n,
        "landmark": top3[0][0],
        "confidence": _share(top3, 0),
        "argmax": landmark_ids[best] if landmark_ids else None,
        "eta_max": float(eta[n, best]) if eta.shape[1] else 0.0,
        "repeat": False,
        "bearing_deg": float(obs["bearing_deg"]),
        "t_s": float(obs["t_s"]),
        "key_frame": int(obs["key_frame"]),
        "sequence": int(obs["sequence"]),
        "box_xywh": [float(v) for v in obs["box_xywh"]],
        "offset_deg": float(obs.get("offset_deg", 0.0)),
        "top3": top3,
        "confirmed": False,
    }


def _box_area(observation: dict) -> float:
    box = observation.get("box_xywh") or [0, 0, 0, 0]
    return float(box[2]) * float(box[3])


def _share(top3: list, k: int) -> float:
    """The k-th match's share of the top-3 inliers: how clearly it won."""
    total = sum(score for _, score in top3)
    return float(top3[k][1]) / total if total > 0 else 0.0


class SextantLocator(Locator):
    name = "sextant"
    version = 2  # 2: states its regions and low_confidence
    description = "Sextant-like baseline: three-object triangulation from relative bearings"
    preference = NEVER_DEFAULT
    settings = (
        Setting(
            "sigma_deg", 4.0, "per-bearing noise, for the reported CRB and covariance", range=">0"
        ),
        Setting("bias_prior_deg", 10.0, "compass bias std, for the reported CRB", range=">0"),
        Setting(
            "min_separation_deg",
            10.0,
            "with more than 3 landmarks: how the three are chosen",
            range=">=0",
        ),
    )

    def landmarks_needed(self) -> int:
        return 3

    def locate(self, site, build, observations: list[dict], prior=None, source="the video") -> dict:
        if not observations:  # say why in Sextant's terms, not "no landmark recognised"
            return failure(self.name, "no pivot photo matched a landmark's benchmark photos")
        return super().locate(site, build, observations, prior, source)

    def solve(self, site, build, sightings, prior) -> dict:
        from sweeploc_cli.baselines.pivots import spread_triple
        from sweeploc_cli.baselines.three_object import three_object_position

        if len(sightings) > 3:  # another filter's output: the best-spread three
            keep = spread_triple(
                sightings.bearing_deg, sightings.confidence, float(self.conf["min_separation_deg"])
            )
            if len(keep) < 3:
                return failure(self.name, "no three landmarks are far enough apart", sightings)
            sightings = sightings.subset(keep)
        xy = three_object_position(sightings.xy, sightings.bearing_deg)
        if xy is None:
            return failure(
                self.name,
                "the three landmarks do not determine a position (the user is on the circle "
                "through them or in line with them)",
                sightings,
            )
        estimate, moved = snap_to_accessible(site, xy)
        if moved:
            log.info("locate=sextant: estimate moved onto the accessible floor")
        sigma, bias_prior = float(self.conf["sigma_deg"]), float(self.conf["bias_prior_deg"])
        errors = wrap_deg(sightings.bearing_deg - bearings_deg(estimate, sightings.xy))
        bias = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(errors))))))
        return location_result(
            self.name,
            sightings,
            estimate,
            crb_position_covariance(estimate, sightings.xy, sigma, bias_prior),
            wrap_deg(errors - bias),
            np.ones(len(sightings), bool),
            crb_or_none(estimate, sightings, sigma, bias_prior),
            [],
            compass_bias_deg=bias,
            compass_errors_deg=errors,
        )


@hookimpl
def sweeploc_register_stages(register):
    register(SextantFilter)
    register(SextantLocator)
