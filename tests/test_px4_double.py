"""`quav plant --scenario external` served to a PX4-like firmware double (`tests/px4_double.py`).

The double is written from PX4 v1.14's simulator_mavlink and EKF2, not from our firmware: it holds its
first answer until 300 ms of sim time have passed, rejects time that is 0 or does not increase, and checks
every field of HIL_SENSOR, HIL_GPS and HIL_STATE_QUATERNION on every message. Also here: the plant's home
(`--home`, PX4_HOME_LAT/LON/ALT, the default and its per-instance offset) and its bad-input errors.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from collections.abc import Iterator

import pytest
import samples
from px4_double import DoubleReport, Px4Double

from quav_sitl.contracts import geomag
from quav_sitl.contracts.frames import ZURICH, GeoPoint, geodetic_to_enu
from quav_sitl.tools import options

ZURICH_HOME = (ZURICH.lat_deg, ZURICH.lon_deg, ZURICH.alt_m)
# every check the double makes when disarmed on the ground (each must have run, none failed)
CHECKS = {
    "sensor.id", "sensor.fields.accel", "sensor.fields.gyro", "sensor.fields.mag", "sensor.fields.baro",
    "sensor.fields.no_airspeed", "sensor.finite", "sensor.accel_range", "sensor.gyro_range",
    "sensor.accel_at_rest_frd", "sensor.gyro_at_rest", "sensor.mag_gauss", "sensor.mag_ekf2_strength_gate",
    "sensor.mag_declination", "sensor.mag_inclination", "sensor.baro_vs_gps_alt", "sensor.pressure_hpa",
    "sensor.pressure_alt", "sensor.temperature_c",
    "gps.time", "gps.fix_3d", "gps.eph", "gps.epv", "gps.satellites", "gps.id", "gps.yaw_unset",
    "gps.lat_lon", "gps.near_home", "gps.ground_speed", "gps.at_rest_velocity", "gps.ekf2_hdrift",
    "gps.ekf2_vdrift", "gps.ekf2_hspeed",
    "state.time", "state.unit_quaternion", "state.position_near_gps", "state.at_rest_velocity",
    "state.at_rest_accel_mg", "state.level_at_rest",
}  # fmt: skip


def _plant_cmd(port: int, *args: str) -> list[str]:
    """`quav plant` (the console script's module) on a loopback port, at --speed max (the `external`
    scenario's own default is real time, for a person flying; the double answers as fast as it can)."""
    return [sys.executable, "-m", "quav_sitl.tools.cli", "plant", "--port", str(port), "--no-truth",
            "--speed", "max", *args]  # fmt: skip


@pytest.fixture
def plant() -> Iterator:
    procs: list[subprocess.Popen] = []

    def start(*args: str, env: dict[str, str] | None = None) -> tuple[subprocess.Popen, int]:
        port = samples.free_port()
        full_env = {k: v for k, v in os.environ.items() if k not in options.HOME_ENV}
        full_env.update(env or {})
        proc = subprocess.Popen(
            _plant_cmd(port, "--scenario", "external", *args),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=full_env,
        )  # fmt: skip
        procs.append(proc)
        return proc, port

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10)


def _serve(plant, home: tuple[float, float, float], *args: str, env=None, duration_s: float = 3.0):
    """Fly the double against a plant for ``duration_s`` of flight; the report and the plant's log."""
    proc, port = plant("--duration", str(duration_s), *args, env=env)
    double = Px4Double(port, expect_home=home)
    double.connect(timeout_s=60.0)  # the readiness wait: PX4 retries until the simulator listens
    report = double.run(max_sim_s=duration_s + 5.0, wall_timeout_s=120.0)
    assert proc.wait(timeout=30) == 0
    _, log = proc.communicate(timeout=10)
    return report, log


def _assert_clean(report: DoubleReport, log: str, duration_s: float) -> None:
    assert report.rejected_times == 0
    assert not report.failures, report.examples
    assert CHECKS <= set(report.checks), CHECKS - set(report.checks)
    assert report.hold_us is not None and report.hold_us >= 300_000
    assert report.closed_by_plant  # the run was flown to its end
    ticks = round(duration_s * 250)  # the external scenario's control rate
    assert report.answers == ticks + 1  # one held tick answered, then every flight tick
    assert report.sim_us >= report.hold_us + (ticks - 1) * 4000
    assert "the controller answered after" in log and "flying from t=0.000 s" in log
    assert "stalls': 0" in log and "stale_answers" not in log


def _mean_angles(report: DoubleReport) -> tuple[float, float]:
    decs, incs = zip(*report.mag_angles, strict=True)
    return sum(decs) / len(decs), sum(incs) / len(incs)


