"""Sensor models: what HIL_SENSOR and HIL_GPS carry (docs/design.md §5), with noise from a `NoiseProfile`.

- accelerometer: specific force f = Rᵀ·(a + g·e3) in FRD (m/s²): (0, 0, −g) at rest, level;
- gyro: body rates in FRD (rad/s);
- magnetometer: the Earth's field at the home point (`quav_sitl.contracts.geomag`: the field PX4's own
  world magnetic model gives there, so EKF2's declination and its strength/inclination checks agree
  with it), rotated into FRD (gauss, as PX4's simulator_mavlink passes it on unscaled);
- barometer: ISA pressure (hPa; PX4 multiplies by 100 for Pa) at the home altitude plus height,
  temperature (°C, which PX4 also uses as the IMU's temperature), and the pressure altitude (m AMSL)
  computed back from the (noisy) pressure (PX4 ignores it and computes its own from the pressure);
- GPS: latitude/longitude (degE7), altitude (mm AMSL; PX4 uses it as both MSL and ellipsoid height),
  NED velocity (cm/s; PX4 marks it valid on every fix), ground speed, course over ground (cdeg, 65535
  when standing still), eph/epv (cm), a 3D fix and 10 satellites (EKF2 needs fix ≥ 3, ≥ 6 satellites,
  eph ≤ 3 m and epv ≤ 5 m by default).

Noise (profile ``realistic``, the shape of PX4's Gazebo plugins): white noise of density σ_d (σ_d·√f
per sample at rate f) plus a bias that follows a first-order Gauss–Markov process (correlation time τ,
random walk σ_b: b ← e^{−dt/τ}·b + σ_b·√(τ/2·(1 − e^{−2dt/τ}))·n), starting from a turn-on bias. GPS:
white position/velocity noise plus a position random walk. Each call draws from the generator it is given;
with an all-zero profile (``none``) nothing is drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from quav_sitl.contracts import geomag
from quav_sitl.contracts.frames import ZURICH, GeoPoint, enu_to_geodetic
from quav_sitl.contracts.params import NoiseProfile, SensorNoise

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

# ISA troposphere (as PX4's Gazebo barometer plugin)
ISA_P0_HPA = 1013.25
ISA_T0_K = 288.15
ISA_LAPSE_K_PER_M = 0.0065
ISA_EXPONENT = 5.255877  # g·M/(R·L)
KELVIN = 273.15
BLOCK = 250  # IMU noise is drawn for this many ticks at once

# The Earth's field at PX4's default SITL home as PX4 looks it up (WMM-2020 on PX4's 10° grid): 0.481 G,
# inclination 63.1°, declination +3.06° E.
ZURICH_FIELD_NED_GAUSS: Vec3 = geomag.field_ned_gauss(ZURICH.lat_deg, ZURICH.lon_deg)


def field_at(home: GeoPoint) -> Vec3:
    """The Earth's field (NED, gauss) the magnetometer senses at ``home`` (PX4's lookup for that point)."""
    return geomag.field_ned_gauss(home.lat_deg, home.lon_deg)


def isa_pressure_hpa(alt_m: float) -> float:
    """ISA static pressure at altitude ``alt_m`` above mean sea level (troposphere)."""
    return ISA_P0_HPA * (1.0 - ISA_LAPSE_K_PER_M * alt_m / ISA_T0_K) ** ISA_EXPONENT


def isa_altitude_m(pressure_hpa: float) -> float:
    """The inverse of `isa_pressure_hpa`: the pressure altitude (m AMSL)."""
    return ISA_T0_K / ISA_LAPSE_K_PER_M * (1.0 - (pressure_hpa / ISA_P0_HPA) ** (1.0 / ISA_EXPONENT))


def isa_temperature_c(alt_m: float) -> float:
    return ISA_T0_K - ISA_LAPSE_K_PER_M * alt_m - KELVIN


class ImuSample(NamedTuple):
    """One HIL_SENSOR's worth: FRD body axes. Immutable (a NamedTuple: cheap at every tick)."""

    t_us: int
    accel_frd_mps2: Vec3
    gyro_frd_rad_s: Vec3
    mag_frd_gauss: Vec3
    abs_pressure_hpa: float
    diff_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float


@dataclass(frozen=True)
class GpsSample:
    """One HIL_GPS's worth (fix_type 3)."""

    t_us: int
    lat_deg_e7: int
    lon_deg_e7: int
    alt_mm: int
    vel_ned_cm_s: tuple[int, int, int]
    ground_speed_cm_s: int
    cog_cdeg: int  # course over ground 0..35999, 65535 when unknown (standing still)
    eph_cm: int
    epv_cm: int
    fix_type: int = 3
    satellites_visible: int = 10


