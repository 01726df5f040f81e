"""The controller's scalar attitude model against the reference `quav_sitl.physics.euler_lagrange`."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.control import attitude_model as am
from quav_sitl.physics import euler_lagrange as el

angle = st.floats(min_value=-1.2, max_value=1.2)
rate = st.floats(min_value=-5.0, max_value=5.0)
INERTIAS = [(0.0038, 0.0038, 0.008), (0.01, 0.02, 0.025)]


@settings(max_examples=200, deadline=None)
@given(
    phi=angle,
    theta=angle,
    dphi=rate,
    dtheta=rate,
    dpsi=rate,
    a1=rate,
    a2=rate,
    a3=rate,
    which=st.sampled_from(INERTIAS),
)
def test_scalar_model_matches_reference(phi, theta, dphi, dtheta, dpsi, a1, a2, a3, which) -> None:
    euler = (phi, theta, 0.3)
    rates = (dphi, dtheta, dpsi)
    j = el.inertia_matrix(euler, which)
    np.testing.assert_allclose(am.j_times(phi, theta, which, (a1, a2, a3)), j @ (a1, a2, a3), atol=1e-12)
    c = el.coriolis(euler, rates, which)
    np.testing.assert_allclose(am.c_times_rate(phi, theta, dphi, dtheta, dpsi, which), c @ rates, atol=1e-10)
    np.testing.assert_allclose(
        am.w_inv_t_times(phi, theta, (a1, a2, a3)), el.body_torque_from_u2(euler, (a1, a2, a3)), atol=1e-10
    )
    np.testing.assert_allclose(
        am.w_t_times(phi, theta, (a1, a2, a3)), el.u2_from_body_torque(euler, (a1, a2, a3)), atol=1e-10
    )
    np.testing.assert_allclose(am.euler_rates(phi, theta, rates), el.w_inverse(euler) @ rates, atol=1e-10)


def test_wrap_pi() -> None:
    assert am.wrap_pi(3.5) == np.float64(3.5 - 2 * np.pi)
    assert am.wrap_pi(-np.pi) == -np.pi
