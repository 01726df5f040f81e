"""The outer loop's linear theory: what eqs. 22–26 leave of a sinusoidal disturbance (docs/design.md §4).

On one axis, with the inner loop exact and m̂ held at its settled value m̂ (r = m̂/m), eqs. 21–26 give
(σ = ė + λ1·e, eq. 22; U = m̂·Ū − d̂, eqs. 23–24; d̂̇ = γ·σ, eq. 26)

    σ̇ = −r·c1·σ + (1 − r)·λ1·ė + (d − d̂)/m − (1 − r)·P̈_d        (eq. 25 with m̂ ≠ m)

so the error answers the disturbance force d and the reference acceleration P̈_d as

    E(s) = (s/m)·D(s) / Q(s)  −  (1 − r)·s·A(s) / Q(s),
    Q(s) = s³ + r·(c1 + λ1)·s² + (r·c1·λ1 + γ/m)·s + γ·λ1/m.

With r = 1, Q(s) = (s² + c1·s + γ/m)(s + λ1): docs/design.md §4's (s/m)/((s² + c1·s + γ1/m)(s + λ1)).
Horizontally γ = γ1 (eq. 26's d̂_F law). Vertically m̂ adapts too (eq. 26: m̂̇ = −γ2·σᵀŪ with Ū_z ≈ g),
and g·δm̂ − δd̂_z integrates σ_z with γ = γ1 + γ2·g². The terms of second order in the errors, and
m̂'s coupling to the horizontal axes through Ū_x = P̈_dx − …, are left out.

`steady_state_error` sums the sinusoids of a scenario's disturbance (eq. 62) and of its spiral's
acceleration (eq. 60, only when m̂ ≠ m) through these transfer functions: per-axis amplitudes and the
RMS of ‖P − P_d‖ over a long window, the number a flight's steady state is compared with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quav_sitl.contracts.params import Setup
from quav_sitl.contracts.scenario import SinusoidDisturbance, SpiralReference


@dataclass(frozen=True)
class OuterLoopAxis:
    """One axis of the outer loop of eqs. 22–26, linearised about a settled m̂."""

    mass_kg: float
    mass_hat_kg: float
    c1: float
    lambda1: float
    integral_gain: float  # γ1 horizontally; γ1 + γ2·g² vertically

    def denominator(self, s: complex) -> complex:
        """Q(s) of the module docstring."""
        r = self.mass_hat_kg / self.mass_kg
        k = self.integral_gain / self.mass_kg
        return (
            s**3
            + r * (self.c1 + self.lambda1) * s**2
            + (r * self.c1 * self.lambda1 + k) * s
            + k * self.lambda1
        )

    def disturbance_response(self, omega_rad_s: float) -> complex:
        """E/D at s = jω, in m per N: (s/m)/Q(s) (eqs. 21–26)."""
        s = 1j * omega_rad_s
        return (s / self.mass_kg) / self.denominator(s)

    def reference_response(self, omega_rad_s: float) -> complex:
        """E/P̈_d at s = jω, in m per m/s²: −(1 − m̂/m)·s/Q(s); zero when m̂ = m."""
        s = 1j * omega_rad_s
        return -(1.0 - self.mass_hat_kg / self.mass_kg) * s / self.denominator(s)

    def poles(self) -> np.ndarray:
        """The roots of Q(s), slowest first (rad/s)."""
        r = self.mass_hat_kg / self.mass_kg
        k = self.integral_gain / self.mass_kg
        roots = np.roots(
            [1.0, r * (self.c1 + self.lambda1), r * self.c1 * self.lambda1 + k, k * self.lambda1]
        )
        return roots[np.argsort(np.abs(roots.real))]

    def slow_time_constant_s(self) -> float:
        """1/|Re p| of the slowest pole: how long the loop takes to forget its start."""
        return 1.0 / abs(float(self.poles()[0].real))


@dataclass(frozen=True)
class SteadyStateError:
    """What linear theory predicts for a scenario's disturbance at one mass."""

    mass_kg: float
    mass_hat_kg: float
    disturbance_amplitude_m: tuple[float, float, float]  # per axis (x, y, z), from eq. 62 alone
    reference_amplitude_m: tuple[float, float, float]  # per axis, from eq. 60's P̈_d when m̂ ≠ m
    rms_m: float  # RMS of ‖P − P_d‖ over a long window
    slow_time_constant_s: float  # of the horizontal loop


