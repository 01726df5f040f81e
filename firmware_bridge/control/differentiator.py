"""The finite-time integral-chain differentiator of eq. 59, in scalar Python.

    ẋ1 = x2,  ẋ2 = x3,
    ε³·ẋ3 = −2^{3/5}·4·sig^{1/3}(x1 − v + sig^{9/7}(ε·x2)) − 4·sig^{3/5}(ε²·x3),
    y1 = x2 ≈ v̇,  y2 = x3 ≈ v̈,

with sign-preserving powers sig^a(x) = |x|^a·sgn(x) and ε = 40 ms (docs/design.md §3 item 12).

Departures from the paper, both deliberate:

- x1 starts at the first sample v(0), not 0. The paper's zero start makes x3 peak in the hundreds when
  v(0) ≠ 0 (a step of v(0) seen through a 40 ms differentiator).
- The input is sampled. Held as a staircase between ticks, each sample is a step of v̇·dt that x3 (the
  second derivative) answers with a spike: at 250 Hz that alone gives ~8 rad/s² RMS error on sin(t).
  The default ``hold="ramp"`` extrapolates the last two samples linearly across the tick (a
  predictive first-order hold), so that the jump at each sample is only of order v̈·dt²; this cuts
  the 250 Hz second-derivative error about eight-fold at no cost in lag. ``hold="staircase"`` is the
  literal reading.
- The ODE is integrated over the tick with explicit Euler sub-steps (compiled by numba when it is
  installed, `firmware_bridge.control.compiled`, bit for bit this code) no longer than ``max_substep_s``.
  The fractional powers have unbounded gain at zero, so any fixed-step scheme chatters in a small
  neighbourhood of the solution; 0.25 ms (one sub-step per 4 kHz tick, sixteen per
  250 Hz tick) keeps that chatter near 0.5 rad/s² on sin(t). The
  measured errors are in ``firmware_bridge/control/README.md`` and held by
  ``tests/test_control_differentiator.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from firmware_bridge.control.compiled import differentiator_steps as _STEPS
from firmware_bridge.control.compiled import python_steps

_K1 = 4.0 * 2.0 ** (3.0 / 5.0)  # (eq. 59): 2^{3/5}·4
_K2 = 4.0


def sig(x: float, a: float) -> float:
    """|x|^a·sgn(x) (docs/design.md §3 item 12)."""
    return math.copysign(abs(x) ** a, x)


@dataclass
class FiniteTimeDifferentiator:
    """One channel of eq. 59. ``update(v, dt)`` returns (x1, x2 ≈ v̇, x3 ≈ v̈)."""

    eps_s: float = 0.04
    max_substep_s: float = 2.5e-4
    hold: Literal["ramp", "staircase"] = "ramp"
    x1: float = 0.0
    x2: float = 0.0
    x3: float = 0.0
    v_prev: float = 0.0
    initialised: bool = False
    compiled: bool = True  # use the compiled sub-step loop when it is available (bit for bit the same)

    def __post_init__(self) -> None:
        if not self.eps_s > 0:
            raise ValueError(f"eps_s must be > 0, got {self.eps_s!r}")
        if not self.max_substep_s > 0:
            raise ValueError(f"max_substep_s must be > 0, got {self.max_substep_s!r}")

    def reset(self, v0: float | None = None, *, dv0: float = 0.0, ddv0: float = 0.0) -> None:
        """Forget the state; with ``v0`` start at x1 = v0 (otherwise at the next sample)."""
        if v0 is None:
            self.initialised = False
            self.x1 = self.x2 = self.x3 = 0.0
        else:
            self.initialised = True
            self.x1, self.x2, self.x3 = float(v0), float(dv0), float(ddv0)
            self.v_prev = float(v0)

    def update(self, v: float, dt_s: float) -> tuple[float, float, float]:
        """Advance by ``dt_s`` with the input held at ``v``; return (x1, x2, x3)."""
        if not self.initialised:  # docs/design.md §3 item 12: x1(0) = v(0), not 0
            self.x1, self.x2, self.x3 = v, 0.0, 0.0
            self.v_prev = v
            self.initialised = True
            return v, 0.0, 0.0
        if not (
            math.isfinite(v) and dt_s > 0.0
        ):  # a bad sample never reaches the state; hold the last estimate
            return self.x1, self.x2, self.x3
        eps = self.eps_s
        eps2 = eps * eps
        inv_eps3 = 1.0 / (eps2 * eps)
        n = max(1, math.ceil(dt_s / self.max_substep_s - 1e-9))
        h = dt_s / n
        x1, x2, x3 = self.x1, self.x2, self.x3
        slope = (v - self.v_prev) / n if self.hold == "ramp" else 0.0
        self.v_prev = v
        vi = v
        k1 = _K1 * inv_eps3 * h
        k2 = _K2 * inv_eps3 * h
        if self.compiled and _STEPS is not None:
            self.x1, self.x2, self.x3 = x1, x2, x3 = _STEPS(x1, x2, x3, vi, slope, n, h, eps, eps2, k1, k2)
            return x1, x2, x3
        # the reference: the plain loop (eq. 59) that `compiled` hands to numba, run by CPython
        x1, x2, x3 = python_steps(x1, x2, x3, vi, slope, n, h, eps, eps2, k1, k2)
        self.x1, self.x2, self.x3 = x1, x2, x3
        return x1, x2, x3
