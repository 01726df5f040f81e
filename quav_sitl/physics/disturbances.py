"""Disturbance profiles and the gust process (eqs. 62–63 and docs/design.md §3 items 11, 13).

A deterministic disturbance (none, constant, sinusoid, ramp) becomes a pure function of sim time,
``profile(t_s) -> (x, y, z)``. A gust is a per-axis first-order Gauss–Markov process ``mean + x`` whose
state the caller keeps (`GustProcess`), advanced once per physics step with an explicit generator and
held over that step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from quav_sitl.contracts.params import (
    ConstantDisturbance,
    Disturbance,
    GustDisturbance,
    NoDisturbance,
    RampDisturbance,
    SinusoidDisturbance,
)

Vec3 = tuple[float, float, float]
Profile = Callable[[float], Vec3]
ZERO3: Vec3 = (0.0, 0.0, 0.0)


def zero_profile(_t_s: float) -> Vec3:
    """The profile of no disturbance."""
    return ZERO3


def make_profile(disturbance: Disturbance, *, scale: float = 1.0) -> Profile:
    """The deterministic part of ``disturbance`` times ``scale`` as a function of sim time.

    A gust's deterministic part is zero (its mean is carried by `GustProcess`).
    """
    if isinstance(disturbance, NoDisturbance | GustDisturbance):
        return zero_profile
    if isinstance(disturbance, ConstantDisturbance):
        value = (disturbance.value[0] * scale, disturbance.value[1] * scale, disturbance.value[2] * scale)
        return lambda _t_s: value
    if isinstance(disturbance, SinusoidDisturbance):
        (a0, a1, a2), (w0, w1, w2) = disturbance.amplitude, disturbance.omega_rad_s
        (p0, p1, p2), (o0, o1, o2) = disturbance.phase_rad, disturbance.offset
        sin = math.sin

        def sinusoid(t_s: float) -> Vec3:  # (eqs. 62–63): amplitude·sin(ω·t + phase) + offset
            return (
                (a0 * sin(w0 * t_s + p0) + o0) * scale,
                (a1 * sin(w1 * t_s + p1) + o1) * scale,
                (a2 * sin(w2 * t_s + p2) + o2) * scale,
            )

        return sinusoid
    if isinstance(disturbance, RampDisturbance):
        start, stop = disturbance.start_s, disturbance.stop_s
        r0, r1, r2 = disturbance.rate_per_s

        def ramp(t_s: float) -> Vec3:
            span = min(max(t_s - start, 0.0), stop - start)
            return (r0 * span * scale, r1 * span * scale, r2 * span * scale)

        return ramp
    raise TypeError(f"unknown disturbance {disturbance!r}")


@dataclass(frozen=True)
class GustProcess:
    """The discrete Gauss–Markov gust x_{k+1} = a·x_k + σ·√(1 − a²)·n_k, a = exp(−dt/τ); value mean + x.

    Stationary: x_0 ~ N(0, σ²), so the gust's statistics do not depend on the start time. Immutable:
    `advance` returns the next process.
    """

    mean: Vec3
    sigma: Vec3
    decay: float  # a
    drive: Vec3  # σ·√(1 − a²)
    x: Vec3

    @staticmethod
    def start(
        gust: GustDisturbance, dt_s: float, rng: np.random.Generator, *, scale: float = 1.0
    ) -> GustProcess:
        a = math.exp(-dt_s / gust.correlation_time_s)
        k = math.sqrt(max(0.0, 1.0 - a * a))
        sigma = tuple(s * scale for s in gust.sigma)
        n = rng.standard_normal(3)
        return GustProcess(
            mean=tuple(m * scale for m in gust.mean),  # type: ignore[arg-type]
            sigma=sigma,  # type: ignore[arg-type]
            decay=a,
            drive=(sigma[0] * k, sigma[1] * k, sigma[2] * k),
            x=(sigma[0] * float(n[0]), sigma[1] * float(n[1]), sigma[2] * float(n[2])),
        )

    def value(self) -> Vec3:
        return (self.mean[0] + self.x[0], self.mean[1] + self.x[1], self.mean[2] + self.x[2])

    def advance(self, rng: np.random.Generator) -> GustProcess:
        n = rng.standard_normal(3)
        a = self.decay
        x = (
            a * self.x[0] + self.drive[0] * float(n[0]),
            a * self.x[1] + self.drive[1] * float(n[1]),
            a * self.x[2] + self.drive[2] * float(n[2]),
        )
        return GustProcess(mean=self.mean, sigma=self.sigma, decay=a, drive=self.drive, x=x)
