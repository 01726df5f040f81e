"""One contract test over every controller behind the `Controller` Protocol (SMC, PID, SE(3), a plug-in)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.control import (
    ControlCommand,
    Controller,
    ControllerSpecError,
    ReferencePoint,
    VehicleState,
    make_controller,
)
from quav_sitl.contracts.params import load_gains, load_vehicle

VEHICLE = load_vehicle("paper-plus")
SPECS = ["smc", "pid", "se3", "firmware_bridge.control.smc:SlidingModeController"]
SETUPS = [("paper", "paper", 4000), ("realistic", "realistic", 250)]
G = 9.81


def _build(spec: str, gains: str, mode: str, rate_hz: int) -> Controller:
    return make_controller(spec, gains=load_gains(gains), vehicle=VEHICLE, rate_hz=rate_hz, mode=mode)  # type: ignore[arg-type]


def _hover_state(t_s: float = 0.0, *, armed: bool = True, on_ground: bool = False) -> VehicleState:
    z = (0.0, 0.0, 0.0)
    return VehicleState(t_s, (0.0, 0.0, 2.0), z, z, z, z, armed=armed, on_ground=on_ground)


HOVER_REF = ReferencePoint(pos_enu_m=(0.0, 0.0, 2.0))


@pytest.mark.parametrize("spec", SPECS)
@pytest.mark.parametrize(("gains", "mode", "rate_hz"), SETUPS)
def test_contract(spec: str, gains: str, mode: str, rate_hz: int) -> None:
    ctrl = _build(spec, gains, mode, rate_hz)
    assert isinstance(ctrl, Controller)
    assert isinstance(ctrl.name, str)
    # on the reference at rest: hover thrust m·g (the nominal 3.5 kg), no torque, no tilt
    cmd = ctrl.update(_hover_state(), HOVER_REF)
    assert isinstance(cmd, ControlCommand)
    assert cmd.u1_n == pytest.approx(3.5 * G, rel=1e-9)
    assert all(abs(x) < 1e-9 for x in cmd.torque_flu_nm)
    # disarmed: zero thrust and torque
    off = ctrl.update(_hover_state(armed=False), HOVER_REF)
    assert off.u1_n == 0.0 and off.torque_flu_nm == (0.0, 0.0, 0.0)
    # reset() makes the next updates those of a fresh instance
    fresh = _build(spec, gains, mode, rate_hz)
    state = VehicleState(
        0.0, (0.3, -0.2, 1.5), (0.1, 0.0, -0.2), (0.05, -0.02, 0.4), (0.1, 0.0, 0.0), (0.1, 0, 0)
    )
    for _ in range(20):
        ctrl.update(state, ReferencePoint(pos_enu_m=(1.0, 1.0, 3.0), yaw_rad=1.0))
    ctrl.reset()
    for k in range(5):
        assert ctrl.update(state, HOVER_REF) == fresh.update(state, HOVER_REF), k
    # going up: more thrust than hovering; being too high: less
    ctrl.reset()
    assert ctrl.update(_hover_state(), ReferencePoint(pos_enu_m=(0.0, 0.0, 3.0))).u1_n > 3.5 * G
    ctrl.reset()
    assert ctrl.update(_hover_state(), ReferencePoint(pos_enu_m=(0.0, 0.0, 1.0))).u1_n < 3.5 * G


@pytest.mark.parametrize("spec", SPECS[:3])
@pytest.mark.parametrize(("gains", "mode", "rate_hz"), SETUPS)
def test_a_measured_mass_sets_the_hover_thrust_until_reset(
    spec: str, gains: str, mode: str, rate_hz: int
) -> None:
    """`set_mass_estimate` (a controller joining a flight measures the mass): hover thrust m·g at once;
    a non-finite mass changes nothing; reset() goes back to the configured mass."""
    ctrl = _build(spec, gains, mode, rate_hz)
    ctrl.set_mass_estimate(float("nan"))  # type: ignore[attr-defined]
    assert ctrl.update(_hover_state(), HOVER_REF).u1_n == pytest.approx(3.5 * G, rel=1e-9)
    ctrl.set_mass_estimate(0.9)  # type: ignore[attr-defined]
    assert ctrl.update(_hover_state(), HOVER_REF).u1_n == pytest.approx(0.9 * G, rel=1e-9)
    ctrl.reset()
    assert ctrl.update(_hover_state(), HOVER_REF).u1_n == pytest.approx(3.5 * G, rel=1e-9)


small = st.floats(-0.5, 0.5)
vec = st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5))


@pytest.mark.parametrize("spec", SPECS[:3])
@settings(max_examples=40, deadline=None)
@given(
    pos=vec, vel=vec, phi=small, theta=small, psi=st.floats(-3.1, 3.1), rates=vec, yaw_d=st.floats(-3.1, 3.1)
)
def test_outputs_finite_for_any_reasonable_state(spec, pos, vel, phi, theta, psi, rates, yaw_d) -> None:
    ctrl = _build(spec, "realistic", "realistic", 250)
    state = VehicleState(0.0, pos, vel, (phi, theta, psi), rates, rates)
    for _ in range(3):
        cmd = ctrl.update(state, ReferencePoint(pos_enu_m=(0.0, 0.0, 2.0), yaw_rad=yaw_d))
        assert math.isfinite(cmd.u1_n) and cmd.u1_n >= 0.0
        assert all(math.isfinite(x) for x in cmd.torque_flu_nm)


def test_bad_controller_specs_fail_clearly() -> None:
    gains = load_gains("paper")
    with pytest.raises(
        ControllerSpecError, match=r"^unknown controller 'lqr' \(expected one of smc, pid, se3"
    ):
        make_controller("lqr", gains=gains, vehicle=VEHICLE, rate_hz=400, mode="paper")
    with pytest.raises(
        ControllerSpecError, match=r"^controller 'nope\.mod:X': cannot import module 'nope\.mod'"
    ):
        make_controller("nope.mod:X", gains=gains, vehicle=VEHICLE, rate_hz=400, mode="paper")
    with pytest.raises(
        ControllerSpecError, match=r"^controller 'math:Nope': module 'math' has no attribute 'Nope'$"
    ):
        make_controller("math:Nope", gains=gains, vehicle=VEHICLE, rate_hz=400, mode="paper")
    with pytest.raises(
        ControllerSpecError, match=r"^controller 'math:sqrt' cannot be built as Class\(gains="
    ):
        make_controller("math:sqrt", gains=gains, vehicle=VEHICLE, rate_hz=400, mode="paper")
    with pytest.raises(
        ControllerSpecError, match=r"^controller 'types:SimpleNamespace' does not implement reset"
    ):
        make_controller("types:SimpleNamespace", gains=gains, vehicle=VEHICLE, rate_hz=400, mode="paper")


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"pid": {"rate_p": [0.0, 1.0, 1.0]}}, "paper.toml: key 'pid.rate_p[0]': must be > 0, got 0.0"),
        ({"se3": {"k_ri": [-1.0, 0.0, 0.0]}}, "paper.toml: key 'se3.k_ri[0]': must be >= 0, got -1.0"),
        ({"se3": {"tilt_max_rad": 2.0}}, "paper.toml: key 'se3.tilt_max_rad': must be in (0, pi/2), got 2.0"),
        (
            {"smc": {"attitude_gain_scaling": "rate"}},
            "paper.toml: key 'smc.attitude_gain_scaling': must be one of 'absolute', 'inertia', got 'rate'",
        ),
    ],
)
def test_baseline_gain_tables_are_validated(overrides, message: str) -> None:
    from quav_sitl.contracts.config import ConfigError

    with pytest.raises(ConfigError) as info:
        load_gains("paper", overrides=overrides)
    assert str(info.value) == message


@pytest.mark.parametrize("spec", SPECS[:3])
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_input_never_reaches_the_state(spec: str, bad: float) -> None:
    """Bad input never corrupts state: the last command is repeated and the tick counted."""
    ctrl = _build(spec, "realistic", "realistic", 250)
    clean = _build(spec, "realistic", "realistic", 250)
    state = VehicleState(
        0.0, (0.3, -0.2, 1.5), (0.1, 0.0, -0.2), (0.05, -0.02, 0.4), (0.1, 0.0, 0.0), (0.1, 0, 0)
    )
    ref = ReferencePoint(pos_enu_m=(1.0, 1.0, 3.0), yaw_rad=1.0)
    first = ctrl.update(state, ref)
    assert first == clean.update(state, ref)
    bad_state = VehicleState(0.0, (bad, -0.2, 1.5), state.vel_enu_mps, state.euler_rad, state.euler_rate_rad_s,
                             state.rates_flu_rad_s)  # fmt: skip
    assert ctrl.update(bad_state, ref) == first
    assert ctrl.update(state, ReferencePoint(pos_enu_m=(1.0, 1.0, 3.0), yaw_rate_rad_s=bad)) == first
    assert ctrl.invalid_inputs == 2  # type: ignore[attr-defined]
    for _ in range(5):  # and the controller goes on exactly as one that never saw them
        assert ctrl.update(state, ref) == clean.update(state, ref)