def _quiet(n: SensorNoise) -> bool:
    return n.noise_density == 0.0 and n.bias_random_walk == 0.0 and n.turn_on_bias_sigma == 0.0


class SensorModel:
    """The sensors of one vehicle. Holds only the noise processes' state (biases, GPS walk).

    ``imu_rate_hz`` is the HIL_SENSOR rate (the control rate), ``gps_rate_hz`` the HIL_GPS rate.
    """

    def __init__(
        self,
        noise: NoiseProfile,
        *,
        imu_rate_hz: float,
        gps_rate_hz: float,
        gravity_mps2: float = 9.81,
        home: GeoPoint = ZURICH,
        field_ned_gauss: Vec3 | None = None,
    ) -> None:
        self.noise = noise
        self.home = home
        self.gravity_mps2 = gravity_mps2
        # the field at the home unless told otherwise: EKF2 looks the declination up for the GPS position
        # and gates the measured strength (±0.2 G) and inclination against its table for that position
        if field_ned_gauss is None:
            field_ned_gauss = field_at(home)
        self.field_ned_gauss: Vec3 = field_ned_gauss
        f = field_ned_gauss
        self.field_enu_gauss: Vec3 = (f[1], f[0], -f[2])
        dt = 1.0 / imu_rate_hz
        self._gps_dt = 1.0 / gps_rate_hz
        sensors = (noise.accel, noise.gyro, noise.mag, noise.baro)
        self._quiet_imu = all(_quiet(s) for s in sensors)
        g = noise.gps
        self._quiet_gps = (
            g.horizontal_sigma_m == 0.0
            and g.vertical_sigma_m == 0.0
            and g.velocity_sigma_mps == 0.0
            and g.position_random_walk_m_per_sqrt_s == 0.0
        )
        # per sensor: (white σ per sample, bias decay φ, bias drive σ_bd)
        self._coeffs = []
        for s in sensors:
            tau = s.bias_correlation_time_s
            phi = math.exp(-dt / tau)
            drive = math.sqrt(
                max(0.0, -(s.bias_random_walk**2) * tau / 2.0 * (math.exp(-2.0 * dt / tau) - 1.0))
            )
            self._coeffs.append((s.noise_density * math.sqrt(imu_rate_hz), phi, drive))
        self._bias = [0.0] * 10  # accel 3, gyro 3, mag 3, baro 1
        self._walk = [0.0, 0.0, 0.0]
        self._block: list[list[float]] = []
        self._block_rng: np.random.Generator | None = None
        self._block_pos = 0

    def reset(self, rng: np.random.Generator) -> None:
        """Draw the turn-on biases and zero the GPS walk (a new run)."""
        self._walk = [0.0, 0.0, 0.0]
        self._block, self._block_rng, self._block_pos = [], None, 0
        if self._quiet_imu:
            self._bias = [0.0] * 10
            return
        n = rng.standard_normal(10).tolist()
        sig = [self.noise.accel.turn_on_bias_sigma] * 3 + [self.noise.gyro.turn_on_bias_sigma] * 3
        sig += [self.noise.mag.turn_on_bias_sigma] * 3 + [self.noise.baro.turn_on_bias_sigma]
        self._bias = [s * v for s, v in zip(sig, n, strict=True)]

    @property
    def biases(self) -> dict[str, tuple[float, ...]]:
        """The current biases (truth, for tests and recordings): accel/gyro/mag in FLU, baro in hPa."""
        b = self._bias
        return {"accel": tuple(b[0:3]), "gyro": tuple(b[3:6]), "mag": tuple(b[6:9]), "baro": (b[9],)}

    def _normals(self, rng: np.random.Generator) -> list[float]:
        """20 standard normals from ``rng``, drawn in blocks of `BLOCK` ticks (one numpy call per block)."""
        if rng is not self._block_rng or self._block_pos >= len(self._block):
            self._block = rng.standard_normal((BLOCK, 20)).tolist()
            self._block_rng, self._block_pos = rng, 0
        row = self._block[self._block_pos]
        self._block_pos += 1
        return row

    def imu(
        self,
        t_us: int,
        pos_enu_m: Vec3,
        q_wxyz: Quat,
        omega_body_rad_s: Vec3,
        accel_enu_mps2: Vec3,
        rng: np.random.Generator,
    ) -> ImuSample:
        """Accelerometer, gyro, magnetometer and barometer at one tick; advances the biases."""
        qw, qx, qy, qz = q_wxyz
        # Rᵀ rows = R columns
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r01 = 2.0 * (qx * qy - qw * qz)
        r02 = 2.0 * (qx * qz + qw * qy)
        r10 = 2.0 * (qx * qy + qw * qz)
        r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r12 = 2.0 * (qy * qz - qw * qx)
        r20 = 2.0 * (qx * qz - qw * qy)
        r21 = 2.0 * (qy * qz + qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        fx, fy, fz = accel_enu_mps2[0], accel_enu_mps2[1], accel_enu_mps2[2] + self.gravity_mps2
        ax = r00 * fx + r10 * fy + r20 * fz
        ay = r01 * fx + r11 * fy + r21 * fz
        az = r02 * fx + r12 * fy + r22 * fz
        mx_, my_, mz_ = self.field_enu_gauss
        mx = r00 * mx_ + r10 * my_ + r20 * mz_
        my = r01 * mx_ + r11 * my_ + r21 * mz_
        mz = r02 * mx_ + r12 * my_ + r22 * mz_
        gx, gy, gz = omega_body_rad_s
        alt = self.home.alt_m + pos_enu_m[2]
        p = isa_pressure_hpa(alt)
        if not self._quiet_imu:
            n = self._normals(rng)
            b = self._bias
            (wa, pa, da), (wg, pg, dg), (wm, pm, dm), (wb, pb, db) = self._coeffs
            ax += b[0] + wa * n[0]
            ay += b[1] + wa * n[1]
            az += b[2] + wa * n[2]
            gx += b[3] + wg * n[3]
            gy += b[4] + wg * n[4]
            gz += b[5] + wg * n[5]
            mx += b[6] + wm * n[6]
            my += b[7] + wm * n[7]
            mz += b[8] + wm * n[8]
            p += b[9] + wb * n[9]
            self._bias = [
                pa * b[0] + da * n[10], pa * b[1] + da * n[11], pa * b[2] + da * n[12],
                pg * b[3] + dg * n[13], pg * b[4] + dg * n[14], pg * b[5] + dg * n[15],
                pm * b[6] + dm * n[16], pm * b[7] + dm * n[17], pm * b[8] + dm * n[18],
                pb * b[9] + db * n[19],
            ]  # fmt: skip
        return ImuSample(
            t_us=t_us,
            accel_frd_mps2=(ax, -ay, -az),
            gyro_frd_rad_s=(gx, -gy, -gz),
            mag_frd_gauss=(mx, -my, -mz),
            abs_pressure_hpa=p,
            diff_pressure_hpa=0.0,
            pressure_alt_m=isa_altitude_m(p),
            temperature_c=isa_temperature_c(alt),
        )

    def gps(self, t_us: int, pos_enu_m: Vec3, vel_enu_mps: Vec3, rng: np.random.Generator) -> GpsSample:
        """One GPS fix; advances the position random walk by one GPS period."""
        px, py, pz = pos_enu_m
        ve, vn, vu = vel_enu_mps
        g = self.noise.gps
        if not self._quiet_gps:
            n = rng.standard_normal(9).tolist()
            s = g.position_random_walk_m_per_sqrt_s * math.sqrt(self._gps_dt)
            w = self._walk
            self._walk = [w[0] + s * n[6], w[1] + s * n[7], w[2] + s * n[8]]
            px += self._walk[0] + g.horizontal_sigma_m * n[0]
            py += self._walk[1] + g.horizontal_sigma_m * n[1]
            pz += self._walk[2] + g.vertical_sigma_m * n[2]
            ve += g.velocity_sigma_mps * n[3]
            vn += g.velocity_sigma_mps * n[4]
            vu += g.velocity_sigma_mps * n[5]
        point = enu_to_geodetic(self.home, (px, py, pz))
        vel_ned_cm_s = (round(vn * 100.0), round(ve * 100.0), round(-vu * 100.0))
        # ground speed and course from the velocity as sent (cm/s), so the three agree exactly. Course is
        # the direction of motion in cdeg 0..35999; PX4 reads 65535 as unknown (NaN): standing still
        speed_cm_s = math.hypot(vel_ned_cm_s[0], vel_ned_cm_s[1])
        cog = 65535
        if speed_cm_s > 5.0:
            cog = round(math.degrees(math.atan2(vel_ned_cm_s[1], vel_ned_cm_s[0])) * 100.0) % 36000
        return GpsSample(
            t_us=t_us,
            lat_deg_e7=round(point.lat_deg * 1e7),
            lon_deg_e7=round(point.lon_deg * 1e7),
            alt_mm=round(point.alt_m * 1000.0),
            vel_ned_cm_s=vel_ned_cm_s,
            ground_speed_cm_s=round(speed_cm_s),
            cog_cdeg=cog,
            eph_cm=max(1, round(100.0 * max(g.horizontal_sigma_m, 0.3))),
            epv_cm=max(1, round(100.0 * max(g.vertical_sigma_m, 0.4))),
        )
