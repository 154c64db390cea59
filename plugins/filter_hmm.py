"""filter=hmm: the landmark sequence that best fits both eta and the floor plan (paper 5).

Viterbi over an HMM whose states are the site's landmarks: pi from the optional prior position
(eq. 18), transitions from the simulated sweeps of build-site in the sweep's direction (eq. 13-14),
soft emissions from eta (eq. 16-17). Forward-backward gives each choice's confidence.
"""

from __future__ import annotations

import logging

import numpy as np

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.core.settings import Setting
from sweeploc_cli.core.stage import Artifact, Stage
from sweeploc_cli.errors import InputError
from sweeploc_cli.models.hmm import (
    RepeatSteps,
    forward_backward,
    initial_distribution,
    log_emission,
    viterbi,
)
from sweeploc_cli.stagekit.filter_input import (
    eta_in_build_order,
    landmark_sequence,
    read_identify,
    resolve_direction,
)

log = logging.getLogger(__name__)


class HmmFilter(Stage):
    kind = "filter"
    name = "hmm"
    preference = 10  # the default
    version = 2  # 2: passes identify's turn rate on
    description = "Landmark sequence by HMM + Viterbi over the site's simulated sweeps (eq. 8-18)"
    uses = ("site", "prior")
    settings = (
        Setting(
            "smoothing",
            1.0,
            "Pseudo-count added to every simulated transition count (Laplace). With the default "
            "16,000 sweeps a row holds ~3,000 counts (food plaza), so a step the simulation never "
            "produced (a spurious detection, a landmark the floor plan thinks is hidden) keeps "
            "~3e-4 of the row: possible, but only chosen when eta insists on it.",
            range=">0",
        ),
        Setting(
            "eta_floor",
            1e-3,
            "Lowest eta a landmark keeps before the emission log: a wrong-but-plausible landmark "
            "must stay reachable for the sequence model to correct a mis-identification.",
            range="0..0.999",
        ),
        Setting(
            "repeat_probability",
            0.5,
            "Simulated sweeps meet each landmark once, so A has no self-transitions. A track that "
            "fragments gives the same landmark twice in a row at nearly the same bearing; without "
            "help Viterbi would relabel one fragment as some neighbour, and locate would then "
            "triangulate with a wrong landmark. So where two consecutive key frames are within "
            "repeat_max_gap_deg of each other, the step repeats the landmark with probability "
            "repeat_probability (0.5: no preference, eta decides); farther apart, a repeat is as "
            "unlikely as any unseen step, since one landmark cannot be at two bearings.",
            range="0..0.999",
        ),
        Setting("repeat_max_gap_deg", 10.0, range=">=0"),
    )

    def run(self, ctx, upstream):
        conf = self._checked_conf()
        build = ctx.build
        if build is None:
            raise InputError("filter=hmm needs the site build: run `sweeploc build-site` first")
        observations, eta, landmark_ids = read_identify(upstream)
        direction = resolve_direction(upstream["identify"].data, observations)
        k = len(build.landmark_ids)
        if not observations:
            return _result(direction, None, [], np.zeros((0, k)))
        eta = eta_in_build_order(eta, landmark_ids, list(build.landmark_ids))
        landmark_ids = list(build.landmark_ids)

        allowed = None
        if ctx.prior is not None:
            allowed = build.visible_near(ctx.prior.x, ctx.prior.y, ctx.prior.radius_m)
        with np.errstate(divide="ignore"):
            log_pi = np.log(initial_distribution(k, allowed))
        log_a = _step_transitions(
            build.transitions(direction, conf["smoothing"]),
            np.array([float(obs["bearing_deg"]) for obs in observations]),
            conf["repeat_probability"],
            conf["repeat_max_gap_deg"],
        )
        log_b = log_emission(eta, floor=conf["eta_floor"])
        path, log_prob = viterbi(log_pi, log_a, log_b)
        posterior = forward_backward(log_pi, log_a, log_b)
        confidence = posterior[np.arange(len(path)), path]
        records = landmark_sequence(observations, eta, landmark_ids, path, confidence)
        changed = sum(r["landmark"] != r["argmax"] for r in records)
        log.info(
            "hmm (%s): %d key frames, %d relabelled from argmax", direction, len(path), changed
        )
        return _result(direction, log_prob if np.isfinite(log_prob) else None, records, posterior)

    def _checked_conf(self) -> dict:
        conf = {key: self.conf[key] for key in self.default_conf}
        for key in conf:
            try:
                conf[key] = float(conf[key])
            except (TypeError, ValueError):
                raise InputError(f"filter.{key} must be a number, not {conf[key]!r}") from None
        if not np.isfinite(conf["smoothing"]) or conf["smoothing"] <= 0:
            raise InputError("filter.smoothing must be > 0, so unseen transitions stay possible")
        if not 0 <= conf["eta_floor"] < 1:
            raise InputError("filter.eta_floor must be in [0, 1)")
        if not 0 <= conf["repeat_probability"] < 1:
            raise InputError("filter.repeat_probability must be in [0, 1)")
        if not conf["repeat_max_gap_deg"] >= 0:
            raise InputError("filter.repeat_max_gap_deg must be >= 0")
        return conf


def _step_transitions(a, bearings_deg, repeat_probability, repeat_max_gap_deg) -> RepeatSteps:
    """A per step, mixed with the identity where a repeat is plausible."""
    gaps = np.abs(np.mod(np.diff(bearings_deg) + 180.0, 360.0) - 180.0)
    return RepeatSteps(a, np.where(gaps <= repeat_max_gap_deg, repeat_probability, 0.0))


def _result(direction, log_prob, records, posterior) -> Artifact:
    return Artifact(
        data={
            "direction": direction,
            "method": "hmm",
            "log_prob": None if log_prob is None else float(log_prob),
            "observations": records,
        },
        arrays={"posterior": np.asarray(posterior, float)},
    )


@hookimpl
def sweeploc_register_stages(register):
    register(HmmFilter)
