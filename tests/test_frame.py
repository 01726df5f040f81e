"""Issue 18: the firmware's frame (origin from the first fix), synthesised sensors, gains from the airframe."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest
from foreign_sim import FOREIGN_HOME, ForeignSim, fly_in_process

from firmware_bridge.control import airframe
from firmware_bridge.estimation.frame import LocalFrame, describe, distance_m
from firmware_bridge.estimation.protocol import ImuInput
from firmware_bridge.estimation.synthetic import (
    GroundTruth,
    SensorSynthesiser,
    isa_altitude_m,
    isa_pressure_pa,
)
from firmware_bridge.estimation.truth import TruthEstimator
from firmware_bridge.flight import FlightSoftware
from firmware_bridge.lockstep.loopback import fly_loopback
from firmware_bridge.trajectories import Hover, Setpoints, Shifted, shifted
from quav_sitl.contracts import frames, geomag
from quav_sitl.contracts.params import load_gains, load_setup, load_vehicle
from quav_sitl.lockstep import codec

FOREIGN_VEHICLE = str(Path(__file__).parent / "foreign_quad.toml")
HOME = frames.ZURICH


def _e7(point: frames.GeoPoint) -> tuple[int, int, int]:
    return round(point.lat_deg * 1e7), round(point.lon_deg * 1e7), round(point.alt_m * 1000)


def foreign_setup(yaw_rad: float = math.pi / 2, duration_s: float = 40.0):
    """Our firmware's scenario for the foreign double: hover 1.5 m above the start, its airframe."""
    return load_setup(
        "hover",
        overrides={
            "vehicle": FOREIGN_VEHICLE, "noise": "none", "duration_s": duration_s,
            "initial": {"pos_enu_m": [0.0, 0.0, 0.0], "on_ground": True, "euler_rad": [0.0, 0.0, yaw_rad]},
            "reference": {"kind": "hover", "pos_enu_m": [0.0, 0.0, 1.5], "yaw_rad": yaw_rad},
            "mass": {"times_s": [0.0], "values_kg": [1.0]},
        },
    )  # fmt: skip


# ------------------------------------------------------------------ the frame


def test_the_origin_is_the_first_valid_fix_and_references_stay_at_home() -> None:
    frame = LocalFrame(HOME)
    start = frames.enu_to_geodetic(HOME, (1.0, -0.5, 2.0))
    assert not frame.offer_gps(2, *_e7(start))  # no 3-D fix: not an origin
    assert not frame.offer_state(*_e7(HOME))  # a HIL_GPS came: truth does not set the origin
    assert frame.offer_gps(3, *_e7(start))
    assert frame.origin_source == "HIL_GPS" and frame.refusal is None
    assert frame.origin.lat_deg == pytest.approx(start.lat_deg, abs=1e-7)
    assert frame.datum is HOME  # anchored at home: the identity path, our plant's frame exactly
    assert frame.reference_offset_enu_m == (0.0, 0.0, 0.0)
    assert frame.origin_enu_m() == pytest.approx((1.0, -0.5, 2.0), abs=0.01)


def test_without_gps_the_first_ground_truth_is_the_origin() -> None:
    frame = LocalFrame(HOME, anchor="start", initial_enu_m=(0.5, 0.0, 2.0))
    assert frame.offer_state(*_e7(FOREIGN_HOME))
    assert frame.origin_source == "HIL_STATE_QUATERNION"
    assert frame.datum == frame.origin  # anchored at the start: positions about the start point
    assert frame.reference_offset_enu_m == (-0.5, -0.0, -2.0)  # the initial position maps onto it
    assert frame.refusal is None  # no home to be far from


def test_a_first_fix_far_from_home_is_refused_naming_both_points() -> None:
    frame = LocalFrame(HOME)
    frame.offer_gps(3, *_e7(FOREIGN_HOME))
    assert frame.refusal is not None
    assert describe(FOREIGN_HOME) in frame.refusal and describe(HOME) in frame.refusal
    assert frame.datum == frame.origin  # positions stay sane: about where the vehicle is
    near = LocalFrame(HOME)
    near.offer_gps(3, *_e7(frames.enu_to_geodetic(HOME, (9000.0, 0.0, 0.0))))
    assert near.refusal is None
    assert distance_m(HOME, frames.enu_to_geodetic(HOME, (3000.0, 4000.0, 0.0))) == pytest.approx(
        5000.0, rel=1e-3
    )


def test_shifted_references_and_the_identity_path() -> None:
    hover = Hover((1.0, 2.0, 3.0))
    assert shifted(hover, (0.0, 0.0, 0.0)) is hover
    assert shifted(hover, (-0.0, 0.0, -0.0)) is hover
    moved = shifted(hover, (-1.0, 0.5, -3.0))
    assert isinstance(moved, Shifted) and moved.sample(4.0).pos_enu_m == (0.0, 2.5, 0.0)
    steps = Setpoints((0.0, 2.0), ((0.0, 0.0, 1.0), (1.0, 0.0, 1.0)))
    assert steps.sample(1.999).pos_enu_m == (0.0, 0.0, 1.0) and steps.sample(2.0).pos_enu_m == (1.0, 0.0, 1.0)


