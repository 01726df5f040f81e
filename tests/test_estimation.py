"""The state estimator (firmware_bridge.estimation): contract, frames, accuracy on the plant and on a
synthetic moving trajectory, bias estimation, bad input, airborne initialisation."""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.control import VehicleState
from firmware_bridge.estimation import (
    FIELDS_ALL,
    FIELDS_RESET,
    AttitudeParams,
    Estimator,
    GpsInput,
    ImuInput,
    NavigationEstimator,
    NavigationParams,
    StateEstimate,
    TruthEstimator,
    attitude_from_accel_mag,
    gps_input_from_message,
    gps_input_from_sample,
    imu_input_from_message,
    imu_input_from_sample,
    make_estimator,
)
from quav_sitl.contracts.frames import (
    ZURICH,
    euler_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_rotate,
    quat_to_euler,
    rotation_to_quat,
)
from quav_sitl.contracts.params import load_noise, load_setup
from quav_sitl.physics import Plant, PlantState, RotorCommand, SensorModel, hover_speed, steady_voltage

DT = 1.0 / 250.0
G = 9.81


# ------------------------------------------------------------------------------------------ helpers


class Errors(NamedTuple):
    pos_h_m: float
    pos_z_m: float
    vel_mps: float
    tilt_deg: float
    yaw_deg: float


def _rms(values: list[float]) -> float:
    return math.sqrt(sum(v * v for v in values) / len(values))


def _attitude_errors_deg(q_true: tuple, q_est: tuple) -> tuple[float, float]:
    """Tilt (angle between the body z axes) and heading error (about world z) in degrees."""
    zt = quat_rotate(q_true, (0.0, 0.0, 1.0))
    ze = quat_rotate(q_est, (0.0, 0.0, 1.0))
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, sum(a * b for a, b in zip(zt, ze, strict=True))))))
    dq = quat_multiply(q_est, quat_conjugate(q_true))  # the error rotation in the world frame
    yaw = math.degrees(abs(2.0 * math.atan2(dq[3], dq[0])))
    return tilt, min(yaw, 360.0 - yaw)


class ErrorLog:
    def __init__(self, t0_s: float) -> None:
        self.t0_s = t0_s
        self.ph: list[float] = []
        self.pz: list[float] = []
        self.v: list[float] = []
        self.tilt: list[float] = []
        self.yaw: list[float] = []

    def add(self, t_s: float, est: StateEstimate, pos: tuple, vel: tuple, q: tuple) -> None:
        assert all(math.isfinite(v) for v in (*est.pos_enu_m, *est.vel_enu_mps, *est.q_wxyz))
        if t_s < self.t0_s:
            return
        self.ph.append(math.hypot(est.pos_enu_m[0] - pos[0], est.pos_enu_m[1] - pos[1]))
        self.pz.append(est.pos_enu_m[2] - pos[2])
        self.v.append(math.dist(est.vel_enu_mps, vel))
        tilt, yaw = _attitude_errors_deg(q, est.q_wxyz)
        self.tilt.append(tilt)
        self.yaw.append(yaw)

    def rms(self) -> Errors:
        return Errors(_rms(self.ph), _rms(self.pz), _rms(self.v), _rms(self.tilt), _rms(self.yaw))


def fly_plant_hover(
    *, noise: str, seed: int, duration_s: float, t0_s: float, calibrated: bool
) -> tuple[Errors, Plant, NavigationEstimator]:
    """The `hover` scenario held still by its steady rotor voltages (no disturbance), estimator on."""
    setup = dataclasses.replace(load_setup("hover"), noise=load_noise(noise))
    plant = Plant(setup, seed=seed)
    volts = steady_voltage(plant.model, hover_speed(setup.vehicle, setup.scenario.mass.mass_at(0.0)))
    command = RotorCommand(voltage_v=(volts,) * 4)
    offset = plant.sensor_model.biases["accel"] if calibrated else (0.0, 0.0, 0.0)
    est = NavigationEstimator(home=ZURICH, params=NavigationParams(accel_offset_flu_mps2=offset))
    log = ErrorLog(t0_s)
    while plant.t_s < duration_s:
        est.update_imu(imu_input_from_sample(plant.sensors(), float32=True), DT)
        if plant.gps_due:
            est.update_gps(gps_input_from_sample(plant.gps()))
        tr = plant.truth()
        log.add(plant.t_s, est.estimate(), tr.pos_enu_m, tr.vel_enu_mps, tr.q_wxyz)
        plant.advance_tick(command)
    return log.rms(), plant, est


