"""The compass's error during one sweep, as the locators fit it: a bias, and optionally a drift,
a heading-dependent error and a clock offset, each with a zero-mean Gaussian prior.

error(t, heading, w) = b + d (t - t_ref) + a sin(heading) + c cos(heading) + w s

- b: the bias at t_ref, the middle of the sightings (indoor fields, calibration left-overs).
- d: a fused heading's drift (it follows the gyro between magnetometer corrections).
- a, c: the phone's own magnetic residual (hard iron left after calibration), once per turn.
- s: how far the heading log's clock is off the video's (s), times w, the turn rate (deg/s)
  at the reading: a browser's or an app's start latency, a fusion filter's lag. A steady turn
  makes it a constant, which b absorbs; a hand sweep speeds up and slows down, and there the
  offset bends the bearings.

A prior std of 0 leaves its terms out. The terms are linear, so a locator's least squares
takes `design(...)` as their Jacobian and `scales(sigma)` as the weights of their priors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CompassPriors:
    bias_deg: float
    drift_deg_per_s: float = 0.0
    heading_deg: float = 0.0
    time_offset_s: float = 0.0

    @property
    def stds(self) -> list[float]:
        """Each term's prior std, in the terms' order."""
        stds = [self.bias_deg]
        if self.drift_deg_per_s > 0:
            stds.append(self.drift_deg_per_s)
        if self.heading_deg > 0:
            stds += [self.heading_deg] * 2
        if self.time_offset_s > 0:
            stds.append(self.time_offset_s)
        return stds

    @property
    def count(self) -> int:
        return len(self.stds)

    def design(self, dt_s, bearing_deg, turn_rate_deg_per_s=0.0) -> np.ndarray:
        """(N, count): the terms' coefficients for readings dt_s from t_ref at bearing_deg,
        taken while turning at turn_rate_deg_per_s."""
        dt = np.asarray(dt_s, float).reshape(-1)
        columns = [np.ones_like(dt)]
        if self.drift_deg_per_s > 0:
            columns.append(dt)
        if self.heading_deg > 0:
            rad = np.radians(np.asarray(bearing_deg, float).reshape(-1))
            columns += [np.sin(rad), np.cos(rad)]
        if self.time_offset_s > 0:
            columns.append(np.broadcast_to(np.asarray(turn_rate_deg_per_s, float), dt.shape))
        return np.stack(columns, axis=1)

    def scales(self, sigma_deg: float) -> np.ndarray:
        """(count,) sigma / each term's prior std: the weight of its prior's residual."""
        return sigma_deg / np.array(self.stds, float)


@dataclass(frozen=True)
class CompassModel:
    """Fitted terms (bias first, then drift and sine/cosine when the priors have them)."""

    terms: np.ndarray
    t_ref_s: float
    priors: CompassPriors

    @classmethod
    def bias_only(cls, bias_deg: float, t_ref_s: float, priors: CompassPriors) -> CompassModel:
        terms = np.zeros(priors.count)
        terms[0] = bias_deg
        return cls(terms, t_ref_s, priors)

    @property
    def bias_deg(self) -> float:
        return float(self.terms[0])

    def at(self, t_s, bearing_deg, turn_rate_deg_per_s=0.0) -> np.ndarray:
        """The error (deg) of readings taken at t_s while facing bearing_deg, turning at
        turn_rate_deg_per_s."""
        dt = np.asarray(t_s, float) - self.t_ref_s
        return self.priors.design(dt, bearing_deg, turn_rate_deg_per_s) @ self.terms

    def record(self) -> dict:
        """location.json's `compass_model`."""
        p, terms = self.priors, list(self.terms[1:])
        drift = terms.pop(0) if p.drift_deg_per_s > 0 else None
        sine, cosine = (terms.pop(0), terms.pop(0)) if p.heading_deg > 0 else (None, None)
        offset = terms.pop(0) if p.time_offset_s > 0 else None
        return {
            "bias_deg": self.bias_deg,
            "t_ref_s": self.t_ref_s,
            "drift_deg_per_s": drift,
            "heading_sin_deg": sine,
            "heading_cos_deg": cosine,
            "time_offset_s": offset,
        }


def reference_time(t_s: np.ndarray) -> float:
    """The middle of the sightings' times: the bias is the compass's error there."""
    t_s = np.asarray(t_s, float)
    return 0.5 * (float(t_s.min()) + float(t_s.max())) if t_s.size else 0.0
