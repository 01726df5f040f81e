"""The SMC core: projection, freezing rules, extraction of Θ_d and U1, V1 of eq. 29."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.control.protocol import ReferencePoint, VehicleState
from firmware_bridge.control.smc import PositionLoop, SlidingModeController
from firmware_bridge.trajectories import Spiral
from quav_sitl.contracts.params import load_gains, load_vehicle

GAINS = load_gains("paper")
VEHICLE = load_vehicle("paper-plus")
G = 9.81

finite = st.floats(min_value=-1e3, max_value=1e3)
vec = st.tuples(finite, finite, finite)


@settings(max_examples=100, deadline=None)
@given(steps=st.lists(st.tuples(vec, vec, vec, vec), min_size=1, max_size=40))
def test_projection_keeps_estimates_in_bounds(steps) -> None:
    """Adversarial positions, velocities and references: m̂ and d̂_F never leave their boxes."""
    gains = dataclasses.replace(GAINS.smc, gamma1=50.0, gamma2=50.0)  # make it easy to hit the bounds
    loop = PositionLoop(gains, gravity_mps2=G, dt_s=0.01, thrust_max_n=math.inf)
    for pos, vel, ref_pos, ref_acc in steps:
        loop.update(pos, vel, ReferencePoint(pos_enu_m=ref_pos, acc_enu_mps2=ref_acc), adapt=True)
        assert gains.mass_min_kg <= loop.m_hat <= gains.mass_max_kg
        for d, b in zip(loop.d_hat, gains.d_hat_max_n, strict=True):
            assert -b <= d <= b


def _state(pos, vel=(0.0, 0.0, 0.0), *, armed=True, on_ground=False) -> VehicleState:
    z = (0.0, 0.0, 0.0)
    return VehicleState(0.0, pos, vel, z, z, z, armed=armed, on_ground=on_ground)


@pytest.mark.parametrize(("armed", "on_ground"), [(False, False), (True, True)])
def test_adaptation_frozen_on_ground_or_disarmed(armed: bool, on_ground: bool) -> None:
    smc = SlidingModeController(gains=GAINS, vehicle=VEHICLE, rate_hz=400)
    ref = ReferencePoint(pos_enu_m=(0.0, 0.0, 2.0))
    for _ in range(200):  # 2 m below the reference: the laws would move m̂ and d̂_F at once
        cmd = smc.update(_state((0.1, 0.0, 0.0), armed=armed, on_ground=on_ground), ref)
    assert cmd.mass_hat_kg == GAINS.smc.mass_hat_initial_kg
    assert cmd.d_hat_f_n == (0.0, 0.0, 0.0)
    if not armed:
        assert cmd.u1_n == 0.0
    smc_air = SlidingModeController(gains=GAINS, vehicle=VEHICLE, rate_hz=400)
    cmd = smc_air.update(_state((0.1, 0.0, 0.0)), ref)
    cmd = smc_air.update(_state((0.1, 0.0, 0.0)), ref)
    assert cmd.mass_hat_kg != GAINS.smc.mass_hat_initial_kg


def test_adaptation_frozen_while_thrust_saturates() -> None:
    loop = PositionLoop(GAINS.smc, gravity_mps2=G, dt_s=0.01, thrust_max_n=10.0)
    ref = ReferencePoint(pos_enu_m=(0.0, 0.0, 5.0))
    for _ in range(100):
        u1, *_rest, saturated, _s1, _up = loop.update((0, 0, 0), (0, 0, 0), ref, adapt=True)
        assert saturated
        assert u1 == pytest.approx(10.0)
    assert loop.m_hat == GAINS.smc.mass_hat_initial_kg
    assert loop.d_hat == [0.0, 0.0, 0.0]
    # U_z kept positive: a reference far below commands the floor, never a negative thrust
    loop = PositionLoop(GAINS.smc, gravity_mps2=G, dt_s=0.01, thrust_max_n=math.inf)
    u1, _phi, _theta, saturated, _s1, up = loop.update((0, 0, 50), (0, 0, 0), ref, adapt=True)
    assert saturated and up[2] > 0 and u1 > 0


@settings(max_examples=100, deadline=None)
@given(ux=st.floats(-20, 20), uy=st.floats(-20, 20), psi=st.floats(-3.1, 3.1), ez=st.floats(-0.5, 0.5))
def test_extraction_reproduces_virtual_control(ux: float, uy: float, psi: float, ez: float) -> None:
    """Eqs. 44–46 (docs/design.md §3 item 8): U1·R(φ_d, θ_d, ψ_d)·e3 = U_p, tilt within its limit."""
    loop = PositionLoop(GAINS.smc, gravity_mps2=G, dt_s=0.01, thrust_max_n=math.inf)
    ref = ReferencePoint(pos_enu_m=(0.0, 0.0, ez), acc_enu_mps2=(ux / 3.5, uy / 3.5, 0.0), yaw_rad=psi)
    u1, phi, theta, _sat, _s1, up = loop.update((0, 0, 0), (0, 0, 0), ref, adapt=False)
    r13 = math.cos(phi) * math.sin(theta) * math.cos(psi) + math.sin(phi) * math.sin(psi)  # eq. 37
    r23 = math.cos(phi) * math.sin(theta) * math.sin(psi) - math.sin(phi) * math.cos(psi)  # eq. 38
    r33 = math.cos(phi) * math.cos(theta)  # eq. 39
    np.testing.assert_allclose((u1 * r13, u1 * r23, u1 * r33), up, rtol=1e-9, atol=1e-9)
    assert math.acos(r33) <= GAINS.smc.tilt_max_rad + 1e-9


def lyapunov_run(
    *, mass_kg: float, d_f: tuple[float, float, float], rate_hz: int = 4000, t_end_s: float = 20.0
):
    """Position loop on a point mass with an exact inner loop: the force is U_p itself (eq. 21)."""
    loop = PositionLoop(GAINS.smc, gravity_mps2=G, dt_s=1 / rate_hz, thrust_max_n=math.inf)
    traj = Spiral()
    dt = 1 / rate_hz
    p = np.add(traj.sample(0.0).pos_enu_m, (0.2, -0.1, -0.3))
    v = np.zeros(3)
    g1, g2, l1 = GAINS.smc.gamma1, GAINS.smc.gamma2, GAINS.smc.lambda1[0]
    v1 = []
    for k in range(int(t_end_s * rate_hz)):
        ref = traj.sample(k * dt)
        sigma = (v - ref.vel_enu_mps) + l1 * (p - ref.pos_enu_m)
        d_tilde = np.array(d_f) - loop.d_hat
        m_tilde = mass_kg - loop.m_hat
        v1.append(
            0.5 * sigma @ sigma + d_tilde @ d_tilde / (2 * mass_kg * g1) + m_tilde**2 / (2 * mass_kg * g2)
        )
        _u1, _phi, _theta, saturated, _s1, up = loop.update(tuple(p), tuple(v), ref, adapt=True)
        assert not saturated
        acc = (np.array(up) + d_f) / mass_kg - (0.0, 0.0, G)  # eq. 1 with U1·R·e3 = U_p
        p = p + v * dt + 0.5 * acc * dt * dt
        v = v + acc * dt
    return np.array(v1), loop


def test_v1_non_increasing_along_nominal_run() -> None:
    """V1 of eq. 29 with constant m and d_F and an exact inner loop: V̇1 = −c1·|σ1|² ≤ 0 (eq. 33)."""
    v1, loop = lyapunov_run(mass_kg=2.0, d_f=(0.3, -0.2, 0.4), rate_hz=1000, t_end_s=15.0)
    increments = np.diff(v1)
    assert np.max(increments) <= 1e-9 * v1[0]  # discretisation tolerance (measured: strictly < 0)
    assert v1[-1] < 0.2 * v1[0]
    assert GAINS.smc.mass_min_kg <= loop.m_hat <= GAINS.smc.mass_max_kg


def test_hover_command_and_yaw_wrap() -> None:
    """At rest on the reference with m̂ = m: U1 = m·g and no tilt; ψ error wraps across ±π."""
    smc = SlidingModeController(gains=GAINS, vehicle=VEHICLE, rate_hz=4000)
    state = VehicleState(0.0, (0.0, 0.0, 2.0), (0, 0, 0), (0.0, 0.0, 3.1), (0, 0, 0), (0, 0, 0))
    cmd = smc.update(state, ReferencePoint(pos_enu_m=(0.0, 0.0, 2.0), yaw_rad=-3.1))
    assert cmd.u1_n == pytest.approx(3.5 * G)
    assert cmd.euler_cmd_rad[:2] == (0.0, 0.0)
    assert cmd.sigma2[2] == pytest.approx(GAINS.smc.lambda2[2] * (6.2 - 2 * math.pi))
    assert cmd.torque_flu_nm[2] > 0  # the short way round: ψ = 3.1 → −3.1 is +0.083 rad


def test_paper_gains_are_the_papers() -> None:
    """docs/design.md §3 item 9: the Simulation section's gains, its "λ1 = diag(30)" read as λ2."""
    g = load_gains("paper").smc
    assert (g.c1, g.lambda1, g.gamma1, g.gamma2) == (4.0, (3.0, 3.0, 3.0), 0.55, 0.15)
    assert (g.c2, g.eta2, g.lambda2, g.boundary_layer) == (15.0, 0.25, (30.0, 30.0, 30.0), 0.30)
    assert g.differentiator_eps_s == 0.04 and g.attitude_gain_scaling == "absolute"
    assert g.mass_min_kg > 0  # docs/design.md §3 item 7: eq. 35's lower bound is a positive m_min
    r = load_gains("realistic").smc
    assert r.attitude_gain_scaling == "inertia"


