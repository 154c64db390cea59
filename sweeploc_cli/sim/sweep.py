"""A human-like camera sweep at a standing position.

The person turns on the spot holding the phone in front of them: the camera heading follows a
smooth speed-up / cruise / slow-down profile with uneven speed, the camera centre travels on a
small arc (the phone is held ~0.3 m in front of the body's turning axis) plus a few cm of hand
jitter, and pitch and roll wander by a few degrees with a little tremor.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.signal import lfilter

GRID_HZ = 1000.0


@dataclass(frozen=True)
class SweepParams:
    start_deg: float
    sweep_deg: float
    direction: int  # +1 clockwise (heading increasing), -1 counter-clockwise
    duration_s: float
    arm_radius_m: float
    camera_height_m: float
    pitch_deg: float  # mean pitch: people aim a little up at signboards
    roll_deg: float
    hold_start_s: float
    hold_end_s: float

    def as_dict(self) -> dict:
        d = asdict(self)
        d["direction"] = "cw" if self.direction > 0 else "ccw"
        return d


def random_sweep_params(
    rng: np.random.Generator,
    start_deg=None,
    sweep_deg=None,
    direction=None,
    duration_s=None,
    arm_radius_m=0.3,
) -> SweepParams:
    duration = float(duration_s if duration_s is not None else rng.uniform(6.0, 8.0))
    if direction is None:
        sign = int(rng.choice([-1, 1]))
    else:
        sign = 1 if direction == "cw" else -1
    hold = max(min(0.15 * duration, 0.6), 0.02)  # still moments at both ends, ~0.1-0.6 s
    return SweepParams(
        start_deg=float(start_deg if start_deg is not None else rng.uniform(0, 360)),
        sweep_deg=float(sweep_deg if sweep_deg is not None else rng.uniform(120, 360)),
        direction=sign,
        duration_s=duration,
        arm_radius_m=float(arm_radius_m),
        camera_height_m=float(rng.uniform(1.35, 1.6)),
        pitch_deg=float(rng.uniform(3.0, 10.0)),
        roll_deg=float(rng.normal(0.0, 2.0)),
        hold_start_s=float(rng.uniform(min(0.1, hold / 2), hold)),
        hold_end_s=float(rng.uniform(min(0.1, hold / 2), hold)),
    )


def _smooth_wander(rng, t, freqs=(0.3, 1.3), n=3):
    """Sum of a few random low-frequency sinusoids with unit-ish amplitude."""
    out = np.zeros_like(t)
    for _ in range(n):
        f = rng.uniform(*freqs)
        out += np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    return out / math.sqrt(n / 2)


def _ou(rng, n, dt, tau, std):
    """Ornstein-Uhlenbeck process: smooth random offset with time constant tau."""
    a = math.exp(-dt / tau)
    noise = rng.normal(0, std * math.sqrt(1 - a * a), n)
    noise[0] = rng.normal(0, std)
    return lfilter([1.0], [1.0, -a], noise)


class Sweep:
    """Camera pose as a continuous function of time (sampled on a 1 kHz grid)."""

    def __init__(self, params: SweepParams, body_xy, rng: np.random.Generator):
        self.params = params
        self.body_xy = np.asarray(body_xy, float)
        p = params
        n = int(math.ceil(p.duration_s * GRID_HZ)) + 2
        self.t = np.arange(n) / GRID_HZ
        t = self.t
        moving = (t >= p.hold_start_s) & (t <= p.duration_s - p.hold_end_s)
        span = max(p.duration_s - p.hold_start_s - p.hold_end_s, 1e-3)
        tau = np.clip((t - p.hold_start_s) / span, 0, 1)
        envelope = np.sin(np.pi * tau) ** 0.7
        uneven = 1.0 + 0.3 * _smooth_wander(rng, t, (0.4, 1.2))
        speed = np.where(moving, envelope * np.clip(uneven, 0.25, None), 0.0)
        turned = np.cumsum(speed)
        turned *= p.sweep_deg / max(turned[-1], 1e-9)
        self.heading_deg = p.start_deg + p.direction * turned
        tremor = lambda amp: amp * _smooth_wander(rng, t, (6.0, 11.0), 2)  # noqa: E731
        self.pitch_deg = p.pitch_deg + 1.5 * _smooth_wander(rng, t) + tremor(0.15)
        self.roll_deg = p.roll_deg + 1.0 * _smooth_wander(rng, t) + tremor(0.15)
        dt = 1.0 / GRID_HZ
        jitter = np.stack([_ou(rng, n, dt, 0.4, 0.015) for _ in range(3)], axis=1)
        h = np.radians(self.heading_deg)
        arm = p.arm_radius_m * np.stack([np.sin(h), np.cos(h), np.zeros_like(h)], axis=1)
        base = np.array([*self.body_xy, p.camera_height_m])
        self.centre = base[None, :] + arm + jitter

    def _interp(self, values, times):
        return np.interp(np.asarray(times, float), self.t, values)

    def heading(self, times):
        return self._interp(self.heading_deg, times)

    def pitch(self, times):
        return self._interp(self.pitch_deg, times)

    def roll(self, times):
        return self._interp(self.roll_deg, times)

    def position(self, times):
        times = np.asarray(times, float)
        return np.stack([self._interp(self.centre[:, k], times) for k in range(3)], axis=-1)

    def heading_rate(self, times, window_s=0.01):
        """Angular speed (deg/s) of the heading around `times`."""
        times = np.asarray(times, float)
        return (self.heading(times + window_s / 2) - self.heading(times - window_s / 2)) / window_s