class Kinematics(NamedTuple):
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    acc: tuple[float, float, float]
    q: tuple[float, float, float, float]


def lissajous(t: float) -> tuple[tuple, tuple, tuple, float]:
    """A smooth 3-D path (|a| up to ≈ 0.8 m/s²) with a slowly swinging heading."""
    w1, w2, w3 = 0.6, 0.45, 0.4
    pos = (2.0 * math.sin(w1 * t), 1.5 * math.sin(w2 * t + 0.5), 2.0 + 0.5 * math.sin(w3 * t))
    vel = (2.0 * w1 * math.cos(w1 * t), 1.5 * w2 * math.cos(w2 * t + 0.5), 0.5 * w3 * math.cos(w3 * t))
    acc = (-2.0 * w1 * w1 * math.sin(w1 * t), -1.5 * w2 * w2 * math.sin(w2 * t + 0.5),
           -0.5 * w3 * w3 * math.sin(w3 * t))  # fmt: skip
    return pos, vel, acc, 0.3 + 0.6 * math.sin(0.15 * t)


def flat_attitude(acc: tuple, yaw: float) -> tuple[float, float, float, float]:
    """A drag-free multirotor's attitude: body z along a + g·e3, heading ``yaw`` (ZYX)."""
    zx, zy, zz = acc[0], acc[1], acc[2] + G
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    cx, cy = math.cos(yaw), math.sin(yaw)
    yx, yy, yz = zy * 0.0 - zz * cy, zz * cx - zx * 0.0, zx * cy - zy * cx  # z × x_c
    n = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / n, yy / n, yz / n
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    return rotation_to_quat(((xx, yx, zx), (xy, yy, zy), (xz, yz, zz)))


def kinematics(t: float) -> Kinematics:
    pos, vel, acc, yaw = lissajous(t)
    return Kinematics(pos, vel, acc, flat_attitude(acc, yaw))


def body_rates(t: float, h: float = 1e-4) -> tuple[float, float, float]:
    """ω (FLU) = 2·vec(q* ⊗ q̇), q̇ by a central difference."""
    q0, q1, q2 = kinematics(t - h).q, kinematics(t).q, kinematics(t + h).q
    qd = tuple((b - a) / (2.0 * h) for a, b in zip(q0, q2, strict=True))
    w = quat_multiply(quat_conjugate(q1), qd)
    return (2.0 * w[1], 2.0 * w[2], 2.0 * w[3])


def fly_synthetic(*, noise: str, seed: int, duration_s: float, t0_s: float, calibrated: bool,
                  estimator: NavigationEstimator | None = None, start_s: float = 0.0) -> tuple[Errors, NavigationEstimator]:  # fmt: skip
    """The `lissajous` path with the plant's sensor models (no physics): sensors consistent with truth."""
    sensors = SensorModel(load_noise(noise), imu_rate_hz=250, gps_rate_hz=10, home=ZURICH)
    rng = np.random.default_rng(seed)
    sensors.reset(rng)
    offset = sensors.biases["accel"] if calibrated else (0.0, 0.0, 0.0)
    est = estimator or NavigationEstimator(home=ZURICH, params=NavigationParams(accel_offset_flu_mps2=offset))
    log = ErrorLog(t0_s)
    n = round((duration_s - start_s) * 250)
    k0 = round(start_s * 250)
    for k in range(k0, k0 + n):
        t_us = k * 4000
        t = t_us * 1e-6
        kin = kinematics(t)
        imu = sensors.imu(t_us, kin.pos, kin.q, body_rates(t), kin.acc, rng)
        est.update_imu(imu_input_from_sample(imu, float32=True), DT)
        if k % 25 == 0:
            est.update_gps(gps_input_from_sample(sensors.gps(t_us, kin.pos, kin.vel, rng)))
        log.add(t, est.estimate(), kin.pos, kin.vel, kin.q)
    return log.rms(), est


