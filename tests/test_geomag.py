"""`quav_sitl.contracts.geomag` against the field PX4 v1.14 looks up (its WMM-2020 tables, 2022.28).

The reference numbers are what PX4's `get_mag_declination/inclination/strength` return at these points
(its tables' bilinear interpolation, read by hand from `geo_magnetic_tables.hpp`): declination and
inclination in degrees, strength in gauss. The brief's tolerance is 1° and 5 %; the model matches far
closer (≈ 0.01°, 0.1 %), so the test holds it to 0.1° and 0.5 %.
"""

from __future__ import annotations

import math

import pytest

from quav_sitl.contracts import geomag

# (lat, lon, PX4 declination °, PX4 inclination °, PX4 strength G)
PX4_POINTS = [
    (47.397742, 8.545594, 3.058, 63.118, 0.4813),  # Zürich, PX4's default SITL home
    (40.0, -74.3, -12.015, 65.354, 0.5084),  # New York area
    (-33.9, 151.2, 12.934, -64.131, 0.5693),  # Sydney
    (35.7, 139.7, -7.732, 49.121, 0.4681),  # Tokyo
    (-23.5, -46.6, -21.038, -38.891, 0.2302),  # São Paulo (South Atlantic anomaly)
    (64.1, -21.9, -12.283, 75.266, 0.5244),  # Reykjavík
    (1.35, 103.8, -0.106, -13.204, 0.4234),  # Singapore
    (37.4, -122.1, 12.949, 60.787, 0.4763),  # Palo Alto
]


@pytest.mark.parametrize(("lat", "lon", "dec", "inc", "strength"), PX4_POINTS)
def test_matches_px4_tables(lat: float, lon: float, dec: float, inc: float, strength: float) -> None:
    assert math.degrees(geomag.declination_rad(lat, lon)) == pytest.approx(dec, abs=0.1)
    assert math.degrees(geomag.inclination_rad(lat, lon)) == pytest.approx(inc, abs=0.1)
    assert geomag.strength_gauss(lat, lon) == pytest.approx(strength, rel=0.005)


@pytest.mark.parametrize(("lat", "lon", "dec", "inc", "strength"), PX4_POINTS)
def test_vector_is_the_angles(lat: float, lon: float, dec: float, inc: float, strength: float) -> None:
    n, e, d = geomag.field_ned_gauss(lat, lon)
    h = math.hypot(n, e)
    assert math.degrees(math.atan2(e, n)) == pytest.approx(dec, abs=0.1)
    assert math.degrees(math.atan2(d, h)) == pytest.approx(inc, abs=0.1)
    assert math.sqrt(h * h + d * d) == pytest.approx(strength, rel=0.005)


def test_grid_nodes_match_px4() -> None:
    # PX4's table entries (1e-4 rad, 1e-4 rad, 1e-4 G) at the node lat 40, lon −80 and lat 50, lon 10
    assert geomag.declination_rad(40.0, -80.0) == pytest.approx(-1600e-4, abs=2e-4)
    assert geomag.inclination_rad(40.0, -80.0) == pytest.approx(11611e-4, abs=2e-4)
    assert geomag.strength_gauss(50.0, 10.0) == pytest.approx(4904e-4, rel=0.005)


def test_model_itself_near_wmm_values() -> None:
    # the model off the grid, at Zürich itself: PX4's interpolated table is within 0.5° / 1 % of it
    n, e, d = geomag.wmm_field_ned_nt(47.397742, 8.545594)
    assert math.degrees(math.atan2(e, n)) == pytest.approx(3.058, abs=0.5)
    assert math.degrees(math.atan2(d, math.hypot(n, e))) == pytest.approx(63.118, abs=0.5)
    assert math.sqrt(n * n + e * e + d * d) / 1e5 == pytest.approx(0.4813, rel=0.01)


def test_wraps_and_clamps_as_px4() -> None:
    assert geomag.declination_rad(47.4, 8.5 + 360.0) == pytest.approx(geomag.declination_rad(47.4, 8.5))
    assert geomag.declination_rad(47.4, 180.0) == pytest.approx(geomag.declination_rad(47.4, -180.0))
    assert geomag.strength_gauss(95.0, 0.0) == pytest.approx(geomag.strength_gauss(90.0, 0.0))
    for lat in (-90.0, -89.9, 89.9, 90.0):
        for lon in (-180.0, -5.0, 179.9):
            assert abs(geomag.declination_rad(lat, lon)) <= math.pi
            assert 0.4 < geomag.strength_gauss(lat, lon) < 0.7
    with pytest.raises(ValueError):
        geomag.field_ned_gauss(float("nan"), 0.0)


def test_the_sensor_model_senses_the_field_at_its_home() -> None:
    from quav_sitl.contracts.frames import ZURICH, GeoPoint
    from quav_sitl.contracts.params import load_setup
    from quav_sitl.physics.sensors import ZURICH_FIELD_NED_GAUSS, SensorModel

    noise = load_setup("external").noise
    new_york = GeoPoint(40.0, -74.3, 10.0)
    expected = geomag.field_ned_gauss(40.0, -74.3)
    rates = {"imu_rate_hz": 250.0, "gps_rate_hz": 10.0}
    assert SensorModel(noise, **rates, home=new_york).field_ned_gauss == expected
    assert SensorModel(noise, **rates, home=ZURICH).field_ned_gauss == ZURICH_FIELD_NED_GAUSS
    explicit = (0.2, 0.0, 0.4)
    assert SensorModel(noise, **rates, home=new_york, field_ned_gauss=explicit).field_ned_gauss == explicit
    compiled = pytest.importorskip("quav_sitl.physics.compiled")
    assert compiled.CompiledSensorModel(noise, **rates, home=new_york).field_ned_gauss == expected
