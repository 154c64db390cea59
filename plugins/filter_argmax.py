"""filter=argmax: each key frame keeps its most probable landmark (the paper's "w/o Seq-Id")."""

from __future__ import annotations

import logging

import numpy as np

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.core.stage import Artifact, Stage
from sweeploc_cli.stagekit.filter_input import landmark_sequence, read_identify, resolve_direction

log = logging.getLogger(__name__)


class ArgmaxFilter(Stage):
    kind = "filter"
    name = "argmax"
    version = 2  # 2: passes identify's turn rate on
    description = "Most probable landmark per key frame, no sequence model (w/o Seq-Id)"
    uses = ()
    settings = ()

    def run(self, ctx, upstream):
        observations, eta, landmark_ids = read_identify(upstream)
        direction = resolve_direction(upstream["identify"].data, observations)
        path = np.argmax(eta, axis=1) if len(observations) else np.zeros(0, np.int64)
        confidence = eta[np.arange(len(path)), path]
        records = landmark_sequence(observations, eta, landmark_ids, path, confidence)
        return Artifact(
            data={
                "direction": direction,
                "method": "argmax",
                "log_prob": None,
                "observations": records,
            }
        )


@hookimpl
def sweeploc_register_stages(register):
    register(ArgmaxFilter)