def _fresh_gps(t_us: int, pos: tuple = (0.0, 0.0, 2.0), vel: tuple = (0.0, 0.0, 0.0)) -> GpsInput:
    sensors = SensorModel(load_noise("none"), imu_rate_hz=250, gps_rate_hz=10, home=ZURICH)
    return gps_input_from_sample(sensors.gps(t_us, pos, vel, np.random.default_rng(0)))


def _still_imu(t_us: int, q: tuple = (1.0, 0.0, 0.0, 0.0), pos: tuple = (0.0, 0.0, 2.0)) -> ImuInput:
    sensors = SensorModel(load_noise("none"), imu_rate_hz=250, gps_rate_hz=10, home=ZURICH)
    return imu_input_from_sample(
        sensors.imu(t_us, pos, q, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), np.random.default_rng(0))
    )


# ------------------------------------------------------------------------------------------ contract


@pytest.mark.parametrize("source", ["estimate", "truth"])
def test_every_estimator_satisfies_the_contract(source: str) -> None:
    est = make_estimator(source, home=ZURICH)
    assert isinstance(est, Estimator)
    assert est.name == source
    assert not est.initialised
    for k in range(30):
        est.update_imu(_still_imu(k * 4000), DT)
        if k % 25 == 0:
            est.update_gps(_fresh_gps(k * 4000))
    if isinstance(est, TruthEstimator):
        est.update_truth((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    out = est.estimate()
    assert isinstance(out, StateEstimate)
    assert out.initialised and est.initialised
    assert out.t_us == 29 * 4000
    for field in ("pos_enu_m", "vel_enu_mps", "euler_rad", "omega_body_rad_s", "euler_rate_rad_s"):
        assert len(getattr(out, field)) == 3
    assert len(out.q_wxyz) == 4
    est.reset()
    assert not est.initialised and not est.estimate().initialised


def test_make_estimator_rejects_an_unknown_source() -> None:
    with pytest.raises(ValueError, match=r"^unknown state source 'ekf' \(expected one of estimate, truth\)$"):
        make_estimator("ekf")


def test_truth_estimator_passes_truth_through_and_rejects_nan() -> None:
    est = TruthEstimator()
    q = euler_to_quat((0.1, -0.2, 0.3))
    est.update_truth((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), q, (0.01, 0.02, 0.03))
    est.update_truth((math.nan, 2.0, 3.0), (0.1, 0.2, 0.3), q, (0.01, 0.02, 0.03))
    out = est.estimate()
    assert out.pos_enu_m == (1.0, 2.0, 3.0) and out.vel_enu_mps == (0.1, 0.2, 0.3)
    assert out.euler_rad == pytest.approx((0.1, -0.2, 0.3), abs=1e-12)
    assert out.omega_body_rad_s == (0.01, 0.02, 0.03)
    assert est.rejected_truth == 1 and out.rejected_gps == 1


def test_inputs_decode_from_pymavlink_messages() -> None:
    """HIL_SENSOR / HIL_GPS as pymavlink delivers them (float32 fields, integers) feed the estimator."""
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    imu = _still_imu(4000, q=euler_to_quat((0.2, 0.1, 0.5)))
    gps = _fresh_gps(4000)
    msg = mavlink.MAVLink_hil_sensor_message(imu.time_usec, *imu[1:14], FIELDS_ALL, 0)
    gmsg = mavlink.MAVLink_hil_gps_message(gps.time_usec, 3, gps.lat, gps.lon, gps.alt, gps.eph, gps.epv, 0,
                                           gps.vn, gps.ve, gps.vd, 65535, 10, 0, 0)  # fmt: skip
    decoded = mav.parse_buffer(msg.pack(mav) + gmsg.pack(mav))
    assert decoded is not None and len(decoded) == 2
    imu_in, gps_in = imu_input_from_message(decoded[0]), gps_input_from_message(decoded[1])
    assert imu_in.xacc == pytest.approx(imu.xacc, rel=1e-6) and imu_in.fields_updated == FIELDS_ALL
    assert gps_in == gps._replace(vel=0, cog=65535, satellites_visible=10)
    est = NavigationEstimator(home=ZURICH)
    est.update_imu(imu_in, DT)
    est.update_imu(imu_in._replace(time_usec=8000), DT)
    est.update_gps(gps_in)
    out = est.estimate()
    assert out.initialised
    assert out.euler_rad == pytest.approx((0.2, 0.1, 0.5), abs=1e-5)
    assert out.pos_enu_m == pytest.approx((0.0, 0.0, 2.0), abs=0.02)


# ------------------------------------------------------------------------------------------ frames


@pytest.mark.parametrize(
    "euler",
    [(0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2), (0.3, 0.0, 0.0), (0.0, 0.3, 0.0), (0.25, -0.35, 2.5),
     (-0.6, 0.4, -2.9), (0.1, 1.2, 1.0)],
)  # fmt: skip
def test_known_tilt_and_heading_give_the_right_euler_angles(euler: tuple) -> None:
    """A vehicle held still at ZYX Euler angles (ENU world, FLU body): FRD sensors → the same angles."""
    est = NavigationEstimator(home=ZURICH)
    est.update_imu(_still_imu(0, q=euler_to_quat(euler)), DT)
    out = est.estimate()
    assert out.euler_rad == pytest.approx(euler, abs=1e-6)
    assert out.attitude_valid is False  # still in its start-up phase


@settings(max_examples=60, deadline=None)
@given(
    roll=st.floats(-3.1, 3.1), pitch=st.floats(-1.4, 1.4), yaw=st.floats(-3.1, 3.1),
    declination_deg=st.floats(-20.0, 20.0),
)  # fmt: skip
def test_triad_recovers_any_attitude(roll: float, pitch: float, yaw: float, declination_deg: float) -> None:
    """Noise-free FLU specific force and field of any attitude → TRIAD gives that attitude back."""
    q = euler_to_quat((roll, pitch, yaw))
    d = math.radians(declination_deg)
    h, z = 0.216, 0.43  # horizontal and down components (gauss)
    field_enu = (h * math.sin(d), h * math.cos(d), -z)
    accel = quat_rotate(quat_conjugate(q), (0.0, 0.0, G))
    mag = quat_rotate(quat_conjugate(q), field_enu)
    q_est = attitude_from_accel_mag(accel, mag, declination_rad=d)
    dq = quat_multiply(quat_conjugate(q), q_est)
    assert abs(dq[0]) == pytest.approx(1.0, abs=1e-9)


def test_frame_conventions_by_hand() -> None:
    """Nose east (ψ = 0 in ENU), level: FRD accel (0, 0, −g); north is FLU +y (left), so FRD −y."""
    north, east, down = 0.2, 0.0, 0.4  # gauss, no declination
    level_east = ImuInput(0, 0.0, 0.0, -G, 0.0, 0.0, 0.0, xmag=east, ymag=-north, zmag=down)
    q = attitude_from_accel_mag((0.0, 0.0, G), (east, north, -down), declination_rad=0.0)
    assert quat_to_euler(q) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    est = NavigationEstimator(home=ZURICH, attitude=AttitudeParams(declination_rad=0.0))
    est.update_imu(level_east, DT)
    assert est.estimate().euler_rad == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    # nose north (ψ = +90° in ENU): the field's north component is along body +x
    est.reset()
    est.update_imu(level_east._replace(xmag=north, ymag=0.0), DT)
    assert est.estimate().euler_rad == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-12)
    # roll +0.2 rad (FLU: about +x, left side up)
    q_roll = euler_to_quat((0.2, 0.0, 0.0))
    up_body = quat_rotate(quat_conjugate(q_roll), (0.0, 0.0, G))
    assert up_body[1] > 0.0  # FLU: rolling about +x tilts "up" towards body +y (left)
    est.reset()
    est.update_imu(_still_imu(0, q=q_roll), DT)
    assert est.estimate().euler_rad[0] == pytest.approx(0.2, abs=1e-6)
    # a gyro reading about FRD +z (yaw right, clockwise from above) is a negative ENU yaw rate
    est.update_imu(_still_imu(4000, q=q_roll)._replace(zgyro=0.1), DT)
    assert est.estimate().omega_body_rad_s[2] == pytest.approx(-0.1, abs=1e-6)


# ------------------------------------------------------------------------------------------ accuracy


def test_noise_free_sensors_give_a_near_exact_estimate() -> None:
    """The moving path from t = 0 (the start-up TRIAD is off by the ~5° of acceleration; its transient
    decays through the bias integrator's slow mode, τ ≈ 9 s), errors from 30 s to 50 s."""
    err, est = fly_synthetic(noise="none", seed=1, duration_s=50.0, t0_s=30.0, calibrated=False)
    print("none, moving:", err)
    assert err.pos_h_m < 0.01 and err.pos_z_m < 0.01  # GPS quantisation: 1e-7° ≈ 1 cm, 1 mm
    assert err.vel_mps < 0.01
    assert err.tilt_deg < 0.05 and err.yaw_deg < 0.1
    assert est.rejected_imu == 0 and est.rejected_gps == 0


@pytest.mark.parametrize("calibrated", [True, False])
def test_hover_on_the_plant_with_realistic_noise(calibrated: bool) -> None:
    """`hover` (seed 1) held by its steady rotor voltages; errors from 20 s to 40 s."""
    err, plant, est = fly_plant_hover(
        noise="realistic", seed=1, duration_s=40.0, t0_s=20.0, calibrated=calibrated
    )
    print(f"hover, calibrated={calibrated}:", err)
    assert plant.truth().pos_enu_m == pytest.approx((0.0, 0.0, 2.0), abs=1e-3)  # it did hold still
    assert err.pos_h_m < 0.2 and err.pos_z_m < 0.2
    assert err.vel_mps < 0.08
    b = plant.sensor_model.biases["accel"]
    floor_deg = math.degrees(
        math.hypot(b[0], b[1]) / G
    )  # unobservable: a horizontal accel bias looks like tilt
    if calibrated:
        assert err.tilt_deg < 1.0 and err.yaw_deg < 1.0
    else:
        assert floor_deg > 2.0  # seed 1 has a large turn-on bias (0.49, 0.22) m/s²
        assert abs(err.tilt_deg - floor_deg) < 0.6
        assert err.yaw_deg < 2.2 * floor_deg  # tilt error → heading error through the 63° inclination
    assert est.rejected_imu == 0 and est.rejected_gps == 0


@pytest.mark.parametrize("seed", [1, 2])
def test_moving_trajectory_with_realistic_noise(seed: int) -> None:
    """The lissajous path (|a| ≤ 0.8 m/s², heading swinging ±34°), calibrated accelerometer, 20–60 s."""
    err, _ = fly_synthetic(noise="realistic", seed=seed, duration_s=60.0, t0_s=20.0, calibrated=True)
    print(f"moving, seed {seed}:", err)
    assert err.pos_h_m < 0.3 and err.pos_z_m < 0.3
    assert err.vel_mps < 0.1
    assert err.tilt_deg < 1.0 and err.yaw_deg < 1.0


def test_moving_trajectory_uncalibrated_stays_within_the_bias_floor() -> None:
    sensors = SensorModel(load_noise("realistic"), imu_rate_hz=250, gps_rate_hz=10, home=ZURICH)
    sensors.reset(np.random.default_rng(2))
    b = sensors.biases["accel"]
    floor_deg = math.degrees(math.hypot(b[0], b[1]) / G)
    err, _ = fly_synthetic(noise="realistic", seed=2, duration_s=60.0, t0_s=20.0, calibrated=False)
    print(f"moving, uncalibrated, floor {floor_deg:.2f}°:", err)
    assert err.pos_h_m < 0.3 and err.vel_mps < 0.1
    assert err.tilt_deg < floor_deg + 0.5


def test_gyro_bias_converges() -> None:
    """A constant gyro bias of (0.02, −0.015, 0.01) rad/s (≈ 1 °/s) on perfect sensors: estimated within 5 %."""
    bias = (0.02, -0.015, 0.01)  # FLU
    est = NavigationEstimator(home=ZURICH)
    q = euler_to_quat((0.1, -0.05, 0.7))
    imu = _still_imu(0, q=q)._replace(xgyro=bias[0], ygyro=-bias[1], zgyro=-bias[2])
    gps = _fresh_gps(0)
    for k in range(250 * 60):
        est.update_imu(imu._replace(time_usec=k * 4000), DT)
        if k % 25 == 0:
            est.update_gps(gps._replace(time_usec=k * 4000))
    out = est.estimate()
    assert out.gyro_bias_flu_rad_s == pytest.approx(bias, abs=0.001)
    assert out.omega_body_rad_s == pytest.approx((0.0, 0.0, 0.0), abs=0.001)
    tilt, yaw = _attitude_errors_deg(q, out.q_wxyz)
    assert tilt < 0.1 and yaw < 0.1


# ------------------------------------------------------------------------------------------ bad input


def test_nan_and_inf_inputs_are_counted_and_ignored() -> None:
    est = NavigationEstimator(home=ZURICH)
    for k in range(50):
        est.update_imu(_still_imu(k * 4000), DT)
        if k % 25 == 0:
            est.update_gps(_fresh_gps(k * 4000))
    before = est.estimate()
    good = _still_imu(50 * 4000)
    bad_imu = [good._replace(xacc=math.nan), good._replace(zgyro=math.inf), good._replace(ymag=-math.inf),
               good._replace(pressure_alt=math.nan), good._replace(xgyro=1e6), good._replace(time_usec=math.nan)]  # fmt: skip
    for sample in bad_imu:
        est.update_imu(sample, DT)
    for dt in (math.nan, math.inf, 0.0, -DT, 5.0):
        est.update_imu(good, dt)
    gps = _fresh_gps(50 * 4000)
    bad_gps = [gps._replace(lat=math.nan), gps._replace(vn=math.inf), gps._replace(alt=math.nan),
               gps._replace(fix_type=1), gps._replace(lat=2_000_000_000)]  # fmt: skip
    for sample in bad_gps:
        est.update_gps(sample)
    after = est.estimate()
    assert after.rejected_imu == len(bad_imu) + 5
    assert after.rejected_gps == len(bad_gps)
    assert after._replace(rejected_imu=0, rejected_gps=0) == before._replace(rejected_imu=0, rejected_gps=0)
    est.update_imu(good, DT)
    assert est.estimate().t_us == 50 * 4000 and all(math.isfinite(v) for v in est.estimate().pos_enu_m)


def test_an_outlier_fix_is_gated_and_a_persistent_jump_resets_to_gps() -> None:
    est = NavigationEstimator(home=ZURICH)
    k = 0
    imu, gps = _still_imu(0), _fresh_gps(0)
    for k in range(250 * 5):
        est.update_imu(imu._replace(time_usec=k * 4000), DT)
        if k % 25 == 0:
            est.update_gps(gps._replace(time_usec=k * 4000))
    est.update_gps(_fresh_gps(k * 4000, pos=(50.0, 0.0, 2.0)))  # one wild fix
    assert est.estimate().rejected_gps == 1
    assert est.estimate().pos_enu_m == pytest.approx((0.0, 0.0, 2.0), abs=0.05)
    imu, gps = _still_imu(0, pos=(20.0, 0.0, 2.0)), _fresh_gps(0, pos=(20.0, 0.0, 2.0))
    for j in range(1, 250 * 4):  # the vehicle "teleports" (a plant reset without the reset bit)
        t = (k + j) * 4000
        est.update_imu(imu._replace(time_usec=t), DT)
        if (k + j) % 25 == 0:
            est.update_gps(gps._replace(time_usec=t))
    assert est.estimate().pos_enu_m == pytest.approx((20.0, 0.0, 2.0), abs=0.1)


def test_no_initialisation_in_free_fall() -> None:
    est = NavigationEstimator(home=ZURICH)
    est.update_imu(ImuInput(0, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0), DT)
    assert not est.attitude.initialised and est.estimate().rejected_imu == 0
    est.update_imu(_still_imu(4000), DT)
    assert est.attitude.initialised
    with pytest.raises(ValueError, match=r"^attitude_from_accel_mag needs a non-zero specific force$"):
        attitude_from_accel_mag((0.0, 0.0, 0.0), None, declination_rad=0.0)


def test_reset_bit_restarts_the_estimator() -> None:
    est = NavigationEstimator(home=ZURICH)
    for k in range(30):
        est.update_imu(_still_imu(k * 4000), DT)
        if k % 25 == 0:
            est.update_gps(_fresh_gps(k * 4000))
    assert est.initialised
    est.update_imu(_still_imu(0)._replace(fields_updated=FIELDS_ALL | FIELDS_RESET), DT)
    assert est.resets == 1 and not est.initialised and est.attitude.initialised


def test_accel_and_gyro_only_sensors_keep_the_heading_from_the_gyro() -> None:
    """A third-party simulator that sets only the accel and gyro groups: no mag, no baro."""
    est = NavigationEstimator(home=ZURICH)
    imu = _still_imu(0, q=euler_to_quat((0.1, 0.0, 0.0)))._replace(fields_updated=0b111111, xmag=math.nan)
    for k in range(500):
        est.update_imu(imu._replace(time_usec=k * 4000), DT)
    out = est.estimate()
    assert out.euler_rad == pytest.approx((0.1, 0.0, 0.0), abs=1e-4)  # yaw defaults to 0 without a field
    assert out.rejected_imu == 0 and not out.initialised


# ------------------------------------------------------------------------------------------ airborne start


@pytest.mark.parametrize("euler", [(0.35, -0.2, 2.0), (-0.25, 0.3, -1.2)])
def test_airborne_tilted_start_recovers_attitude_position_and_velocity(euler: tuple) -> None:
    """Restarted mid-flight (docs/design.md §5), tilted ~20° and held still against wind, realistic noise,
    accelerometer calibrated: attitude within 4° from the first sample (TRIAD from accel + mag; one sample's
    magnetometer noise is ≈ 1.7° of heading) and within 1° after 0.5 s (start-up gains), position within
    1 m and velocity within 0.3 m/s from the first fix; within 1° / 0.3 m / 0.1 m/s after 10 s."""
    sensors = SensorModel(load_noise("realistic"), imu_rate_hz=250, gps_rate_hz=10, home=ZURICH)
    rng = np.random.default_rng(7)
    sensors.reset(rng)
    est = NavigationEstimator(
        home=ZURICH, params=NavigationParams(accel_offset_flu_mps2=sensors.biases["accel"])
    )
    q = euler_to_quat(euler)
    pos, vel = (30.0, -12.0, 15.0), (0.0, 0.0, 0.0)
    k0 = 250 * 400  # sim time 400 s: nothing about the estimator starts at zero
    for k in range(k0, k0 + 250 * 10 + 1):
        t_us = k * 4000
        est.update_imu(
            imu_input_from_sample(sensors.imu(t_us, pos, q, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), rng)), DT
        )
        if k in (k0, k0 + 125):
            tilt, yaw = _attitude_errors_deg(q, est.estimate().q_wxyz)
            assert (tilt < 4.0 and yaw < 4.0) if k == k0 else (tilt < 1.0 and yaw < 1.0)
        if k % 25 == 0:
            est.update_gps(gps_input_from_sample(sensors.gps(t_us, pos, vel, rng)))
            if k == k0:
                out = est.estimate()
                assert out.initialised and out.position_valid
                assert math.dist(out.pos_enu_m, pos) < 1.0 and math.dist(out.vel_enu_mps, vel) < 0.3
    out = est.estimate()
    tilt, yaw = _attitude_errors_deg(q, out.q_wxyz)
    assert tilt < 1.0 and yaw < 1.0
    assert math.dist(out.pos_enu_m, pos) < 0.3 and math.dist(out.vel_enu_mps, vel) < 0.1
    assert out.attitude_valid and out.position_valid


