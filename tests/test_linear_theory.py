"""The outer loop's linear theory (firmware_bridge/harness/linear_theory.py, docs/design.md §4): its
algebra against a time-domain integration of eqs. 21–26, its figures against the design document, and
its amplitude against the closed loop's steady state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_bridge.harness.claims import THEORY_TOLERANCE, theory_check
from firmware_bridge.harness.linear_theory import OuterLoopAxis, steady_state_error
from quav_sitl.contracts.params import load_setup

SETUP = load_setup("paper-time-varying")
GAINS = SETUP.gains.smc
W_D = 0.15 * math.pi  # eq. 62's frequency


@pytest.mark.parametrize(("mass_kg", "radius_cm"), [(0.9, 1.34), (1.8, 0.69), (3.5, 0.35)])
def test_the_circle_of_docs_design_section_4(mass_kg: float, radius_cm: float) -> None:
    """With m̂ = m, eq. 62 leaves a circle of 1.34 cm at 0.9 kg, 0.69 cm at 1.8 kg, 0.35 cm at 3.5 kg."""
    theory = steady_state_error(SETUP, mass_kg=mass_kg)
    x, y, _ = theory.disturbance_amplitude_m
    assert 100 * x == pytest.approx(radius_cm, abs=0.005)
    assert x == pytest.approx(y)
    assert theory.reference_amplitude_m == (0.0, 0.0, 0.0)


def test_the_slow_pole_at_3_5_kg_is_about_25_s() -> None:
    assert steady_state_error(SETUP, mass_kg=3.5).slow_time_constant_s == pytest.approx(25.2, abs=0.3)
    assert steady_state_error(SETUP, mass_kg=0.9).slow_time_constant_s < 7.0


def test_with_the_true_mass_the_loop_factors_as_docs_design_section_4_writes() -> None:
    """Q(s) = (s² + c1·s + γ1/m)(s + λ1) when m̂ = m."""
    loop = OuterLoopAxis(0.9, 0.9, GAINS.c1, GAINS.lambda1[0], GAINS.gamma1)
    for s in (0.3j, 1.7j, -0.2 + 0.5j):
        expected = (s**2 + GAINS.c1 * s + GAINS.gamma1 / 0.9) * (s + GAINS.lambda1[0])
        assert loop.denominator(s) == pytest.approx(expected)


def _integrate_axis(mass_kg: float, mass_hat_kg: float, *, t_end_s: float, dt_s: float = 1e-3) -> np.ndarray:
    """One horizontal axis of eqs. 21–26 with m̂ frozen, integrated by RK4 (the slow reference):
    ë = (m̂·Ū − d̂ + d)/m − P̈_d, Ū = P̈_d − c1·σ − λ1·ė, σ = ė + λ1·e, d̂̇ = γ1·σ, under d = 0.15 sin(ωt)
    and the spiral's P̈_d = −R·ω_r²·cos(ω_r·t). Returns e(t)."""
    c1, lam, gam = GAINS.c1, GAINS.lambda1[0], GAINS.gamma1
    acc, w_r = 0.5 * 0.25, 0.5

    def f(t: float, x: np.ndarray) -> np.ndarray:
        e, de, d_hat = x
        sigma = de + lam * e
        p_dd = -acc * math.cos(w_r * t)
        u_bar = p_dd - c1 * sigma - lam * de
        dde = (mass_hat_kg * u_bar - d_hat + 0.15 * math.sin(W_D * t)) / mass_kg - p_dd
        return np.array([de, dde, gam * sigma])

    x = np.zeros(3)
    out = np.empty(int(t_end_s / dt_s))
    for k in range(len(out)):
        t = k * dt_s
        k1 = f(t, x)
        k2 = f(t + dt_s / 2, x + dt_s / 2 * k1)
        k3 = f(t + dt_s / 2, x + dt_s / 2 * k2)
        k4 = f(t + dt_s, x + dt_s * k3)
        x = x + dt_s / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out[k] = x[0]
    return out


@pytest.mark.parametrize("mass_hat_kg", [0.9, 1.12])
def test_the_transfer_functions_match_a_time_domain_integration(mass_hat_kg: float) -> None:
    """The phasors of E/D and E/P̈_d, summed, reproduce the RK4 integration of eqs. 21–26 on one axis
    (m̂ = m and m̂ settled 24 % high, as at 0.9 kg) to 1 % of the amplitude."""
    dt = 2e-3
    e = _integrate_axis(0.9, mass_hat_kg, t_end_s=80.0, dt_s=dt)
    t = dt * np.arange(1, len(e) + 1)
    loop = OuterLoopAxis(0.9, mass_hat_kg, GAINS.c1, GAINS.lambda1[0], GAINS.gamma1)
    e_d = 0.15 * loop.disturbance_response(W_D)  # d = 0.15 sin(ωt) = Im(0.15·e^{jωt})
    e_r = -0.125 * 1j * loop.reference_response(0.5)  # −cos(ω_r·t) = Im(−j·e^{jω_r·t})
    predicted = np.imag(e_d * np.exp(1j * W_D * t) + e_r * np.exp(1j * 0.5 * t))
    late = t >= 50.0  # five slow time constants (6.3 s) and more
    assert np.max(np.abs(e[late] - predicted[late])) < 0.01 * np.max(np.abs(predicted[late]))


def test_a_settled_mass_estimate_shrinks_the_circle_at_0_9_kg() -> None:
    """docs/design.md §4: "the closed loop measures 1.18 cm, because m̂ settles high"."""
    nominal = steady_state_error(SETUP, mass_kg=0.9)
    settled = steady_state_error(SETUP, mass_kg=0.9, mass_hat_kg=1.12)
    assert settled.disturbance_amplitude_m[0] < 0.85 * nominal.disturbance_amplitude_m[0]
    assert settled.reference_amplitude_m[0] > 0


def test_linear_theory_needs_a_sinusoidal_force() -> None:
    setup = load_setup("paper-constant")
    with pytest.raises(
        ValueError, match="linear theory needs a sinusoidal force disturbance, got 'constant'"
    ):
        steady_state_error(setup, mass_kg=0.9)


@pytest.mark.slow
@pytest.mark.parametrize("mass_kg", [0.9, 1.8])
def test_linear_theory_holds_the_closed_loop_within_15_percent(mass_kg: float) -> None:
    """A 120 s constant-mass flight of the paper's case (SMC, the paper's gains, eqs. 60–63): the RMS of
    ‖P − P_d‖ after five slow time constants is linear theory's with m̂ as it settles, within 15 %
    (measured 1.012 at 0.9 kg, 1.025 at 1.8 kg). Linear theory with m̂ = m misses 0.9 kg by 20 %."""
    check = theory_check(mass_kg, duration_s=120.0)
    assert check.long_enough
    assert abs(check.ratio - 1.0) <= THEORY_TOLERANCE
    if mass_kg == 0.9:
        assert check.simulated_m < 0.9 * check.theory_nominal_m


@pytest.mark.slow
def test_the_3_5_kg_loop_needs_a_longer_flight() -> None:
    """Its slow pole (τ ≈ 25 s) leaves no settled window in 120 s; in 300 s it holds too (measured 1.055)."""
    assert not theory_check(3.5, duration_s=120.0).long_enough
    check = theory_check(3.5, duration_s=300.0)
    assert check.long_enough and check.window_start_s == pytest.approx(126.0, abs=2.0)
    assert abs(check.ratio - 1.0) <= THEORY_TOLERANCE