def test_our_own_flight_uses_no_conversion_at_all() -> None:
    run = fly_loopback(
        load_setup("sitl-time-varying", overrides={"duration_s": 1.0}), state_source="estimate"
    )
    assert "ticks_awaiting_origin" not in run.counters and "takeoff_refused" not in run.counters
    setup = load_setup("sitl-time-varying", overrides={"duration_s": 1.0})
    fw = FlightSoftware(setup)
    assert fw.frame.anchor == "home" and fw.home is HOME


# ------------------------------------------------------------------ synthesised sensors


class _State:
    def __init__(
        self, t_us: int, point: frames.GeoPoint, q_ned_frd=(1.0, 0.0, 0.0, 0.0), vel=(0, 0, 0)
    ) -> None:
        self.time_usec = t_us
        self.lat, self.lon, self.alt = _e7(point)
        self.vx, self.vy, self.vz = vel
        self.attitude_quaternion = list(q_ned_frd)


def test_synthesised_gps_mag_and_baro_follow_px4s_simulation_modules() -> None:
    synth = SensorSynthesiser(np.random.default_rng(5))
    point = frames.GeoPoint(40.0, -74.3, 120.0)
    truth = GroundTruth(_State(0, point))
    fixes = [synth.gps(t, truth) for t in range(0, 10_000_000, 4000)]
    fixes = [f for f in fixes if f is not None]
    assert len(fixes) == 80  # 8 Hz
    east = [
        frames.geodetic_to_enu(point, frames.GeoPoint(f.lat * 1e-7, f.lon * 1e-7, f.alt * 1e-3))
        for f in fixes
    ]
    assert np.std([e[0] for e in east]) == pytest.approx(0.2, rel=0.3)
    assert np.std([e[2] for e in east]) == pytest.approx(0.5, rel=0.3)
    imu = ImuInput(0, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, fields_updated=codec.FIELDS_ACCEL | codec.FIELDS_GYRO)
    mags, baros = [], []
    for t in range(0, 2_000_000, 4000):
        filled = synth.fill(imu._replace(time_usec=t), truth)
        if filled.fields_updated & codec.FIELDS_MAG:
            mags.append((filled.xmag, filled.ymag, filled.zmag))
        if filled.fields_updated & codec.FIELDS_BARO:
            baros.append(filled.pressure_alt)
    assert len(mags) == 100 and len(baros) == 40  # 50 Hz and 20 Hz
    # level, facing north: the body field is the world model's NED field at this place (not Zürich's)
    assert np.mean(mags, axis=0) == pytest.approx(geomag.field_ned_gauss(40.0, -74.3), abs=0.01)
    assert np.mean(baros) == pytest.approx(120.0, abs=0.05)
    assert isa_altitude_m(isa_pressure_pa(488.0)) == pytest.approx(488.0, abs=1e-6)
    again = SensorSynthesiser(np.random.default_rng(5))
    assert again.gps(0, truth) == SensorSynthesiser(np.random.default_rng(5)).gps(0, truth)  # seeded


def test_body_rates_come_from_the_gyro_never_from_the_state_message() -> None:
    est = TruthEstimator()
    imu = ImuInput(1000, 0.0, 0.0, -9.8, 0.1, 0.2, 0.3, fields_updated=codec.FIELDS_ACCEL | codec.FIELDS_GYRO)
    est.update_imu(imu, 0.004)
    est.update_truth((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))  # no rates given: the gyro's
    assert est.estimate().omega_body_rad_s == pytest.approx((0.1, -0.2, -0.3))  # FRD → FLU
    est.update_truth((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.5, 0.5, 0.5))  # ODOMETRY's
    assert est.estimate().omega_body_rad_s == (0.5, 0.5, 0.5)


def test_the_firmware_says_once_where_each_quantity_comes_from(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="quav.controller.firmware")
    fw = FlightSoftware(foreign_setup(duration_s=3.0), state_source="estimate", anchor="start")
    sim = ForeignSim(seed=1)
    fly_in_process(sim, fw, 3.0)
    text = caplog.text
    assert text.count("GPS from synthesised from HIL_STATE_QUATERNION (as PX4's sensor_gps_sim)") == 1
    assert text.count("magnetometer from synthesised") == 1 and text.count("barometer from synthesised") == 1
    assert text.count("body rates from the HIL_SENSOR gyro") == 1
    assert "origin from the first HIL_STATE_QUATERNION at 40.0000000°N 74.3000000°W" in text
    dec = math.degrees(geomag.declination_rad(40.0, -74.3))
    assert f"declination from the world magnetic model at 40.00000, -74.30000: {dec:.2f}°" in text
    assert fw.estimator.estimate().initialised and fw.synthesiser.counts["gps"] == 24  # 3 s at 8 Hz


