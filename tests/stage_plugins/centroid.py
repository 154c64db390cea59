"""locate=test-centroid: the mean position of the identified landmarks (old-style settings)."""

import numpy as np

from sweeploc_cli.core import Artifact, Stage, hookimpl


class CentroidLocator(Stage):
    kind, name, version = "locate", "test-centroid", 1
    description = "mean position of the identified landmarks (a throwaway plugin)"
    uses = ("site",)
    default_conf = {"scale": 1.0}  # the older contract: plain default_conf, still accepted

    def run(self, ctx, upstream):
        ids = [o["landmark"] for o in upstream["filter"].data["observations"]]
        xy = np.array([ctx.build.landmark_xy[ctx.build.index_of(i)] for i in ids])
        centre = (xy.mean(axis=0) * self.conf["scale"]).tolist()
        return Artifact({"success": True, "reason": None, "xy_m": centre, "landmarks": []})


@hookimpl
def sweeploc_register_stages(register):
    register(CentroidLocator)
