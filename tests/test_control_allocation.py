"""Allocation round-trips for the "+" (paper-plus) and quad-x (px4-quadx) frames, and its priorities."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.control import allocation_kernel, compiled
from firmware_bridge.control.allocation import Allocation, Allocator
from quav_sitl.contracts import params
from quav_sitl.contracts.params import load_vehicle

VEHICLES = ["paper-plus", "px4-quadx"]


def _steady_speed(vehicle, voltage: float) -> float:
    """ω with ω̇ = 0 in eq. 8: c·ω² + (kr²/ρ)·ω − (kr/ρ)·u = 0."""
    m = vehicle.motor
    a, b, c = (
        m.drag_coeff_nm_per_rad2_s2,
        m.torque_constant_nm_per_a**2 / m.resistance_ohm,
        -(m.torque_constant_nm_per_a / m.resistance_ohm) * voltage,
    )
    return (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)


@pytest.mark.parametrize("name", VEHICLES)
@settings(max_examples=100, deadline=None)
@given(
    u1=st.floats(20.0, 50.0),  # inside the authority of both frames for these torques
    tx=st.floats(-1.0, 1.0),
    ty=st.floats(-1.0, 1.0),
    tz=st.floats(-0.2, 0.2),
)
def test_round_trip_inside_authority(name: str, u1: float, tx: float, ty: float, tz: float) -> None:
    vehicle = load_vehicle(name)
    alloc = Allocator(vehicle).allocate(u1, (tx, ty, tz))
    assert not alloc.saturated
    np.testing.assert_allclose(alloc.wrench, (u1, tx, ty, tz), atol=1e-9)
    # through the motor model: controls → voltages → steady speeds (eq. 8) → thrusts (eq. 9) → wrench
    m = vehicle.motor
    thrusts = [0.0] * 4
    for i, c in enumerate(alloc.controls):
        assert 0.0 <= c <= 1.0
        w = _steady_speed(vehicle, c * m.voltage_max_v)
        thrusts[vehicle.actuators.motor_order[i]] = m.thrust_coeff_n_per_rad2_s2 * w * w
    np.testing.assert_allclose(vehicle.allocation_matrix() @ thrusts, (u1, tx, ty, tz), atol=1e-6)


@pytest.mark.parametrize("name", VEHICLES)
def test_matches_plant_inverse(name: str) -> None:
    from quav_sitl.physics.model import rotor_command_for_wrench, rotor_command_from_controls

    vehicle = load_vehicle(name)
    alloc = Allocator(vehicle).allocate(30.0, (0.3, -0.2, 0.05))
    expected = rotor_command_for_wrench(vehicle, 30.0, (0.3, -0.2, 0.05)).voltage_v
    np.testing.assert_allclose(
        rotor_command_from_controls(vehicle, alloc.controls).voltage_v, expected, rtol=1e-9
    )


@pytest.mark.parametrize("name", VEHICLES)
def test_yaw_gives_way_first(name: str) -> None:
    """Near full thrust, a big yaw demand is cut while thrust, roll and pitch are kept exactly."""
    vehicle = load_vehicle(name)
    alloc = Allocator(vehicle).allocate(60.0, (0.5, 0.5, 2.0))
    assert alloc.yaw_saturated and not alloc.roll_pitch_saturated and not alloc.thrust_saturated
    np.testing.assert_allclose(alloc.wrench[:3], (60.0, 0.5, 0.5), atol=1e-9)
    assert 0.0 <= alloc.wrench[3] < 2.0


@pytest.mark.parametrize("name", VEHICLES)
@settings(max_examples=100, deadline=None)
@given(
    u1=st.floats(-100.0, 200.0),
    tx=st.floats(-50.0, 50.0),
    ty=st.floats(-50.0, 50.0),
    tz=st.floats(-50.0, 50.0),
)
def test_commands_always_in_range(name: str, u1: float, tx: float, ty: float, tz: float) -> None:
    vehicle = load_vehicle(name)
    alloc = Allocator(vehicle).allocate(u1, (tx, ty, tz))
    assert all(0.0 <= c <= 1.0 for c in alloc.controls)
    f_max = vehicle.motor.thrust_max_n
    assert all(-1e-9 <= f <= f_max + 1e-9 for f in alloc.thrusts_n)
    # the thrust is kept whenever it is within range
    if 0.0 <= u1 <= 4 * f_max:
        assert alloc.wrench[0] == pytest.approx(u1)


def test_nan_input_gives_zero_not_nan() -> None:
    alloc = Allocator(load_vehicle("paper-plus")).allocate(float("nan"), (float("nan"), 0.0, 0.0))
    assert alloc.controls == (0.0, 0.0, 0.0, 0.0)


_AXIS = st.floats(-3.0, 3.0) | st.floats(-0.01, 0.01) | st.sampled_from([0.0, math.nan, math.inf, -1e30])


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(params.shipped("vehicles")),
    st.floats(-10.0, 100.0) | st.sampled_from([math.nan, math.inf, 0.0, 1e30]),
    st.tuples(_AXIS, _AXIS, _AXIS),
)
def test_the_fast_allocations_are_bit_for_bit_the_reference(
    vehicle: str, thrust: float, torque: tuple
) -> None:
    """The unrolled Python loop, the kernel's code run by CPython, and the compiled kernel."""
    assert compiled.ensure_compiled() == "compiled" and compiled.allocation is not None
    allocator = Allocator(load_vehicle(vehicle))
    reference = repr(allocator.allocate_reference(thrust, torque))
    assert repr(allocator.allocate(thrust, torque)) == reference  # compiled
    assert repr(allocator.allocate_python(thrust, torque)) == reference
    out = allocation_kernel.output_array(allocator.n)
    flags = allocation_kernel.python_allocate(float(thrust), *map(float, torque), allocator._packed, out)
    n = allocator.n
    assert repr(
        Allocation(
            tuple(out[:n].tolist()), tuple(out[n : 2 * n].tolist()), tuple(out[2 * n :].tolist()), flags[0],
            float(flags[1]) < 1.0 - 1e-12, float(flags[2]) < 1.0 - 1e-12,
        )
    ) == reference  # fmt: skip
