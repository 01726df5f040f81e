"""A linear Kalman filter for position, velocity and accelerometer bias in the local ENU frame.

Per axis the state is (p, v, b): position, velocity and the world-frame bias of the acceleration
input. The input is the accelerometer rotated to the world with gravity removed, u = R̂·f − g·e3:

    p ← p + v·dt + ½(u − b)·dt²,   v ← v + (u − b)·dt,   b ← b

with process noise of density ``accel_noise`` on the acceleration and a random walk on b. The axes are
decoupled (the input already lives in the world frame), so the 9-state filter is three 3-state
filters written out in scalar code; east and north share one covariance (same model, same GPS noise),
which halves the work. Measurements: GPS position (σ from ``eph``/``epv`` with floors), GPS velocity,
and the barometer (every tick) for height. The barometer's offset from GPS height is tracked by a slow
average of their difference (a growing window up to ``baro_offset_tau_s``; starts at 0 when the home
point was given, since the pressure altitude is then referenced to it).

GPS innovations beyond ``gate_sigma`` standard deviations are rejected (counted); after
``gate_reset_s`` of consecutive rejections the filter resets to GPS, as PX4's EKF2 does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Cov = tuple[float, float, float, float, float, float]  # p00 p01 p02 p11 p12 p22


@dataclass(frozen=True)
class PositionParams:
    """Noise model and limits of the position filter (SI units)."""

    accel_noise_mps2_per_sqrt_hz: float = 0.1  # acceleration input noise (incl. attitude error · g)
    accel_bias_walk_mps2_per_sqrt_s: float = 0.01
    accel_bias_init_sigma_mps2: float = 0.3
    accel_bias_max_mps2: float = 2.0
    baro_sigma_m: float = 1.4  # one sample (realistic: 0.16 hPa at 250 Hz ≈ 1.4 m)
    gps_pos_sigma_min_m: float = 0.3
    gps_alt_sigma_min_m: float = 0.6
    gps_vel_sigma_mps: float = 0.1
    baro_offset_tau_s: float = 60.0
    gate_sigma: float = 5.0
    gate_reset_s: float = 2.0

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"PositionParams.{name} must be finite and > 0, got {v!r}")


def _predict_cov(c: Cov, dt: float, qv: float, qb: float) -> Cov:
    """F·P·Fᵀ + Q for F = [[1, dt, −dt²/2], [0, 1, −dt], [0, 0, 1]]."""
    p00, p01, p02, p11, p12, p22 = c
    a = dt
    h = -0.5 * dt * dt
    d = -dt
    t1 = p01 + h * p12
    return (
        p00
        + 2.0 * a * p01
        + 2.0 * h * p02
        + a * a * p11
        + 2.0 * a * h * p12
        + h * h * p22
        + qv * dt**3 / 3.0,
        t1 + d * p02 + a * p11 + a * d * p12 + h * d * p22 + qv * 0.5 * dt * dt,
        p02 + a * p12 + h * p22,
        p11 + 2.0 * d * p12 + d * d * p22 + qv * dt,
        p12 + d * p22,
        p22 + qb * dt,
    )


def _gain_pos(c: Cov, r: float) -> tuple[float, float, float, float, Cov]:
    """Gain, innovation variance and updated covariance for a measurement of p (H = [1, 0, 0])."""
    p00, p01, p02, p11, p12, p22 = c
    s = p00 + r
    k0, k1, k2 = p00 / s, p01 / s, p02 / s
    return k0, k1, k2, s, (p00 - k0 * p00, p01 - k0 * p01, p02 - k0 * p02, p11 - k1 * p01, p12 - k1 * p02,
                           p22 - k2 * p02)  # fmt: skip


def _gain_vel(c: Cov, r: float) -> tuple[float, float, float, float, Cov]:
    """The same for a measurement of v (H = [0, 1, 0])."""
    p00, p01, p02, p11, p12, p22 = c
    s = p11 + r
    k0, k1, k2 = p01 / s, p11 / s, p12 / s
    return k0, k1, k2, s, (p00 - k0 * p01, p01 - k0 * p11, p02 - k0 * p12, p11 - k1 * p11, p12 - k1 * p12,
                           p22 - k2 * p12)  # fmt: skip


class KalmanPosition:
    """The filter's state: ``x``/``y``/``z`` lists [p, v, b], covariances ``ph`` (east, north) and ``pz``."""

    def __init__(self, *, params: PositionParams | None = None) -> None:
        self.params = params if params is not None else PositionParams()
        p = self.params
        self._qv = p.accel_noise_mps2_per_sqrt_hz**2
        self._qb = p.accel_bias_walk_mps2_per_sqrt_s**2
        self._r_baro = p.baro_sigma_m**2
        self._r_vel = p.gps_vel_sigma_mps**2
        self.reset()

    def reset(self, *, baro_offset_known: bool = False) -> None:
        self.initialised = False
        self.x = [0.0, 0.0, 0.0]
        self.y = [0.0, 0.0, 0.0]
        self.z = [0.0, 0.0, 0.0]
        self.ph: Cov = (1.0, 0.0, 0.0, 1.0, 0.0, 1.0)
        self.pz: Cov = self.ph
        self.baro_offset_m = 0.0
        self._offset_n = -1.0 if baro_offset_known else 0.0
        self.gps_rejected_s = 0.0
        self.resets = 0  # resets to GPS after persistent rejections
        self.rejected = 0
        self.baro_rejected = 0

    def initialise(self, pos_enu_m: Vec3, vel_enu_mps: Vec3, *, sigma_h_m: float, sigma_v_m: float) -> None:
        """Start from a GPS fix (position and velocity), biases zero."""
        p = self.params
        self.x = [pos_enu_m[0], vel_enu_mps[0], 0.0]
        self.y = [pos_enu_m[1], vel_enu_mps[1], 0.0]
        self.z = [pos_enu_m[2], vel_enu_mps[2], 0.0]
        b2 = p.accel_bias_init_sigma_mps2**2
        v2 = self._r_vel
        self.ph = (max(sigma_h_m, p.gps_pos_sigma_min_m) ** 2, 0.0, 0.0, v2, 0.0, b2)
        self.pz = (max(sigma_v_m, p.gps_alt_sigma_min_m) ** 2, 0.0, 0.0, v2, 0.0, b2)
        self.gps_rejected_s = 0.0
        self.initialised = True

    def predict(self, accel_enu_mps2: Vec3, dt_s: float) -> None:
        """Propagate with the measured kinematic acceleration u = R̂·f − g·e3 over ``dt_s``."""
        dt = dt_s
        h = 0.5 * dt * dt
        x, y, z = self.x, self.y, self.z
        a = accel_enu_mps2[0] - x[2]
        x[0] += x[1] * dt + a * h
        x[1] += a * dt
        a = accel_enu_mps2[1] - y[2]
        y[0] += y[1] * dt + a * h
        y[1] += a * dt
        a = accel_enu_mps2[2] - z[2]
        z[0] += z[1] * dt + a * h
        z[1] += a * dt
        qv, qb = self._qv, self._qb
        self.ph = _predict_cov(self.ph, dt, qv, qb)
        self.pz = _predict_cov(self.pz, dt, qv, qb)

    def update_baro(self, alt_m: float) -> None:
        """Fuse one barometer height (m above the home altitude, before the offset is removed)."""
        z = self.z
        k0, k1, k2, s, pz = _gain_pos(self.pz, self._r_baro)
        y = alt_m - self.baro_offset_m - z[0]
        if y * y > self.params.gate_sigma**2 * s:
            self.baro_rejected += 1
            return
        self.pz = pz
        z[0] += k0 * y
        z[1] += k1 * y
        z[2] += k2 * y
        self._clamp(z)

    def update_baro_offset(self, baro_alt_m: float, gps_alt_m: float, *, dt_s: float) -> None:
        """One sample (every ``dt_s``) of the barometer-minus-GPS height difference for the slow average."""
        n_max = max(1.0, self.params.baro_offset_tau_s / dt_s)
        if self._offset_n < 0.0:  # home given: the average starts full, at zero
            self._offset_n = n_max
        n = min(self._offset_n + 1.0, n_max)
        self._offset_n = n
        self.baro_offset_m += (baro_alt_m - gps_alt_m - self.baro_offset_m) / n

    def update_gps(self, pos_enu_m: Vec3, vel_enu_mps: Vec3, *, sigma_h_m: float, sigma_v_m: float,
                   dt_since_last_s: float) -> bool:  # fmt: skip
        """Fuse one fix; False (and counted) if its innovation fails the gate. Resets to GPS after
        ``gate_reset_s`` of rejected fixes."""
        p = self.params
        rh = max(sigma_h_m, p.gps_pos_sigma_min_m) ** 2
        rv = max(sigma_v_m, p.gps_alt_sigma_min_m) ** 2
        x, y, z = self.x, self.y, self.z
        gate2 = p.gate_sigma**2
        ex, ey, ez = pos_enu_m[0] - x[0], pos_enu_m[1] - y[0], pos_enu_m[2] - z[0]
        sh, sz = self.ph[0] + rh, self.pz[0] + rv
        if ex * ex > gate2 * sh or ey * ey > gate2 * sh or ez * ez > gate2 * sz:
            self.rejected += 1
            self.gps_rejected_s += dt_since_last_s
            if self.gps_rejected_s >= p.gate_reset_s:
                self.initialise(pos_enu_m, vel_enu_mps, sigma_h_m=sigma_h_m, sigma_v_m=sigma_v_m)
                self.resets += 1
                return True
            return False
        self.gps_rejected_s = 0.0
        # horizontal position (shared covariance), then velocity
        k0, k1, k2, _, self.ph = _gain_pos(self.ph, rh)
        for s, e in ((x, ex), (y, ey)):
            s[0] += k0 * e
            s[1] += k1 * e
            s[2] += k2 * e
        k0, k1, k2, _, self.ph = _gain_vel(self.ph, self._r_vel)
        for s, m in ((x, vel_enu_mps[0]), (y, vel_enu_mps[1])):
            e = m - s[1]
            s[0] += k0 * e
            s[1] += k1 * e
            s[2] += k2 * e
        # vertical
        k0, k1, k2, _, self.pz = _gain_pos(self.pz, rv)
        z[0] += k0 * ez
        z[1] += k1 * ez
        z[2] += k2 * ez
        k0, k1, k2, _, self.pz = _gain_vel(self.pz, self._r_vel)
        e = vel_enu_mps[2] - z[1]
        z[0] += k0 * e
        z[1] += k1 * e
        z[2] += k2 * e
        for s in (x, y, z):
            self._clamp(s)
        return True

    def _clamp(self, s: list[float]) -> None:
        lim = self.params.accel_bias_max_mps2
        if s[2] > lim:
            s[2] = lim
        elif s[2] < -lim:
            s[2] = -lim

    @property
    def pos_enu_m(self) -> Vec3:
        return (self.x[0], self.y[0], self.z[0])

    @property
    def vel_enu_mps(self) -> Vec3:
        return (self.x[1], self.y[1], self.z[1])

    @property
    def accel_bias_enu_mps2(self) -> Vec3:
        return (self.x[2], self.y[2], self.z[2])