def test_airborne_start_while_moving_converges() -> None:
    """Restart at t = 30 s on the moving path (accelerating, so the first TRIAD is off by up to ~5°)."""
    est = NavigationEstimator(home=ZURICH)
    err, est = fly_synthetic(noise="none", seed=1, duration_s=60.0, t0_s=45.0, calibrated=False, estimator=est,
                             start_s=30.0)  # fmt: skip
    print("restart while moving, 15-30 s after:", err)
    assert err.pos_h_m < 0.02 and err.vel_mps < 0.02 and err.tilt_deg < 0.2 and err.yaw_deg < 0.3


def test_position_times_out_without_gps() -> None:
    est = NavigationEstimator(home=ZURICH)
    imu = _still_imu(0)
    for k in range(250 * 3):
        est.update_imu(imu._replace(time_usec=k * 4000), DT)
        if k == 0:
            est.update_gps(_fresh_gps(0))
        if k == 200:
            assert est.estimate().position_valid
    out = est.estimate()
    assert out.initialised and not out.position_valid
    assert out.pos_enu_m == pytest.approx((0.0, 0.0, 2.0), abs=0.05)  # baro holds height, accel the rest


# ------------------------------------------------------------------------------------------ closed loop


class EstimatorLink:
    """Flies the controller on the estimator (the plant's sensors through the HIL_SENSOR/HIL_GPS field
    types), logging the estimator's errors against truth."""

    def __init__(self, *, calibrated: bool, t0_s: float) -> None:
        self.calibrated = calibrated
        self.est: NavigationEstimator | None = None
        self.log = ErrorLog(t0_s)
        self.true_pos: list[tuple[float, float, float]] = []

    def observe(self, plant: Plant, state: PlantState, *, armed: bool) -> VehicleState:
        if self.est is None:
            offset = plant.sensor_model.biases["accel"] if self.calibrated else (0.0, 0.0, 0.0)
            self.est = NavigationEstimator(home=ZURICH, params=NavigationParams(accel_offset_flu_mps2=offset))
        est = self.est
        est.update_imu(imu_input_from_sample(plant.sensors(), float32=True), DT)
        if plant.gps_due:
            est.update_gps(gps_input_from_sample(plant.gps()))
        out = est.estimate()
        self.log.add(plant.t_s, out, state.pos_enu_m, state.vel_enu_mps, state.q_wxyz)
        self.true_pos.append(state.pos_enu_m)
        return VehicleState(plant.t_us / 1e6, out.pos_enu_m, out.vel_enu_mps, out.euler_rad, out.euler_rate_rad_s,
                            out.omega_body_rad_s, armed=armed, on_ground=state.on_ground)  # fmt: skip


