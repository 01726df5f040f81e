"""Sensors a simulator does not send, synthesised from its ground truth as PX4's simulation modules do.

A PX4-protocol simulator may send only the IMU in HIL_SENSOR (``fields_updated`` = accel 7 | gyro 56),
no HIL_GPS, and HIL_STATE_QUATERNION as ground truth. PX4 then runs ``sensor_gps_sim``,
``sensor_mag_sim`` and ``sensor_baro_sim`` (PX4 v1.14, ``src/modules/simulation/sensor_*_sim``), which make
those sensors from the ground truth. `SensorSynthesiser` does the same, with the same rates and noise:

- **GPS** (sensor_gps_sim): 8 Hz (every 125 ms), latitude and longitude with 0.2 m of white noise,
  altitude with 0.5 m, NED velocity with (0.06, 0.077, 0.158) m/s; eph 0.9 m, epv 1.78 m, 3-D fix,
  10 satellites.
- **Magnetometer** (sensor_mag_sim): the world magnetic model's field at the vehicle's latitude and
  longitude (`quav_sitl.contracts.geomag`, PX4's own lookup), rotated into the body with the true
  attitude, with (0.02, 0.02, 0.03) G of white noise, 50 Hz (every 20 ms).
- **Barometer** (sensor_baro_sim): the ISA pressure of the true altitude (15 °C and 1013.25 hPa at sea
  level, 6.5 K/km) with 1 Pa of white noise, its pressure altitude and temperature, 20 Hz (every 50 ms).

Seeded: every draw comes from the ``np.random.Generator`` it is given. Pure otherwise: no clocks,
sockets or files; time comes from the samples.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from firmware_bridge.estimation.protocol import GpsInput, ImuInput
from quav_sitl.contracts import geomag
from quav_sitl.contracts.frames import EARTH_RADIUS_M, quat_rotate_inverse
from quav_sitl.lockstep.codec import FIELDS_BARO, FIELDS_MAG

Vec3 = tuple[float, float, float]

GPS_PERIOD_US = 125_000  # 8 Hz
MAG_PERIOD_US = 20_000  # 50 Hz
BARO_PERIOD_US = 50_000  # 20 Hz
GPS_HORIZONTAL_SIGMA_M = 0.2
GPS_VERTICAL_SIGMA_M = 0.5
GPS_VELOCITY_SIGMA_MPS = (0.06, 0.077, 0.158)  # N, E, D
GPS_EPH_CM = 90
GPS_EPV_CM = 178
MAG_SIGMA_GAUSS = (0.02, 0.02, 0.03)
BARO_SIGMA_PA = 1.0
ISA_P0_PA = 101_325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_PER_M = 0.0065
ISA_EXPONENT = 5.255877


def isa_pressure_pa(alt_m: float) -> float:
    """ISA static pressure at ``alt_m`` above mean sea level (troposphere)."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_PER_M * alt_m / ISA_T0_K) ** ISA_EXPONENT


def isa_altitude_m(pressure_pa: float) -> float:
    """The inverse of `isa_pressure_pa`."""
    return ISA_T0_K / ISA_LAPSE_K_PER_M * (1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / ISA_EXPONENT))


class GroundTruth:
    """The last HIL_STATE_QUATERNION, as the synthesiser needs it (geodetic, NED, q NED←FRD)."""

    __slots__ = ("alt_m", "lat_deg", "lon_deg", "q_ned_frd", "t_us", "vel_ned_mps")

    def __init__(self, msg: Any) -> None:
        self.t_us = int(msg.time_usec)
        self.lat_deg = int(msg.lat) * 1e-7
        self.lon_deg = int(msg.lon) * 1e-7
        self.alt_m = int(msg.alt) * 1e-3
        self.vel_ned_mps = (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)
        q = tuple(float(v) for v in msg.attitude_quaternion)
        self.q_ned_frd = q


