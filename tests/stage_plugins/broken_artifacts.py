"""Stages that break the artifact contract in the ways a third-party stage might."""

import numpy as np

from sweeploc_cli.core import Artifact, Setting, Stage, hookimpl


class NoSuccessLocator(Stage):
    kind, name = "locate", "test-no-success"

    def run(self, ctx, upstream):
        return Artifact({"xy_m": [0.0, 0.0], "reason": None})


class WrongShapeTracker(Stage):
    kind, name = "track", "test-wrong-shape"
    settings = (Setting("rows", 3, "how many ROIs to make up", range=">=1"),)

    def run(self, ctx, upstream):
        k = len(upstream["detect"].data["landmarks"])
        rows = self.conf["rows"]
        return Artifact(
            {"landmarks": upstream["detect"].data["landmarks"]},
            {
                "sequence": np.zeros(rows, np.int32),
                "frame_index": np.zeros(rows, np.int32),
                "box_xywh": np.zeros((rows, 4), np.float32),
                "score": np.ones(rows, np.float32),
                "probs": np.zeros((rows, k), np.float32),  # K columns: the background is missing
            },
        )


class NotAnArtifact(Stage):
    kind, name = "filter", "test-dict"

    def run(self, ctx, upstream):
        return {"observations": []}


@hookimpl
def sweeploc_register_stages(register):
    for stage in (NoSuccessLocator, WrongShapeTracker, NotAnArtifact):
        register(stage)