def fly_on(link: EstimatorLink, scenario: str) -> tuple[np.ndarray, np.ndarray]:
    """Fly ``scenario``'s own trajectory with the SMC, allocation and rotor path in process, the controller
    seeing the vehicle through ``link``; the time and reference of every control tick."""
    from firmware_bridge.control import make_controller
    from firmware_bridge.control.allocation import Allocator
    from firmware_bridge.trajectories import from_params
    from quav_sitl.physics import rotor_command_from_controls

    setup = load_setup(scenario)
    sc, vehicle = setup.scenario, setup.vehicle
    rate = sc.rates.control_hz
    ctrl = make_controller("smc", gains=setup.gains, vehicle=vehicle, rate_hz=rate, mode=sc.mode)
    ctrl.reset()
    plant, traj, allocator = Plant(setup), from_params(sc.reference), Allocator(vehicle)
    armed, off = sc.autostart, (0.0,) * len(vehicle.rotors)
    t, ref = [], []
    st = plant.state
    for _ in range(round(sc.duration_s * rate)):
        state = link.observe(plant, st, armed=armed)
        r = traj.sample(state.t_s)
        cmd = ctrl.update(state, r)
        controls = allocator.allocate(cmd.u1_n, cmd.torque_flu_nm).controls if armed else off
        t.append(plant.t_s)
        ref.append(r.pos_enu_m)
        st = plant.advance_tick(rotor_command_from_controls(vehicle, controls))
        assert all(abs(v) < 1.0e6 for v in st.pos_enu_m), f"diverged at t = {plant.t_s:.3f} s"
    return np.array(t), np.array(ref)


