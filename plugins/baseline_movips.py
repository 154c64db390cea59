"""filter=movips and locate=movips: the paper's MoVIPS-like baseline (7.1; docs/baselines.md).

MoVIPS (Werner et al.) finds the geo-referenced training photo most similar to the user's
photo and, from how much larger or smaller the matched points are, the user's distance along
that photo's line of sight. Here the user's photo is one pivot key frame (the most centred
ROI, sweeploc_cli/baselines/pivots.py), matched whole against all 9-per-landmark training
photos; the compass is not used. Never a default: it is a comparison baseline.
"""

from __future__ import annotations

import logging

import numpy as np

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.core.settings import Setting
from sweeploc_cli.core.stage import NEVER_DEFAULT, Artifact, Stage
from sweeploc_cli.errors import InputError
from sweeploc_cli.geometry.triangulation import bearings_deg, wrap_deg
from sweeploc_cli.stagekit.filter_input import read_identify, resolve_direction
from sweeploc_cli.stagekit.floor import snap_to_accessible
from sweeploc_cli.stagekit.location_record import failure, location_result
from sweeploc_cli.stagekit.locator import Locator
from sweeploc_cli.stagekit.sightings import observations_of, usable_sightings

log = logging.getLogger(__name__)
DATABASE_SETTINGS = ("per_landmark", "seed")


class MovipsFilter(Stage):
    kind = "filter"
    name = "movips"
    version = 1
    description = "MoVIPS-like baseline: the training photo most like one centred pivot frame"
    uses = ("video", "site")
    preference = NEVER_DEFAULT
    settings = (
        Setting(
            "min_box_px", 0.0, "the pivot's ROI must be at least this tall and wide", range=">=0"
        ),
        Setting("max_features", 1000, "SIFT keypoints of the pivot frame", range=">=10"),
        Setting("neighbours", 4, "k-NN per descriptor in the vote", range=">=2"),
        Setting("ratio", 0.8, "ratio test, in the vote and in verification", range="0..1"),
        Setting("verify_top", 5, "the most-voted photos that are RANSAC-verified", range=">=1"),
        Setting(
            "min_inliers",
            8,
            "a verified photo has at least this many homography inliers",
            range=">=4",
        ),
        Setting(
            "per_landmark", 9, "database: training photos per landmark (paper 7.1)", range=">=1"
        ),
        Setting("seed", 0, "database: the random choice of training photos", range=">=0"),
    )

    def _database_overrides(self) -> dict:
        return {key: self.conf[key] for key in DATABASE_SETTINGS}

    def prepare(self, ctx) -> None:
        """Build the training-photo database now if it is missing (eval calls this once)."""
        from sweeploc_cli.baselines.image_database import ensure_database

        self._check_viewpoints(ctx)
        ensure_database("movips", ctx.site, ctx.build, self._database_overrides())

    def input_digests(self, ctx) -> dict:
        identity = self._check_viewpoints(ctx)
        return {"movips_database": identity.key}

    def _check_viewpoints(self, ctx):
        from sweeploc_cli.baselines.image_database import database_identity
        from sweeploc_cli.baselines.training_set import (
            no_viewpoints_message,
            survey_has_viewpoints,
        )

        identity = database_identity("movips", ctx.site, ctx.build, self._database_overrides())
        if not survey_has_viewpoints(identity.survey_folder):
            raise InputError(no_viewpoints_message(identity.survey_folder))
        return identity

    def run(self, ctx, upstream) -> Artifact:
        from sweeploc_cli.baselines.pivots import most_centred

        observations, eta, landmark_ids = read_identify(upstream)
        direction = resolve_direction(upstream["identify"].data, observations)
        pivot = most_centred(observations, float(self.conf["min_box_px"]))
        data = {
            "direction": direction,
            "method": "movips",
            "log_prob": None,
            "pivots": [] if pivot is None else [pivot],
            "unmatched": [],
            "observations": [],
        }
        if pivot is None:
            return Artifact(data=data)
        record = self._match(ctx, observations[pivot], pivot, eta, landmark_ids)
        if record is None:
            data["unmatched"] = [pivot]
        else:
            data["observations"] = [record]
        return Artifact(data=data)

    def _match(self, ctx, obs, n, eta, landmark_ids) -> dict | None:
        from sweeploc_cli.baselines.features import sift_features
        from sweeploc_cli.baselines.image_database import ensure_database
        from sweeploc_cli.baselines.movips_geometry import focal_corrected_scale
        from sweeploc_cli.baselines.movips_matching import retrieve

        database = ensure_database("movips", ctx.site, ctx.build, self._database_overrides())
        frame = next((f for _, _, f in ctx.frames([int(obs["key_frame"])])), None)
        if frame is None:
            return None
        query = sift_features(frame, int(self.conf["max_features"]))
        found = retrieve(
            query,
            database,
            int(self.conf["neighbours"]),
            float(self.conf["ratio"]),
            int(self.conf["verify_top"]),
            int(self.conf["min_inliers"]),
        )
        if found is None or found.raw_scale is None:
            log.info("filter=movips: no training photo matches key frame %s", obs["key_frame"])
            return None
        image = found.image
        scale = focal_corrected_scale(
            found.raw_scale, float(database.focal_px[image]), float(ctx.camera.focal_px)
        )
        best = int(np.argmax(eta[n])) if eta.shape[1] else 0
        return {
            "index": n,
            "landmark": database.landmark_ids[found.landmark],
            "confidence": found.inliers / max(found.matches, 1),
            "argmax": landmark_ids[best] if landmark_ids else None,
            "eta_max": float(eta[n, best]) if eta.shape[1] else 0.0,
            "repeat": False,
            "bearing_deg": float(obs["bearing_deg"]),
            "t_s": float(obs["t_s"]),
            "key_frame": int(obs["key_frame"]),
            "sequence": int(obs["sequence"]),
            "image_id": int(database.image_id[image]),
            "image_file": str(database.image_file[image]),
            "image_landmark": database.landmark_ids[int(database.image_landmark[image])],
            "votes": found.votes,
            "inliers": found.inliers,
            "board_inliers": found.board_inliers,
            "scale_ratio": scale,
            "viewpoint_xy_m": [float(v) for v in database.viewpoint_xy[image]],
        }