def test_inertia_scaling_matches_absolute_gains_times_j0() -> None:
    """attitude_gain_scaling = "inertia" is eq. 53 with c2·J0 and η2·J0 in place of c2 and η2."""
    from firmware_bridge.control.attitude_model import c_times_rate
    from firmware_bridge.control.smc import AttitudeLoop

    base = dataclasses.replace(GAINS.smc, c2=40.0, eta2=10.0, boundary_layer=2.0)
    scaled = AttitudeLoop(dataclasses.replace(base, attitude_gain_scaling="inertia"), dt_s=0.004)
    ref = ReferencePoint(pos_enu_m=(0.0, 0.0, 0.0), yaw_rad=0.2)
    _tau, u2, s2 = scaled.update((0.0, 0.0, 0.0), (0.1, -0.2, 0.05), 0.0, 0.0, ref)
    # at Θ = 0, J0 = diag(I0); the first tick's differentiator outputs are zero
    i0 = GAINS.smc.nominal_inertia_kg_m2
    l2 = GAINS.smc.lambda2
    de = (0.1, -0.2, 0.05)
    cq = c_times_rate(0.0, 0.0, *de, i0)
    for k in range(3):
        sat = max(-1.0, min(1.0, s2[k] / 2.0))
        expected = i0[k] * (-l2[k] * de[k] - 40.0 * s2[k] - 10.0 * sat) + cq[k]
        assert u2[k] == pytest.approx(expected, abs=1e-12)
