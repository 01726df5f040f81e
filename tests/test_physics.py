"""The plant: dynamics, actuation, ground contact, sensors, batched plant, scenarios (issue 3 "Show")."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from quav_sitl import physics
from quav_sitl.contracts.frames import euler_to_quat, flu_to_frd, quat_rotate_inverse, quat_to_rotation
from quav_sitl.contracts.params import Setup, load_setup, shipped
from quav_sitl.physics import (
    BatchedPlant,
    Plant,
    PlantState,
    RotorCommand,
    WrenchCommand,
    acceleration,
    build_model,
    dynamics,
    rotor_command_for_wrench,
    rotor_command_from_controls,
    steady_voltage,
    step,
)
from quav_sitl.physics.authority import authority, max_torque_scale
from quav_sitl.physics.reference import compile_accel, compile_disturbance, compile_rk4
from quav_sitl.physics.sensors import isa_pressure_hpa

G = 9.81


def paper_quiet(mass: float = 3.5) -> Setup:
    """Paper mode (ideal wrench, 4 kHz), constant mass, no disturbance."""
    return load_setup(
        "hover",
        overrides={
            "mode": "paper",
            "noise": "none",
            "rates": {"physics_hz": 4000, "control_hz": 4000},
            "mass": {"times_s": [0.0], "values_kg": [mass]},
        },
    )


def airborne(z: float = 10.0, *, q=(1.0, 0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0), rotors=()) -> PlantState:
    return PlantState(pos_enu_m=(0.0, 0.0, z), vel_enu_mps=(0.0, 0.0, 0.0), q_wxyz=q, omega_body_rad_s=omega,
                      rotor_speed_rad_s=rotors)  # fmt: skip


# --------------------------------------------------------------------------------------- hover, fall, spin


def test_hover_rotors_inverse_allocation_holds_within_1e6_m() -> None:
    setup = load_setup("hover")
    plant = Plant(setup)
    cmd = rotor_command_for_wrench(setup.vehicle, 1.8 * G, (0.0, 0.0, 0.0))
    start = plant.state.pos_enu_m
    for _ in range(10 * setup.scenario.rates.control_hz):
        plant.advance_tick(cmd)
    assert plant.t_s == pytest.approx(10.0)
    assert np.max(np.abs(np.subtract(plant.state.pos_enu_m, start))) < 1e-6
    assert abs(plant.state.q_wxyz[0] - 1.0) < 1e-9


def test_hover_ideal_wrench_holds_within_1e6_m() -> None:
    setup = paper_quiet(3.5)
    plant = Plant(setup)
    start = plant.state.pos_enu_m
    cmd = WrenchCommand(thrust_n=3.5 * G)
    for _ in range(10 * setup.scenario.rates.control_hz):
        plant.advance_tick(cmd)
    assert np.max(np.abs(np.subtract(plant.state.pos_enu_m, start))) < 1e-6


def test_hover_px4_quadx_geometry() -> None:
    setup = load_setup("hover", overrides={"vehicle": "px4-quadx"})
    plant = Plant(setup)
    cmd = rotor_command_for_wrench(setup.vehicle, 1.8 * G, (0.0, 0.0, 0.0))
    for _ in range(1000):
        plant.advance_tick(cmd)
    assert np.max(np.abs(np.subtract(plant.state.pos_enu_m, (0.0, 0.0, 2.0)))) < 1e-6


@pytest.mark.parametrize("actuation", ["wrench", "rotors"])
def test_free_fall_matches_half_g_t_squared(actuation: str) -> None:
    setup = paper_quiet()
    plant = Plant(setup, actuation=actuation)
    n_rot = 4 if actuation == "rotors" else 0
    plant.reset(state=airborne(100.0, rotors=(0.0,) * n_rot))
    cmd = WrenchCommand(thrust_n=0.0) if actuation == "wrench" else RotorCommand(voltage_v=(0.0,) * 4)
    for _ in range(4000 * 2):
        plant.advance_tick(cmd)
    t = plant.t_s
    assert t == pytest.approx(2.0)
    assert plant.state.pos_enu_m[2] == pytest.approx(100.0 - 0.5 * G * t * t, abs=1e-9)
    assert plant.state.vel_enu_mps[2] == pytest.approx(-G * t, abs=1e-9)


def test_torque_free_spin_conserves_momentum_and_energy() -> None:
    inertia = (0.011, 0.023, 0.031)
    setup = load_setup("hover", overrides={"vehicle": {"inertia_kg_m2": list(inertia)}})
    plant = Plant(setup, actuation="wrench")
    omega0 = (0.4, 6.0, 0.3)  # near the intermediate axis: tumbling
    plant.reset(state=airborne(1e4, q=euler_to_quat((0.1, 0.2, 0.3)), omega=omega0))
    i = np.diag(inertia)

    def invariants() -> tuple[np.ndarray, float]:
        s = plant.state
        w = np.array(s.omega_body_rad_s)
        return np.array(quat_to_rotation(s.q_wxyz)) @ (i @ w), 0.5 * w @ i @ w

    l0, e0 = invariants()
    cmd = WrenchCommand(thrust_n=0.0)
    for _ in range(10 * 250):
        plant.advance_tick(cmd)
    l1, e1 = invariants()
    assert np.linalg.norm(l1 - l0) / np.linalg.norm(l0) < 1e-6
    assert abs(e1 - e0) / e0 < 1e-6
    assert abs(plant.state.omega_body_rad_s[1] - omega0[1]) > 1.0  # it really tumbled


def test_motor_step_response_time_constant() -> None:
    setup = load_setup("hover")
    motor = setup.vehicle.motor
    plant = Plant(setup)
    w0 = plant.state.rotor_speed_rad_s[0]
    u0 = steady_voltage(setup.vehicle, w0)
    w_target = w0 * 1.01
    u1 = steady_voltage(setup.vehicle, w_target)
    plant.reset(state=airborne(1e4, rotors=(w0,) * 4))
    tau = motor.time_constant_s(w0)
    assert 0.015 <= tau <= 0.040  # docs/design.md §3 item 5
    cmd = RotorCommand(voltage_v=(u1,) * 4)
    t63, prev = None, 0.0
    target = 1.0 - math.exp(-1.0)
    for _ in range(1000):
        plant.step_physics(cmd)
        frac = (plant.state.rotor_speed_rad_s[0] - w0) / (w_target - w0)
        if frac >= target:  # interpolate inside the step
            t63 = plant.t_s - plant.model.dt_s * (frac - target) / (frac - prev)
            break
        prev = frac
    assert t63 is not None
    assert t63 == pytest.approx(tau, rel=0.02)
    assert u0 < u1


def test_motor_constants_within_design() -> None:
    v = load_setup("hover").vehicle
    m = v.motor
    assert 0.016 <= m.yaw_coeff_m <= 0.06
    assert 4 * m.thrust_max_n / (3.5 * G) == pytest.approx(2.0, rel=0.01)
    # the maximum voltage's steady state is (just under) the speed limit
    assert steady_voltage(v, m.speed_max_rad_s) == pytest.approx(m.voltage_max_v, rel=0.002)
    for mass in (0.9, 1.8, 3.5):
        w = math.sqrt(mass * G / (4 * m.thrust_coeff_n_per_rad2_s2))
        assert 0.015 <= m.time_constant_s(w) <= 0.040


def test_rotor_speed_limits() -> None:
    setup = load_setup("hover")
    plant = Plant(setup)
    cmd = RotorCommand(voltage_v=(100.0,) * 4)  # clamped to voltage_max
    for _ in range(100):
        plant.advance_tick(cmd)
    assert max(plant.state.rotor_speed_rad_s) <= setup.vehicle.motor.speed_max_rad_s
    plant.reset()
    for _ in range(250):
        plant.advance_tick(RotorCommand(voltage_v=(-5.0,) * 4))
    assert min(plant.state.rotor_speed_rad_s) >= setup.vehicle.motor.speed_min_rad_s


def test_controls_mapping_voltage_and_speed() -> None:
    v = load_setup("hover", overrides={"vehicle": {"actuators": {"motor_order": [3, 2, 1, 0]}}}).vehicle
    cmd = rotor_command_from_controls(v, [0.5, 1.0, float("nan"), -1.0, 0.7])
    assert cmd.voltage_v == (0.0, 0.0, v.motor.voltage_max_v, 0.5 * v.motor.voltage_max_v)
    vs = load_setup("hover", overrides={"vehicle": {"actuators": {"command": "speed"}}}).vehicle
    cmd = rotor_command_from_controls(vs, [0.5] * 4)
    assert cmd.voltage_v[0] == pytest.approx(steady_voltage(vs, 0.5 * vs.motor.speed_max_rad_s))
    with pytest.raises(ValueError, match="need 4 controls, got 3"):
        rotor_command_from_controls(v, [0.1] * 3)


def test_wrong_command_kind_is_a_clear_error() -> None:
    plant = Plant(load_setup("hover"))
    with pytest.raises(TypeError, match="rotor actuation needs a RotorCommand, got WrenchCommand"):
        plant.advance_tick(WrenchCommand(thrust_n=1.0))
    with pytest.raises(ValueError, match="need 4 rotor voltages, got 2"):
        plant.advance_tick(RotorCommand(voltage_v=(1.0, 1.0)))


def test_reset_checks_the_rotor_count() -> None:
    plant = Plant(load_setup("hover"))
    with pytest.raises(ValueError, match="rotors actuation needs 4 rotor speeds in the state, got 0"):
        plant.reset(state=airborne())
    with pytest.raises(
        ValueError, match=r"a state on the ground needs z = 0 \(the ground plane\), got z = 2.0"
    ):
        Plant(load_setup("hover", overrides={"initial": {"on_ground": True}}))


def test_non_finite_command_holds_the_last_and_counts() -> None:
    setup = paper_quiet()
    plant = Plant(setup)
    plant.advance_tick(WrenchCommand(thrust_n=3.5 * G))
    plant.advance_tick(WrenchCommand(thrust_n=float("nan")))
    assert plant.invalid_commands == 1
    assert plant.last_command == WrenchCommand(thrust_n=3.5 * G, torque_body_nm=(0.0, 0.0, 0.0))
    rotors = Plant(load_setup("hover"))
    rotors.advance_tick(RotorCommand(voltage_v=(20.0, 5.0, -1.0, 7.0)))
    assert rotors.last_command == RotorCommand(voltage_v=(16.9, 5.0, 0.0, 7.0))
    assert all(math.isfinite(v) for v in plant.state.to_vector())


# --------------------------------------------------------------------------------------- ground contact


def test_ground_rest_takeoff_and_landing() -> None:
    setup = load_setup("interactive", overrides={"noise": "none"})
    plant = Plant(setup)
    assert plant.state.on_ground and plant.state.rotor_speed_rad_s == (0.0,) * 4
    v = setup.vehicle
    # idle and below-weight thrust: stays exactly on the ground, never sinks
    for cmd in (
        RotorCommand(voltage_v=(0.0,) * 4),
        rotor_command_for_wrench(v, 0.9 * 1.8 * G, (0.0, 0.0, 0.0)),
    ):
        for _ in range(500):
            plant.advance_tick(cmd)
            assert plant.state.pos_enu_m == (0.0, 0.0, 0.0)
        assert plant.state.on_ground
        imu = plant.sensors()
        assert imu.accel_frd_mps2 == pytest.approx((0.0, 0.0, -G), abs=1e-12)
    # thrust above weight: takes off
    for _ in range(250):
        plant.advance_tick(rotor_command_for_wrench(v, 1.2 * 1.8 * G, (0.0, 0.0, 0.0)))
    assert not plant.state.on_ground and plant.state.pos_enu_m[2] > 0.1
    # cut to below weight with a small tilt torque: falls back, lands level, keeps heading, rests
    plant.advance_tick(rotor_command_for_wrench(v, 0.5 * 1.8 * G, (0.001, 0.0, 0.0)))
    for _ in range(2000):
        plant.advance_tick(rotor_command_for_wrench(v, 0.5 * 1.8 * G, (0.0, 0.0, 0.0)))
    s = plant.state
    assert s.on_ground and s.pos_enu_m[2] == 0.0 and s.vel_enu_mps == (0.0, 0.0, 0.0)
    assert s.q_wxyz[1] == 0.0 and s.q_wxyz[2] == 0.0
    assert s.omega_body_rad_s == (0.0, 0.0, 0.0)


# --------------------------------------------------------------------------------------- sensors


@pytest.mark.parametrize("name", ["interactive", "hover"])
def test_sensors_at_rest(name: str) -> None:
    setup = load_setup(name, overrides={"noise": "none"})
    plant = Plant(setup)
    cmd = (
        RotorCommand(voltage_v=(0.0,) * 4)
        if plant.state.on_ground
        else rotor_command_for_wrench(setup.vehicle, 1.8 * G, (0.0, 0.0, 0.0))
    )
    for _ in range(50):
        plant.advance_tick(cmd)
    imu = plant.sensors()
    z = plant.state.pos_enu_m[2]
    assert imu.accel_frd_mps2 == pytest.approx((0.0, 0.0, -G), abs=1e-9)
    assert imu.gyro_frd_rad_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    home = plant.sensor_model.home
    assert imu.pressure_alt_m == pytest.approx(home.alt_m + z, abs=1e-6)
    assert imu.abs_pressure_hpa == pytest.approx(isa_pressure_hpa(home.alt_m + z))
    assert 940.0 < imu.abs_pressure_hpa < 960.0  # ~488 m AMSL
    gps = plant.gps()
    assert gps.alt_mm == round((home.alt_m + z) * 1000)
    assert gps.lat_deg_e7 == round(home.lat_deg * 1e7) and gps.lon_deg_e7 == round(home.lon_deg * 1e7)
    assert gps.vel_ned_cm_s == (0, 0, 0)
    # level, facing east (yaw 0 in ENU): the field's north component lies along body −y (FRD +... −y)
    # PX4 v1.14's world magnetic model at Zürich: 0.4813 G, inclination 63.118°, declination 3.058° E
    north, east, down = 0.2173, 0.0116, 0.4293
    assert imu.mag_frd_gauss == pytest.approx((east, -north, down), abs=1e-3)


def test_sensors_follow_attitude_and_rates() -> None:
    setup = load_setup("hover", overrides={"noise": "none"})
    plant = Plant(setup, actuation="wrench")
    q = euler_to_quat((0.0, 0.0, math.pi / 2))  # facing north: FLU x = north
    plant.reset(state=airborne(5.0, q=q, omega=(0.1, 0.2, 0.3)))
    imu = plant.sensors()
    assert imu.gyro_frd_rad_s == pytest.approx((0.1, -0.2, -0.3))
    assert imu.mag_frd_gauss[0] == pytest.approx(0.2173, abs=1e-3)
    gps = plant.gps()
    plant.reset(state=PlantState(pos_enu_m=(3.0, 4.0, 5.0), vel_enu_mps=(1.0, 2.0, -0.5), q_wxyz=q,
                                 omega_body_rad_s=(0.0, 0.0, 0.0)))  # fmt: skip
    gps = plant.gps()
    assert gps.vel_ned_cm_s == (200, 100, 50)
    assert gps.alt_mm == round((488.0 + 5.0) * 1000)


def test_realistic_noise_is_seeded_and_has_its_density() -> None:
    setup = load_setup("hover")
    a, b = Plant(setup, seed=7), Plant(setup, seed=7)
    cmd = rotor_command_for_wrench(setup.vehicle, 1.8 * G, (0.0, 0.0, 0.0))
    xs = []
    for _ in range(2000):
        a.advance_tick(cmd)
        b.advance_tick(cmd)
        ia, ib = a.sensors(), b.sensors()
        assert ia == ib
        xs.append(ia.gyro_frd_rad_s[0])
    rate = setup.scenario.rates.control_hz
    expected = setup.noise.gyro.noise_density * math.sqrt(rate)
    assert np.std(np.diff(xs)) / math.sqrt(2) == pytest.approx(expected, rel=0.1)
    assert Plant(setup, seed=8).sensors() != Plant(setup, seed=7).sensors()


# --------------------------------------------------------------------------------------- fast path, step, batched


@pytest.mark.parametrize("vehicle", ["paper-plus", "px4-quadx"])
@pytest.mark.parametrize("actuation", ["rotors", "wrench"])
def test_fast_rk4_equals_reference_bit_for_bit(vehicle: str, actuation: str) -> None:
    setup = load_setup("sitl-time-varying", overrides={"vehicle": vehicle})
    model = build_model(setup, actuation=actuation)
    k = dynamics.constants(model)
    air, ground = compile_rk4(model)
    inline = compile_rk4(model, inline=True)[0]
    rng = np.random.default_rng(5)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        x = [*rng.normal(size=6), *q, *rng.normal(0, 3, 3)]
        if actuation == "rotors":
            x += list(rng.uniform(0, 1000, 4))
            act = tuple(rng.uniform(0, 16.9, 4))
        else:
            act = (float(rng.uniform(0, 60)), *rng.normal(0, 0.2, 3))
        t = float(rng.uniform(0, 60))
        dist = dynamics.disturbance_samples(model, t, 1e-3)
        for fast, free in ((air, None), (ground, 0.0)):
            ref = dynamics.rk4(x, act, k, 1e-3, 1 / 1.8, dist, free, math.sqrt)
            assert fast(x, act, 1e-3, 1 / 1.8, dist) == ref
        assert inline(x, act, 1e-3, 1 / 1.8, t) == air(x, act, 1e-3, 1 / 1.8, dist)


@pytest.mark.parametrize("backend", ["auto", "reference"])
def test_pure_step_equals_plant(backend: str) -> None:
    setup = load_setup("sitl-time-varying")
    plant = Plant(setup, backend=backend)
    model = build_model(setup)
    state = plant.state
    cmd = rotor_command_for_wrench(setup.vehicle, 3.5 * G, (0.01, -0.02, 0.005))
    for i in range(300):
        state = step(model, state, cmd, t_s=i / 1000)
        plant.step_physics(cmd)
    assert state == plant.state


def _batched_vs_single(setup_name: str, n: int, seconds: float, actuation: str | None = None) -> float:
    setup = load_setup(setup_name)
    batch = BatchedPlant(setup, n, actuation=actuation)
    singles = [Plant(setup, actuation=actuation) for _ in range(n)]
    rng = np.random.default_rng(11)
    model = singles[0].model
    if model.actuation == "rotors":
        base = np.array(
            rotor_command_for_wrench(setup.vehicle, model.mass_at(0) * G, (0.0, 0.0, 0.0)).voltage_v
        )
        cmds = base[:, None] * (1.0 + 0.003 * rng.standard_normal((4, n)))
        make = lambda c: RotorCommand(voltage_v=tuple(c))  # noqa: E731
    else:
        cmds = np.vstack(
            [model.mass_at(0) * G * (1 + 0.01 * rng.standard_normal(n)), 1e-4 * rng.standard_normal((3, n))]
        )
        make = lambda c: WrenchCommand(thrust_n=c[0], torque_body_nm=tuple(c[1:]))  # noqa: E731
    ticks = int(seconds * setup.scenario.rates.control_hz)
    for _ in range(ticks):
        batch.advance_tick(cmds)
        for i, p in enumerate(singles):
            p.advance_tick(make(cmds[:, i]))
    assert batch.t_s == pytest.approx(seconds)
    err = 0.0
    for i, p in enumerate(singles):
        err = max(err, float(np.max(np.abs(np.array(p.state.to_vector()) - batch.x[:, i]))))
        assert p.state.on_ground == bool(batch.on_ground[i])
    return err


def test_batched_equals_single_short() -> None:
    assert _batched_vs_single("sitl-time-varying", 5, 1.0) <= 1e-12


@pytest.mark.slow
def test_batched_equals_single_over_10_s() -> None:
    assert _batched_vs_single("sitl-time-varying", 6, 10.0) <= 1e-12


@pytest.mark.slow
def test_batched_equals_single_wrench_over_10_s() -> None:
    assert _batched_vs_single("sitl-constant", 3, 10.0, actuation="wrench") <= 1e-12


def test_batched_rejects_bad_command_shape() -> None:
    batch = BatchedPlant(load_setup("hover"), 3)
    with pytest.raises(ValueError, match=r"command must have shape \(4, 3\), got \(4, 2\)"):
        batch.advance_tick(np.zeros((4, 2)))


# --------------------------------------------------------------------------------------- scenarios


def test_paper_profiles_equal_eqs_61_to_63() -> None:
    for name in ("paper-time-varying", "sitl-time-varying"):
        setup = load_setup(name)
        model = build_model(setup)
        scale = setup.scenario.disturbance.torque_scale
        for t in np.linspace(0.0, 60.0, 241):
            m = 3.5 if t < 20 else 1.8 if t < 40 else 0.9  # (eq. 61)
            assert model.mass_at(t) == m
            w = 0.15 * math.pi
            d_f = (0.15 * math.sin(w * t), 0.15 * math.cos(w * t), 0.15 * math.cos(w * t))  # (eq. 62)
            d_g = (0.25 * math.sin(w * t) + 0.15, 0.35 * math.cos(0.25 * math.pi * t) + 0.255,
                   0.55 * math.sin(w * t) + 0.2)  # (eq. 63)  # fmt: skip
            assert model.force_profile(t) == pytest.approx(d_f, abs=1e-12)
            assert model.torque_profile(t) == pytest.approx(tuple(scale * v for v in d_g), abs=1e-12)
    assert load_setup("paper-time-varying").scenario.disturbance.torque_scale == 1.0


def test_constant_cases() -> None:
    model = build_model(load_setup("paper-constant"))
    assert model.force_profile(13.0) == (0.35, 0.35, 0.45)
    assert model.torque_profile(13.0) == (0.25, 0.35, 0.15)
    assert build_model(load_setup("paper-constant-infeasible")).force_profile(0.0)[2] == 45.0


def test_ramp_and_gust() -> None:
    model = build_model(load_setup("alert-ramp"))
    assert model.force_profile(5.0) == (0.0, 0.0, 0.0)
    assert model.force_profile(20.0)[0] == pytest.approx(6.0)
    assert model.force_profile(50.0)[0] == pytest.approx(18.0)
    gust = {"disturbance": {"force_n": {"kind": "gust", "sigma": [0.5, 0.5, 0.1], "correlation_time_s": 2.0,
                                        "mean": [1.0, 0.0, 0.0]}}}  # fmt: skip
    setup = load_setup("hover", overrides=gust)
    a, b, c = Plant(setup, seed=3), Plant(setup, seed=3), Plant(setup, seed=4)
    cmd = rotor_command_for_wrench(setup.vehicle, 1.8 * G, (0.0, 0.0, 0.0))
    xs = []
    for _ in range(2500):
        for p in (a, b, c):
            p.advance_tick(cmd)
        xs.append(a.truth().d_f_n[0])
    assert a.state == b.state and a.state != c.state
    assert 0.2 < np.std(xs) < 1.0 and 0.0 < np.mean(xs) < 2.0
    with pytest.raises(ValueError, match="does not support gust"):
        BatchedPlant(setup, 2)
    shipped_gust = Plant(load_setup("sitl-gust"))
    truth = [shipped_gust.truth()]
    for _ in range(250):
        shipped_gust.advance_tick(rotor_command_for_wrench(setup.vehicle, 1.8 * G, (0.0, 0.0, 0.0)))
        truth.append(shipped_gust.truth())
    assert len({t.d_tau_nm for t in truth}) > 100 and len({t.d_f_n for t in truth}) > 100


REALISTIC = [n for n in shipped("scenarios") if load_setup(n).scenario.mode == "realistic"]


@pytest.mark.parametrize("name", REALISTIC)
def test_realistic_scenarios_within_authority(name: str) -> None:
    setup = load_setup(name)
    report = authority(setup.vehicle, setup.scenario)
    assert report.feasible, report


def test_authority_test_can_fail() -> None:
    setup = load_setup("sitl-time-varying")
    assert not authority(setup.vehicle, setup.scenario, torque_scale=1.0).feasible
    assert not authority(
        setup.vehicle, setup.scenario, torque_scale=0.2
    ).feasible  # the old provisional value
    assert 0.15 <= max_torque_scale(setup.vehicle, setup.scenario) < 0.17
    infeasible = load_setup("paper-constant-infeasible")
    assert not authority(infeasible.vehicle, infeasible.scenario).feasible
    strong = load_setup("sitl-gust", overrides={"disturbance": {"force_n": {"sigma": [6.0, 6.0, 6.0]}}})
    assert not authority(strong.vehicle, strong.scenario).feasible  # 3σ gusts beyond the rotors


def test_truth_fields() -> None:
    setup = load_setup("sitl-time-varying")
    plant = Plant(setup)
    for _ in range(250 * 21):
        plant.advance_tick(rotor_command_for_wrench(setup.vehicle, 1.8 * G, (0.0, 0.0, 0.0)))
    truth = plant.truth()
    assert truth.t_us == 21_000_000 and truth.t_s == 21.0
    assert truth.mass_kg == 1.8
    assert truth.d_tau_nm == pytest.approx(build_model(setup).torque_profile(21.0))


@pytest.mark.parametrize("name", ["sitl-time-varying", "alert-ramp", "paper-constant", "hover"])
def test_compiled_disturbance_and_accel_equal_reference(name: str) -> None:
    setup = load_setup(name)
    model = build_model(setup)
    samples, now = compile_disturbance(model), compile_disturbance(model, stages=False)
    accel = compile_accel(model)
    k = dynamics.constants(model)
    for t in np.linspace(0.0, 60.0, 97):
        assert samples(float(t), 1e-3) == dynamics.disturbance_samples(model, float(t), 1e-3)
        assert now(float(t), 0.0) == dynamics.disturbance_samples(model, float(t), 0.0)[:2]
    rng = np.random.default_rng(2)
    n_rot = model.n_rotors if model.actuation == "rotors" else 0
    for _ in range(100):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        x = [*rng.normal(size=6), *q, *rng.normal(size=3), *rng.uniform(0, 1000, n_rot)]
        act = tuple(rng.uniform(0, 16, 4))
        d_f, d_g = tuple(rng.normal(size=3)), tuple(rng.normal(size=3))
        ref = dynamics.accel_of(k, x, act, 1.8, d_f, d_g, False)
        assert accel(x, act, 1.0 / 1.8, d_f) == ref


def test_pure_acceleration_matches_sensor_specific_force() -> None:
    setup = load_setup("sitl-constant", overrides={"noise": "none"})
    plant = Plant(setup)
    cmd = rotor_command_for_wrench(setup.vehicle, 3.5 * G * 1.1, (0.0, 0.0, 0.0))
    plant.advance_tick(cmd)
    a = acceleration(plant.model, plant.state, cmd, t_s=plant.t_s)
    assert a == plant.truth().accel_enu_mps2
    f_flu = quat_rotate_inverse(plant.state.q_wxyz, (a[0], a[1], a[2] + G))
    assert plant.sensors().accel_frd_mps2 == pytest.approx(flu_to_frd(f_flu), abs=1e-12)


def test_readme_example_runs() -> None:
    text = (Path(physics.__file__).parent / "README.md").read_text()
    code = text.split("```python\n", 1)[1].split("```", 1)[0]
    namespace: dict[str, object] = {}
    exec(code, namespace)
    assert namespace["plant"].t_s == pytest.approx(1.0)  # type: ignore[attr-defined]
    assert abs(namespace["truth"].pos_enu_m[2] - 2.0) < 1e-6  # type: ignore[attr-defined]
