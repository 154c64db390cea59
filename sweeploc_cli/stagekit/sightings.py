"""A locate stage's input: the usable landmarks of one query, from the filter's observations.

Known landmarks only, repeated sightings of one landmark merged (confidence-weighted).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from sweeploc_cli.errors import InputError
from sweeploc_cli.geometry.triangulation import merge_repeated

log = logging.getLogger(__name__)


@dataclass
class Sightings:
    """The usable landmarks of one query, one entry per landmark (first-seen order)."""

    ids: list[str]
    index: np.ndarray  # (N,) index into the site build's landmark order
    xy: np.ndarray  # (N, 2) landmark positions, m
    bearing_deg: np.ndarray  # (N,) observed bearings (merged), compass error included
    confidence: np.ndarray  # (N,) highest confidence among the landmark's sightings
    t_s: np.ndarray  # (N,) time of the landmark's most confident sighting
    # (N,) the compass's turn rate (deg/s) then: a video-compass time offset's error per second
    turn_rate_deg_per_s: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)

    def subset(self, keep) -> Sightings:
        """The sightings selected by a boolean mask or an index array."""
        keep = np.arange(len(self.ids))[np.asarray(keep)]
        return Sightings(
            [self.ids[k] for k in keep],
            self.index[keep],
            self.xy[keep],
            self.bearing_deg[keep],
            self.confidence[keep],
            self.t_s[keep],
            self.turn_rate_deg_per_s[keep],
        )


def observations_of(upstream: dict) -> list[dict]:
    """The filter stage's observation list (a clear error when the upstream lacks it)."""
    try:
        observations = upstream["filter"].data["observations"]
    except (KeyError, AttributeError, TypeError):
        raise InputError("the locate stage needs the filter artifact's 'observations'") from None
    if not isinstance(observations, list):
        raise InputError("filter 'observations' must be a list")
    return observations


def usable_sightings(observations: list[dict], build) -> Sightings:
    """Known landmarks of `observations`, repeated sightings merged (confidence-weighted).

    An unknown landmark id is skipped with a warning; a malformed observation is an error.
    """
    if build is None:
        raise InputError("locating needs the site build; run `sweeploc build-site SITE` first")
    position = {landmark: k for k, landmark in enumerate(build.landmark_ids)}
    ids, bearings, confidences, times, rates = [], [], [], [], []
    for n, obs in enumerate(observations):
        landmark, bearing, conf, t, rate = _parse_observation(obs, n)
        if landmark not in position:
            log.warning("observation %d: unknown landmark %r, skipped", n, landmark)
            continue
        ids.append(landmark)
        bearings.append(bearing)
        confidences.append(conf)
        times.append(t)
        rates.append(rate)
    confidences = np.array(confidences, float)
    unique, group, merged = merge_repeated(ids, np.array(bearings, float), confidences)
    best_conf = np.full(len(unique), -1.0)
    best_t, best_rate = np.zeros(len(unique)), np.zeros(len(unique))
    for g, conf, t, rate in zip(group, confidences, times, rates, strict=True):
        if conf > best_conf[g]:
            best_conf[g], best_t[g], best_rate[g] = conf, t, rate
    index = np.array([position[landmark] for landmark in unique], dtype=int)
    return Sightings(
        ids=unique,
        index=index,
        xy=np.asarray(build.landmark_xy, float)[index].reshape(-1, 2),
        bearing_deg=merged,
        confidence=np.maximum(best_conf, 0.0),
        t_s=best_t,
        turn_rate_deg_per_s=best_rate,
    )


def _parse_observation(obs, n: int) -> tuple[str, float, float, float, float]:
    if not isinstance(obs, dict):
        raise InputError(f"observation {n} must be an object, got {type(obs).__name__}")
    landmark = obs.get("landmark")
    if not isinstance(landmark, str):
        raise InputError(f"observation {n}: 'landmark' must be a string id, got {landmark!r}")
    values = []
    # An older identify (or a hand-written list) has no turn rate: then no time-offset term.
    keys = (("bearing_deg", None), ("confidence", 1.0), ("t_s", 0.0), ("turn_rate_deg_per_s", 0.0))
    for key, default in keys:
        value = obs.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"observation {n}: {key!r} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise InputError(f"observation {n}: {key!r} must be finite, got {value!r}")
        values.append(float(value))
    bearing, conf, t, rate = values
    if not 0.0 <= conf <= 1.0:
        raise InputError(f"observation {n}: 'confidence' must be within [0, 1], got {conf}")
    return landmark, bearing, conf, t, rate
