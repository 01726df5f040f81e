"""The paper's Euler–Lagrange attitude model against the rigid body (docs/design.md §3 items 2–4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quav_sitl.contracts.frames import euler_to_quat, quat_to_euler, wrap_pi
from quav_sitl.contracts.params import load_setup
from quav_sitl.physics import Plant, PlantState, WrenchCommand
from quav_sitl.physics import euler_lagrange as el

INERTIA = (0.0038, 0.0038, 0.008)
INERTIAS = [INERTIA, (0.011, 0.023, 0.031)]


def random_states(n: int = 200, seed: int = 3) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        e = np.array([rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)])
        out.append((e, rng.normal(0, 2, 3), rng.normal(0, 5, 3)))
    return out


@pytest.mark.parametrize("inertia", INERTIAS)
def test_j_is_wt_i_w_and_eq4(inertia: tuple[float, float, float]) -> None:
    for e, _, _ in random_states(50):
        w = el.w_matrix(e)
        j = el.inertia_matrix(e, inertia)
        assert np.allclose(j, w.T @ np.diag(inertia) @ w, rtol=0, atol=1e-15)
        assert np.allclose(j, el.inertia_matrix_eq4(e, inertia), rtol=0, atol=1e-15)
        assert np.allclose(el.w_inverse(e) @ w, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("inertia", INERTIAS)
def test_jdot_minus_2c_is_skew(inertia: tuple[float, float, float]) -> None:
    h = 1e-6
    for e, de, _ in random_states():
        c = el.coriolis(e, de, inertia)
        jdot = el.inertia_matrix_dot(e, de, inertia)
        # J̇ by central finite differences along Θ̇ as well
        jdot_fd = (el.inertia_matrix(e + h * de, inertia) - el.inertia_matrix(e - h * de, inertia)) / (2 * h)
        assert np.allclose(jdot, jdot_fd, atol=1e-8)
        n = jdot - 2.0 * c
        assert np.allclose(n + n.T, 0.0, atol=1e-12)


@pytest.mark.parametrize("inertia", INERTIAS)
def test_euler_lagrange_equals_newton_euler(inertia: tuple[float, float, float]) -> None:
    """J·Θ̈ + C·Θ̇ = Wᵀ(I·ω̇ + ω × I·ω) with ω = W·Θ̇, ω̇ = Ẇ·Θ̇ + W·Θ̈."""
    i = np.diag(inertia)
    for e, de, dde in random_states():
        w = el.w_matrix(e)
        omega = w @ de
        omega_dot = el.w_dot(e, de) @ de + w @ dde
        lhs = el.inertia_matrix(e, inertia) @ dde + el.coriolis(e, de, inertia) @ de
        rhs = w.T @ (i @ omega_dot + np.cross(omega, i @ omega))
        assert np.allclose(lhs, rhs, rtol=0, atol=1e-9)


@pytest.mark.parametrize("inertia", INERTIAS)
def test_fixed_eq7_gives_the_same_c_times_rate(inertia: tuple[float, float, float]) -> None:
    for e, de, _ in random_states():
        a = el.coriolis(e, de, inertia) @ de
        b = el.coriolis_eq7(e, de, inertia) @ de
        assert np.allclose(a, b, rtol=0, atol=1e-12)


def test_eq5_literal_matrix_gives_same_c_times_rate_but_is_not_skew() -> None:
    """Eq. 5 as a matrix, C5_ij = J̇_ij − ½·Σ_k Θ̇_k·∂J_kj/∂Θ_i: the same C·Θ̇, but J̇ − 2·C5 is not skew."""
    e, de = np.array([0.4, -0.3, 0.2]), np.array([0.7, -1.1, 0.5])
    d = el.inertia_partials(e, INERTIA)  # d[i] = ∂J/∂Θ_i
    jdot = el.inertia_matrix_dot(e, de, INERTIA)
    c5 = jdot - 0.5 * np.einsum("k,ikj->ij", de, d)
    assert np.allclose(c5 @ de, el.coriolis(e, de, INERTIA) @ de, atol=1e-12)
    n5 = jdot - 2.0 * c5
    assert not np.allclose(n5 + n5.T, 0.0, atol=1e-6)


def test_u2_and_body_torque_round_trip() -> None:
    e = np.array([0.3, -0.4, 1.0])
    tau = np.array([0.1, -0.2, 0.05])
    assert np.allclose(el.body_torque_from_u2(e, el.u2_from_body_torque(e, tau)), tau, atol=1e-14)


def _el_rhs(inertia, tau_body, d_gamma):
    def f(y: np.ndarray) -> np.ndarray:
        e, de = y[:3], y[3:]
        u2 = el.u2_from_body_torque(e, tau_body)
        return np.concatenate([de, el.euler_accel(e, de, u2, inertia, d_gamma_nm=d_gamma)])

    return f


def test_quaternion_body_and_euler_lagrange_give_the_same_motion() -> None:
    """docs/design.md §3 item 4: the plant (quaternion, Newton–Euler, with d_Γ in U2 coordinates) and eq. 2."""
    setup = load_setup("paper-constant")  # d_Γ = (0.25, 0.35, 0.15) scaled 1
    plant = Plant(setup)
    e0 = (0.2, -0.1, 0.5)
    rates0 = (0.3, -0.2, 0.4)
    plant.reset(
        state=PlantState(
            pos_enu_m=(0.0, 0.0, 50.0), vel_enu_mps=(0.0, 0.0, 0.0), q_wxyz=euler_to_quat(e0),
            omega_body_rad_s=rates0,
        )
    )  # fmt: skip
    tau = (0.01, -0.02, 0.005)
    d_gamma = np.array([0.25, 0.35, 0.15])
    f = _el_rhs(INERTIA, np.array(tau), d_gamma)
    y = np.concatenate([e0, el.w_inverse(e0) @ np.array(rates0)])
    h = 1.0 / setup.scenario.rates.physics_hz
    cmd = WrenchCommand(thrust_n=3.5 * 9.81, torque_body_nm=tau)
    for _ in range(int(0.25 / h)):  # RK4 for eq. 2 at the same step
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        plant.advance_tick(cmd)
    euler = np.array(quat_to_euler(plant.state.q_wxyz))
    assert np.max(np.abs(euler - np.array(e0))) > 0.1  # it moved
    wrapped = np.array([wrap_pi(a - b) for a, b in zip(euler, y[:3], strict=True)])
    assert np.allclose(wrapped, 0.0, atol=1e-9)
    assert np.allclose(el.w_matrix(y[:3]) @ y[3:], plant.state.omega_body_rad_s, atol=1e-8)
    assert math.isfinite(euler[0])