@pytest.mark.slow
@pytest.mark.parametrize("calibrated", [True, False])
def test_sitl_time_varying_flown_on_the_estimator(calibrated: bool) -> None:
    """`sitl-time-varying` (rotors, eqs. 62–63 disturbances, mass 3.5 → 1.8 → 0.9 kg, realistic noise) flown
    in closed loop by the SMC on this estimator: the estimator's errors (10–60 s) and the true tracking
    error (truth vs reference, excluding the first 5 s and the 5 s after each mass step)."""
    link = EstimatorLink(calibrated=calibrated, t0_s=10.0)
    t, ref = fly_on(link, "sitl-time-varying")
    err = link.log.rms()
    true_pos = np.array(link.true_pos)
    assert true_pos.shape == ref.shape
    keep = (t >= 5.0) & ~((t >= 20.0) & (t < 25.0)) & ~((t >= 40.0) & (t < 45.0))
    tracking = float(np.sqrt(np.mean(np.sum((true_pos[keep] - ref[keep]) ** 2, axis=1))))
    print(
        f"sitl-time-varying on the estimator, calibrated={calibrated}: {err}, tracking RMS {tracking:.3f} m"
    )
    assert err.pos_h_m < 0.3 and err.pos_z_m < 0.3 and err.vel_mps < 0.1
    if calibrated:
        assert err.tilt_deg < 1.0 and err.yaw_deg < 1.5
    assert tracking < 0.2  # the target (docs/design.md / issue 5 "Show"), truth vs reference