def axes(
    setup: Setup, *, mass_kg: float, mass_hat_kg: float
) -> tuple[OuterLoopAxis, OuterLoopAxis, OuterLoopAxis]:
    """The x, y and z outer loops of the scenario's SMC gains at one (true, settled estimated) mass."""
    g = setup.gains.smc
    gravity = setup.vehicle.gravity_mps2
    gains = (g.gamma1, g.gamma1, g.gamma1 + g.gamma2 * gravity**2)
    return tuple(  # type: ignore[return-value]
        OuterLoopAxis(mass_kg, mass_hat_kg, g.c1, float(g.lambda1[i]), gains[i]) for i in range(3)
    )


def steady_state_error(setup: Setup, *, mass_kg: float, mass_hat_kg: float | None = None) -> SteadyStateError:
    """The sinusoidal steady state that the scenario's force disturbance (eq. 62) and, when m̂ ≠ m, its
    spiral's acceleration (eq. 60) leave at ``mass_kg`` with m̂ settled at ``mass_hat_kg`` (m̂ = m if None).

    Components of equal frequency on one axis add as phasors; components of different frequencies add
    in power, so ``rms_m`` is the RMS of ‖e‖ over a window long against their beat."""
    m_hat = mass_kg if mass_hat_kg is None else mass_hat_kg
    loops = axes(setup, mass_kg=mass_kg, mass_hat_kg=m_hat)
    dist = setup.scenario.disturbance.force_n
    ref = setup.scenario.reference
    if not isinstance(dist, SinusoidDisturbance):
        raise ValueError(f"linear theory needs a sinusoidal force disturbance, got '{dist.kind}'")
    # per axis: {ω: phasor} of the error (sin convention: x(t) = Im(X·e^{jωt}))
    phasors: list[dict[float, complex]] = [{}, {}, {}]
    d_amp, r_amp = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    for i, loop in enumerate(loops):
        w = float(dist.omega_rad_s[i])
        e = float(dist.amplitude[i]) * np.exp(1j * float(dist.phase_rad[i])) * loop.disturbance_response(w)
        d_amp[i] = abs(e)
        phasors[i][w] = phasors[i].get(w, 0j) + e
    if isinstance(ref, SpiralReference) and m_hat != mass_kg:
        # eq. 60: P_d = c + R·[cos ωt, sin ωt, 0] + climb·t·e3, so P̈_d = −R·ω²·[cos ωt, sin ωt, 0]
        w = float(ref.omega_rad_s)
        acc = ref.radius_m * w**2
        for i, phase in ((0, -math.pi / 2), (1, math.pi)):  # −cos = sin(· − π/2); −sin = sin(· + π)
            e = acc * np.exp(1j * phase) * loops[i].reference_response(w)
            r_amp[i] = abs(e)
            phasors[i][w] = phasors[i].get(w, 0j) + e
    power = sum(abs(p) ** 2 / 2 for axis in phasors for p in axis.values())
    return SteadyStateError(
        mass_kg=mass_kg,
        mass_hat_kg=m_hat,
        disturbance_amplitude_m=(d_amp[0], d_amp[1], d_amp[2]),
        reference_amplitude_m=(r_amp[0], r_amp[1], r_amp[2]),
        rms_m=math.sqrt(power),
        slow_time_constant_s=loops[0].slow_time_constant_s(),
    )