def test_px4_double_accepts_every_field_at_the_default_home(plant) -> None:
    report, log = _serve(plant, ZURICH_HOME)
    _assert_clean(report, log, 3.0)
    assert report.received["HIL_GPS"] >= 30 and report.received["HIL_STATE_QUATERNION"] >= 750
    lat, lon, alt = report.gps_fixes[-1]
    assert geodetic_to_enu(ZURICH, GeoPoint(lat, lon, alt)) == pytest.approx((0, 0, 0), abs=3.0)
    dec, inc = _mean_angles(report)
    assert dec == pytest.approx(3.06, abs=0.5) and inc == pytest.approx(63.12, abs=0.5)  # PX4's table
    assert "home 47.3977420, 8.5455940, 488.00 m" in log


def test_gps_and_mag_follow_the_home_option(plant) -> None:
    home = (40.0, -74.3, 10.0)
    report, log = _serve(plant, home, "--home", "40.0,-74.3,10")
    _assert_clean(report, log, 3.0)
    lat, lon, alt = report.gps_fixes[-1]
    assert geodetic_to_enu(GeoPoint(*home), GeoPoint(lat, lon, alt)) == pytest.approx((0, 0, 0), abs=3.0)
    dec, inc = _mean_angles(report)
    assert dec == pytest.approx(-12.02, abs=0.5) and inc == pytest.approx(65.35, abs=0.5)  # PX4's table
    assert math.degrees(geomag.declination_rad(*home[:2])) == pytest.approx(dec, abs=0.5)


def test_px4_home_environment_sets_the_home(plant) -> None:
    env = {"PX4_HOME_LAT": "-33.9", "PX4_HOME_LON": "151.2", "PX4_HOME_ALT": "20"}
    report, log = _serve(plant, (-33.9, 151.2, 20.0), env=env, duration_s=1.0)
    _assert_clean(report, log, 1.0)
    dec, inc = _mean_angles(report)
    assert dec == pytest.approx(12.93, abs=0.5) and inc == pytest.approx(-64.13, abs=0.5)  # Sydney
    # --home wins over the environment
    proc = subprocess.run(
        _plant_cmd(samples.free_port(), "--home=-33.9,151.2,20", "--set", "max_runtime_s=0.05"),
        capture_output=True, text=True, timeout=60, env={**os.environ, "PX4_HOME_LAT": "not a number"},
    )  # fmt: skip
    assert proc.returncode == 0 and "home -33.9000000, 151.2000000, 20.00 m" in proc.stderr


@pytest.mark.parametrize(
    ("args", "env", "message"),
    [
        (["--home", "40.0,-74.3"], {}, "expected LAT,LON,ALT"),
        (["--home", "forty,-74.3,10"], {}, "latitude 'forty' is not a number"),
        (["--home", "95,0,10"], {}, "latitude 95 is outside"),
        (["--home", "40,190,10"], {}, "longitude 190 is outside"),
        (["--home", "40,-74.3,inf"], {}, "altitude must be finite"),
        (["--home", "40,-74.3,20000"], {}, "altitude 20000 m is outside"),
        ([], {"PX4_HOME_LAT": "abc"}, "PX4_HOME_LAT='abc' is not a number"),
        ([], {"PX4_HOME_ALT": "-9000"}, "altitude -9000 m is outside"),
    ],
)
def test_a_bad_home_is_a_one_line_error(args: list[str], env: dict[str, str], message: str) -> None:
    clean = {k: v for k, v in os.environ.items() if k not in options.HOME_ENV}
    proc = subprocess.run(
        _plant_cmd(samples.free_port(), *args), capture_output=True, text=True, timeout=60,
        env={**clean, **env},
    )  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("quav plant: error: ") and message in lines[0], lines


def test_home_rule() -> None:
    # the default home: Zürich, 5 m east per instance; a given home is used as is for every instance
    assert options.plant_home(0) == ZURICH
    east, north, up = geodetic_to_enu(ZURICH, options.plant_home(3))
    assert (east, north, up) == pytest.approx((15.0, 0.0, 0.0), abs=1e-6)
    given = "40.0,-74.3,10"
    assert options.plant_home(0, given) == options.plant_home(3, given) == GeoPoint(40.0, -74.3, 10.0)
    # the environment: each variable on its own, the rest Zürich's (as PX4's simulators read them)
    assert options.home_from_environment({}) is None
    assert options.home_from_environment({"PX4_HOME_LAT": " "}) is None
    partial = options.home_from_environment({"PX4_HOME_ALT": "12.5"})
    assert options.parse_home(partial) == GeoPoint(ZURICH.lat_deg, ZURICH.lon_deg, 12.5)