class MovipsLocator(Locator):
    name = "movips"
    version = 2  # 2: states its regions and low_confidence
    description = "MoVIPS-like baseline: distance along the matched photo's line of sight"
    preference = NEVER_DEFAULT
    settings = ()

    def run(self, ctx, upstream) -> Artifact:
        method = (getattr(upstream.get("filter"), "data", None) or {}).get("method")
        if method != "movips":
            raise InputError(f"locate=movips needs filter=movips upstream, not filter {method!r}")
        return Artifact(data=self.locate(ctx.site, ctx.build, observations_of(upstream)))

    def locate(self, site, build, observations: list[dict], prior=None, source="the video") -> dict:
        from sweeploc_cli.baselines.movips_geometry import position_from_scale

        sightings = usable_sightings(observations, build)
        if not len(sightings):
            return failure(self.name, "no training photo matched the pivot frame", sightings)
        obs = next(o for o in observations if o.get("landmark") == sightings.ids[0])
        try:
            viewpoint = [float(v) for v in obs["viewpoint_xy_m"]]
            scale = float(obs["scale_ratio"])
        except (KeyError, TypeError, ValueError):
            raise InputError(
                "locate=movips: the observation lacks viewpoint_xy_m/scale_ratio"
            ) from None
        solved = position_from_scale(sightings.xy[0], viewpoint, scale)
        if solved is None:
            return failure(self.name, "the matched photo gives no usable distance", sightings)
        xy, d_train, d_query = solved
        estimate, moved = snap_to_accessible(site, xy)
        if moved:
            log.info("locate=movips: estimate moved onto the accessible floor")
        residual = wrap_deg(sightings.bearing_deg - bearings_deg(estimate, sightings.xy))
        result = location_result(
            self.name, sightings, estimate, None, residual, np.ones(1, bool), None, []
        )
        result["distance_m"] = {"train": round(d_train, 4), "query": round(d_query, 4)}
        return result


@hookimpl
def sweeploc_register_stages(register):
    register(MovipsFilter)
    register(MovipsLocator)
