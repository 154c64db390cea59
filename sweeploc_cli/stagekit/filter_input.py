"""What every filter stage shares: reading the identify artifact and writing the sequence.

Third-party filters import these from here, as the built-in hmm and argmax filters do.
"""

from __future__ import annotations

import math

import numpy as np

from sweeploc_cli.errors import InputError
from sweeploc_cli.models.hmm import DIRECTIONS, sweep_direction


def read_identify(upstream) -> tuple[list[dict], np.ndarray, list[str]]:
    """(observations, eta (N, K), landmark ids of eta's columns) from the identify artifact."""
    artifact = upstream.get("identify")
    if artifact is None:
        raise InputError("the filter stage needs the output of the identify stage")
    observations = list(artifact.data.get("observations") or [])
    landmark_ids = [str(i) for i in artifact.data.get("landmarks") or []]
    eta = artifact.arrays.get("eta")
    if eta is None:
        eta = np.zeros((0, len(landmark_ids)))
    eta = np.asarray(eta, float)
    if eta.size == 0 and not observations:
        return [], np.zeros((0, len(landmark_ids))), landmark_ids
    if eta.shape != (len(observations), len(landmark_ids)):
        raise InputError(
            f"identify: eta has shape {eta.shape}, expected ({len(observations)} observations, "
            f"{len(landmark_ids)} landmarks)"
        )
    if not np.all(np.isfinite(eta)) or np.any(eta < 0):
        raise InputError("identify: eta must hold finite, non-negative probabilities")
    for n, obs in enumerate(observations):
        for key in ("bearing_deg", "t_s"):
            if not _is_finite_number(obs.get(key)):
                raise InputError(f"identify: observation {n} has no finite {key}")
    return observations, eta, landmark_ids


def _is_finite_number(value) -> bool:
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def resolve_direction(identify_data: dict, observations: list[dict]) -> str:
    """The sweep direction identify found from the compass, else the trend of the bearings."""
    direction = identify_data.get("direction")
    if direction is not None:
        if direction not in DIRECTIONS:
            raise InputError(f"identify: direction must be 'cw' or 'ccw', not {direction!r}")
        return direction
    return sweep_direction([float(obs["bearing_deg"]) for obs in observations])


def landmark_sequence(observations, eta, landmark_ids, path, confidence) -> list[dict]:
    """The filter output records: chosen landmark, its confidence, and what identify said.

    `repeat` marks a landmark equal to the previous one (a fragmented track): locate should
    use it once, since two bearings to one landmark do not intersect anywhere useful.
    """
    records = []
    for n, obs in enumerate(observations):
        best = int(np.argmax(eta[n]))
        chosen = landmark_ids[int(path[n])]
        records.append(
            {
                "index": n,
                "landmark": chosen,
                "confidence": float(confidence[n]),
                "argmax": landmark_ids[best],
                "eta_max": float(eta[n, best]),
                "repeat": n > 0 and chosen == records[-1]["landmark"],
                "bearing_deg": float(obs["bearing_deg"]),
                "t_s": float(obs["t_s"]),
                "turn_rate_deg_per_s": float(obs.get("turn_rate_deg_per_s", 0.0)),
                "key_frame": int(obs["key_frame"]),
                "sequence": int(obs["sequence"]),
            }
        )
    return records


def eta_in_build_order(eta, identify_ids, build_ids) -> np.ndarray:
    """eta's columns reordered to the site build's landmark order (they must be the same set)."""
    if identify_ids == build_ids:
        return eta
    if sorted(identify_ids) != sorted(build_ids) or len(set(build_ids)) != len(build_ids):
        raise InputError(
            "identify's landmarks do not match the site build's; rebuild the site or rerun identify"
        )
    column = {lm: i for i, lm in enumerate(identify_ids)}
    return eta[:, [column[lm] for lm in build_ids]]