def test_a_far_first_fix_stops_the_take_off(caplog: pytest.LogCaptureFixture) -> None:
    """The foreign double (lat 40, lon -74.3) flown by a scenario anchored at Zürich: never a fly-away."""
    caplog.set_level(logging.INFO, logger="quav.controller.firmware")
    fw = FlightSoftware(foreign_setup(duration_s=2.0), state_source="truth")  # anchor: home (Zürich)
    sim = ForeignSim()
    heights = []
    fly_in_process(sim, fw, 2.0, on_tick=lambda s, f: heights.append(s.truth_enu()[2]))
    assert max(heights) == 0.0 and not fw.armed
    assert fw.counters["takeoff_refused"] == 1
    assert "take-off refused" in caplog.text and describe(FOREIGN_HOME) in caplog.text
    assert describe(HOME) in caplog.text


def test_the_rates_of_the_foreign_state_message_are_not_flown() -> None:
    """The double sends its rates in FLU in HIL_STATE_QUATERNION: truth mode flies the gyro's (FRD). The
    scenario's heading (east) is not the double's (north): the take-off turns the vehicle by 90°."""
    fw = FlightSoftware(foreign_setup(yaw_rad=0.0, duration_s=3.0), state_source="truth", anchor="start")
    sim = ForeignSim()
    agree = []

    def check(s: ForeignSim, f: FlightSoftware) -> None:
        w = frames.frd_to_flu(tuple(s.omega_frd))
        if f.last_state is not None and math.hypot(*w) > 0.05:
            agree.append(np.dot(w, f.last_state.rates_flu_rad_s) > 0.0)

    fly_in_process(sim, fw, 3.0, on_tick=check)
    assert len(agree) > 100 and np.mean(agree) > 0.95


# ------------------------------------------------------------------ gains from the airframe


def test_gains_from_the_airframe() -> None:
    realistic, paper = load_gains("realistic"), load_gains("paper")
    for name in ("paper-plus", "px4-quadx"):  # ours: exactly the file's gains (their flights unchanged)
        vehicle = load_vehicle(name)
        assert airframe.gains_for_airframe(realistic, vehicle, mode="realistic", control_hz=250) == realistic
    foreign = load_vehicle(FOREIGN_VEHICLE)
    assert airframe.gains_for_airframe(paper, foreign, mode="paper", control_hz=4000) is paper
    assert airframe.hover_time_constant_s(foreign) == pytest.approx(0.05, rel=1e-3)
    g = airframe.gains_for_airframe(realistic, foreign, mode="realistic", control_hz=250)
    assert g.smc.nominal_inertia_kg_m2 == (0.025, 0.025, 0.03) and g.smc.mass_hat_initial_kg == 1.0
    alpha = min(airframe.angular_authority_rad_s2(foreign))
    assert alpha == pytest.approx(66.7, rel=0.01)
    demand = g.smc.c2 * g.smc.lambda2[0] * g.smc.tilt_max_rad + g.smc.eta2
    assert demand == pytest.approx(airframe.AUTHORITY_MARGIN * alpha, rel=1e-9)
    assert g.smc.c2 / g.smc.lambda2[0] == pytest.approx(realistic.smc.c2 / realistic.smc.lambda2[0])
    # an operator's take-off mass or nominal inertia near the airframe's is kept (design §3 item 4)
    tuned = load_gains(
        "realistic", overrides={"smc": {"mass_hat_initial_kg": 1.8, "nominal_inertia_kg_m2": [0.005] * 3}}
    )
    kept = airframe.gains_for_airframe(tuned, load_vehicle("paper-plus"), mode="realistic", control_hz=250)
    assert kept.smc.mass_hat_initial_kg == 1.8 and kept.smc.nominal_inertia_kg_m2 == (0.005, 0.005, 0.005)
    iris = airframe.gains_for_airframe(realistic, load_vehicle("px4-iris"), mode="realistic", control_hz=250)
    assert iris.pid.nominal_inertia_kg_m2 == (0.029125, 0.029125, 0.055225) and iris.se3.mass_kg == 1.5


def test_a_light_payload_on_the_gains_own_airframe_keeps_its_take_off_mass() -> None:
    """paper-plus flies 0.9–3.5 kg: a take-off mass of 1.16 kg (a `quav dataset` hover variant) is the
    operator's, not a sign of gains tuned elsewhere. Replacing it with the file's 3.5 kg started the SMC
    from three times the mass, and in estimate mode such flights ran away within 3.5 s."""
    light = load_gains(
        "realistic",
        overrides={
            "smc": {"mass_hat_initial_kg": 1.163},
            "pid": {"hover_mass_kg": 1.163},
            "se3": {"mass_kg": 1.163},
        },
    )
    kept = airframe.gains_for_airframe(light, load_vehicle("paper-plus"), mode="realistic", control_hz=250)
    assert (kept.smc.mass_hat_initial_kg, kept.pid.hover_mass_kg, kept.se3.mass_kg) == (1.163, 1.163, 1.163)
    # (gains tuned for another airframe still take that airframe's mass: the foreign double's 1.0 kg for
    # the file's 3.5 kg, test_gains_from_the_airframe)