class SensorSynthesiser:
    """GPS, magnetometer and barometer from ground truth, at PX4's simulation modules' rates and noise."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.reset()

    def reset(self) -> None:
        self._next_gps_us: int | None = None
        self._next_mag_us: int | None = None
        self._next_baro_us: int | None = None
        self._field: tuple[float, float, Vec3] | None = None  # (lat, lon, field NED) of the last lookup
        self.counts = {"gps": 0, "mag": 0, "baro": 0}

    def _due(self, attr: str, t_us: int, period_us: int) -> bool:
        nxt = getattr(self, attr)
        if nxt is not None and t_us < nxt:
            return False
        # on a schedule, as a module running on an interval: the next sample one period after this one's slot
        setattr(self, attr, t_us + period_us if nxt is None or t_us - nxt >= period_us else nxt + period_us)
        return True

    def gps(self, t_us: int, truth: GroundTruth) -> GpsInput | None:
        """A synthesised HIL_GPS when one is due at ``t_us`` (flight time), else None."""
        if not self._due("_next_gps_us", t_us, GPS_PERIOD_US):
            return None
        n = self.rng.standard_normal(6)
        lat = truth.lat_deg + math.degrees(GPS_HORIZONTAL_SIGMA_M * float(n[0]) / EARTH_RADIUS_M)
        coslat = max(1e-6, math.cos(math.radians(truth.lat_deg)))
        lon = truth.lon_deg + math.degrees(GPS_HORIZONTAL_SIGMA_M * float(n[1]) / (EARTH_RADIUS_M * coslat))
        alt = truth.alt_m + GPS_VERTICAL_SIGMA_M * float(n[2])
        sn, se, sd = GPS_VELOCITY_SIGMA_MPS
        vn = truth.vel_ned_mps[0] + sn * float(n[3])
        ve = truth.vel_ned_mps[1] + se * float(n[4])
        vd = truth.vel_ned_mps[2] + sd * float(n[5])
        speed = math.hypot(vn, ve)
        cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0) % 36000 if speed > 0.05 else 65535
        self.counts["gps"] += 1
        return GpsInput(
            time_usec=t_us, lat=round(lat * 1e7), lon=round(lon * 1e7), alt=round(alt * 1000.0),
            vn=round(vn * 100.0), ve=round(ve * 100.0), vd=round(vd * 100.0), fix_type=3,
            eph=GPS_EPH_CM, epv=GPS_EPV_CM, vel=round(speed * 100.0), cog=cog, satellites_visible=10,
        )  # fmt: skip

    def field_ned_gauss(self, lat_deg: float, lon_deg: float) -> Vec3:
        """The world-model field at the point (looked up again when the vehicle has moved ~100 m)."""
        f = self._field
        if f is None or abs(f[0] - lat_deg) > 1e-3 or abs(f[1] - lon_deg) > 1e-3:
            f = self._field = (lat_deg, lon_deg, geomag.field_ned_gauss(lat_deg, lon_deg))
        return f[2]

    def fill(self, imu: ImuInput, truth: GroundTruth | None) -> ImuInput:
        """``imu`` with the mag and baro groups its ``fields_updated`` lacks, when they are due; as is
        without ground truth. The magnetometer is the field at the true position rotated into the true
        attitude; the barometer the ISA pressure of the true altitude."""
        if truth is None:
            return imu
        fields = int(imu.fields_updated)
        t_us = int(imu.time_usec)
        changes: dict[str, Any] = {}
        if (fields & FIELDS_MAG) != FIELDS_MAG and self._due("_next_mag_us", t_us, MAG_PERIOD_US):
            b_ned = self.field_ned_gauss(truth.lat_deg, truth.lon_deg)
            bx, by, bz = quat_rotate_inverse(truth.q_ned_frd, b_ned)  # NED → FRD body
            n = self.rng.standard_normal(3)
            sx, sy, sz = MAG_SIGMA_GAUSS
            changes.update(xmag=bx + sx * float(n[0]), ymag=by + sy * float(n[1]), zmag=bz + sz * float(n[2]))
            fields |= FIELDS_MAG
            self.counts["mag"] += 1
        if (
            (fields & FIELDS_BARO) != FIELDS_BARO
            and -1000.0 < truth.alt_m < 30_000.0  # the ISA troposphere (and no nonsense from a bad message)
            and self._due("_next_baro_us", t_us, BARO_PERIOD_US)
        ):
            pressure = max(
                1.0, isa_pressure_pa(truth.alt_m) + BARO_SIGMA_PA * float(self.rng.standard_normal())
            )
            temperature_k = ISA_T0_K - ISA_LAPSE_K_PER_M * truth.alt_m
            changes.update(
                abs_pressure=pressure * 0.01,
                pressure_alt=isa_altitude_m(pressure),
                temperature=temperature_k - 273.15,
            )
            fields |= FIELDS_BARO
            self.counts["baro"] += 1
        if not changes:
            return imu
        return imu._replace(fields_updated=fields, **changes)
