"""`NavigationEstimator`: the Mahony attitude filter and the position Kalman filter behind `Estimator`.

Per tick (``update_imu``): validate, convert FRD → FLU at the boundary, propagate and correct the
attitude (its accelerometer reference compensated by the GPS-derived world acceleration), rotate the
specific force to the world, remove gravity, predict the position filter with the trapezoidal mean of
this and the previous input, fuse the barometer, and advance the output. Per fix (``update_gps``):
validate, geodetic → local ENU about the home point (given, or the first fix), NED → ENU velocity,
fuse; update the tilt reference (GPS minus accelerometer velocity increment over the fix interval,
low-passed) and the baro offset.

Output smoothing: the Kalman state jumps at every fix (10 Hz) and the baro nudges it every tick; a
controller that differentiates its input (the SMC's eq. 59 differentiator) turns those steps into
spikes — flown on the raw filter state, `sitl-time-varying` chattered at up to 25 rad/s. So the output
position/velocity is propagated with the same input every tick and pulled towards the filter state
with time constant ``output_tau_s`` (0.5 s; the idea of PX4 EKF2's output predictor): continuous, and
no slower in the dynamics (the accelerometer drives both). A reset to GPS snaps the output too.

Start, also while airborne (docs/design.md §5): the first valid IMU sample sets the attitude from accel +
mag (TRIAD); the first valid fix sets position (horizontal from GPS, height from GPS and the mean of
the baro samples received so far, weighted by their variances) and velocity (GPS). ``initialised``
is true once both happened; ``attitude_valid`` once the 2 s start-up phase is over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_bridge.estimation.attitude import AttitudeParams, MahonyAttitude
from firmware_bridge.estimation.position import KalmanPosition, PositionParams
from firmware_bridge.estimation.protocol import GpsInput, ImuInput, StateEstimate
from quav_sitl.contracts import geomag
from quav_sitl.contracts.frames import GeoPoint, geodetic_to_enu, quat_to_euler
from quav_sitl.lockstep.codec import FIELDS_ACCEL, FIELDS_GYRO, FIELDS_MAG, FIELDS_RESET

Vec3 = tuple[float, float, float]
_PRESSURE_ALT = 1 << 11
_ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class NavigationParams:
    """What is neither attitude nor position filter: input limits, timeouts, the GPS-acceleration filter."""

    gravity_mps2: float = 9.81
    dt_max_s: float = 0.1  # a longer (or non-positive) IMU step is rejected
    accel_max_mps2: float = 160.0  # 16 g: beyond, the sample is rejected
    gyro_max_rad_s: float = 35.0  # 2000 °/s
    gps_timeout_s: float = 1.0  # position_valid needs a fix this recent
    gps_accel_tau_s: float = 1.0  # low-pass on (GPS − accelerometer) acceleration: the tilt reference
    gps_accel_max_mps2: float = 20.0
    output_tau_s: float = 0.5  # the output follows the filter's state with this lag (smooths GPS steps)
    static_rate_rad_s: float = 0.1  # quasi-static (start-up gains allowed): |ω| below this …
    static_accel_mps2: float = 0.5  # … and | |f| − g | below this
    accel_offset_flu_mps2: Vec3 = (0.0, 0.0, 0.0)  # accelerometer calibration (PX4's CAL_ACC*_OFF), FLU

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            if name == "accel_offset_flu_mps2":
                o = self.accel_offset_flu_mps2
                if not (len(o) == 3 and all(math.isfinite(v) for v in o)):
                    raise ValueError(f"NavigationParams.accel_offset_flu_mps2: 3 finite values, got {o!r}")
                continue
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"NavigationParams.{name} must be finite and > 0, got {v!r}")


class NavigationEstimator:
    """Attitude (Mahony) + position/velocity (Kalman) from HIL_SENSOR and HIL_GPS contents."""

    name = "estimate"

    def __init__(
        self,
        *,
        home: GeoPoint | None = None,
        attitude: AttitudeParams | None = None,
        position: PositionParams | None = None,
        params: NavigationParams | None = None,
    ) -> None:
        self.params = params if params is not None else NavigationParams()
        self.attitude = MahonyAttitude(params=attitude)
        self.position = KalmanPosition(params=position)
        self._configured_home = home
        self.resets = 0  # resets by HIL_SENSOR's reset bit (kept across resets)
        self.reset()

    # ------------------------------------------------------------------ lifecycle

    def reset(self, *, home: GeoPoint | None = None) -> None:
        """Forget everything. ``home``: the local origin (None: keep the one given at construction,
        which if also None means the first GPS fix)."""
        if home is not None:
            self._configured_home = home
        self.home: GeoPoint | None = self._configured_home
        if self.home is not None:  # the heading reference: the world model's declination at the home
            self.attitude.set_declination(geomag.declination_rad(self.home.lat_deg, self.home.lon_deg))
        self.attitude.reset()
        self.position.reset(baro_offset_known=self.home is not None)
        self.t_us = 0
        self.rejected_imu = 0
        self.rejected_gps = 0
        self._u_prev: Vec3 = _ZERO3  # the last kinematic acceleration R̂·f − g·e3
        self._u_valid = False
        self._baro_alt: float | None = None  # last barometer height above home (offset not removed)
        self._baro_sum, self._baro_n = 0.0, 0  # baro heights before the first fix
        self._last_gps_us: int | None = None
        self._gps_vel_prev: Vec3 | None = None
        self._accel_ref: Vec3 = _ZERO3  # low-passed (GPS − accelerometer) acceleration, world
        self._dv_imu = [0.0, 0.0, 0.0]  # the accelerometer's velocity increment since the last fix
        self._out = [0.0] * 6  # the output position and velocity (smoothed filter state)

    @property
    def initialised(self) -> bool:
        return self.attitude.initialised and self.position.initialised

    # ------------------------------------------------------------------ IMU

    def update_imu(self, sample: ImuInput, dt_s: float) -> None:
        """One HIL_SENSOR over ``dt_s`` since the previous one. Invalid input is counted and ignored."""
        p = self.params
        fields = int(sample.fields_updated)
        if fields & FIELDS_RESET and self.attitude.initialised:
            self.reset()
            self.resets += 1
        if (fields & FIELDS_GYRO) != FIELDS_GYRO or not (0.0 < dt_s <= p.dt_max_s):  # NaN fails too
            self.rejected_imu += 1
            return
        # FRD → FLU at the boundary (y and z change sign)
        gyro = (float(sample.xgyro), -float(sample.ygyro), -float(sample.zgyro))
        gx, gy, gz = gyro
        gmax = p.gyro_max_rad_s
        if not (abs(gx) <= gmax and abs(gy) <= gmax and abs(gz) <= gmax):  # also NaN
            self.rejected_imu += 1
            return
        accel: Vec3 | None = None
        if (fields & FIELDS_ACCEL) == FIELDS_ACCEL:
            o = p.accel_offset_flu_mps2
            accel = (float(sample.xacc) - o[0], -float(sample.yacc) - o[1], -float(sample.zacc) - o[2])
            amax = p.accel_max_mps2
            if not (abs(accel[0]) <= amax and abs(accel[1]) <= amax and abs(accel[2]) <= amax):
                self.rejected_imu += 1
                return
        mag: Vec3 | None = None
        if (fields & FIELDS_MAG) == FIELDS_MAG:
            mag = (float(sample.xmag), -float(sample.ymag), -float(sample.zmag))
            if not (abs(mag[0]) < 100.0 and abs(mag[1]) < 100.0 and abs(mag[2]) < 100.0):
                self.rejected_imu += 1
                return
        baro: float | None = None
        if fields & _PRESSURE_ALT:
            b = float(sample.pressure_alt)
            if not abs(b) < 1e5:
                self.rejected_imu += 1
                return
            baro = b
        try:
            t_us = int(sample.time_usec)
        except (TypeError, ValueError, OverflowError):  # NaN/Inf time
            self.rejected_imu += 1
            return
        self.t_us = t_us
        if baro is not None and self.home is not None:
            self._baro_alt = baro - self.home.alt_m
            if not self.position.initialised:  # averaged until the first fix (the start height)
                self._baro_sum += self._baro_alt
                self._baro_n += 1
        att = self.attitude
        if not att.initialised:
            # TRIAD needs gravity to be visible: not in free fall (or from a simulator sending zeros)
            if accel is not None and math.sqrt(sum(a * a for a in accel)) > att.params.accel_min_mps2:
                att.initialise(gyro, accel, mag)
            return
        # the accelerometer reference: the last world acceleration from the accelerometer plus the
        # low-passed disagreement between GPS and accelerometer velocity increments (lag-free dynamics,
        # GPS-anchored tilt).
        # In the start-up phase, while quasi-static (rates and specific force near rest), a ≈ 0 is assumed
        # as for the first sample, with boosted gains; otherwise (a vehicle restarted mid-manoeuvre) the
        # normal gains and reference, which trust the gyro until the GPS comparison has built up.
        if att.in_startup and accel is not None and self._quasi_static(gyro, accel):
            att.update(gyro, accel, mag, dt_s, accel_ref_enu=_ZERO3, boost=True)
        else:
            u, d = self._u_prev, self._accel_ref
            att.update(
                gyro, accel, mag, dt_s, accel_ref_enu=(u[0] + d[0], u[1] + d[1], u[2] + d[2]), boost=False
            )
        if accel is None:
            u = self._u_prev  # no accelerometer this tick: hold the last input
        else:
            qw, qx, qy, qz = att.q
            ax, ay, az = accel
            u = (
                (1.0 - 2.0 * (qy * qy + qz * qz)) * ax + 2.0 * (qx * qy - qw * qz) * ay
                + 2.0 * (qx * qz + qw * qy) * az,
                2.0 * (qx * qy + qw * qz) * ax + (1.0 - 2.0 * (qx * qx + qz * qz)) * ay
                + 2.0 * (qy * qz - qw * qx) * az,
                2.0 * (qx * qz - qw * qy) * ax + 2.0 * (qy * qz + qw * qx) * ay
                + (1.0 - 2.0 * (qx * qx + qy * qy)) * az - p.gravity_mps2,
            )  # fmt: skip
        up = self._u_prev if self._u_valid else u
        self._u_prev = u
        self._u_valid = True
        dv = self._dv_imu
        dv[0] += 0.5 * (u[0] + up[0]) * dt_s
        dv[1] += 0.5 * (u[1] + up[1]) * dt_s
        dv[2] += 0.5 * (u[2] + up[2]) * dt_s
        pos = self.position
        if not pos.initialised:
            return
        ux, uy, uz = 0.5 * (u[0] + up[0]), 0.5 * (u[1] + up[1]), 0.5 * (u[2] + up[2])
        pos.predict((ux, uy, uz), dt_s)
        if baro is not None and self._baro_alt is not None:
            pos.update_baro(self._baro_alt)
        # the output: propagated with the same input, pulled towards the filter's state
        h = 0.5 * dt_s * dt_s
        k = dt_s / (p.output_tau_s + dt_s)
        o, x, y, z = self._out, pos.x, pos.y, pos.z
        a = ux - x[2]
        pp, vv = o[0] + o[3] * dt_s + a * h, o[3] + a * dt_s
        o[0], o[3] = pp + k * (x[0] - pp), vv + k * (x[1] - vv)
        a = uy - y[2]
        pp, vv = o[1] + o[4] * dt_s + a * h, o[4] + a * dt_s
        o[1], o[4] = pp + k * (y[0] - pp), vv + k * (y[1] - vv)
        a = uz - z[2]
        pp, vv = o[2] + o[5] * dt_s + a * h, o[5] + a * dt_s
        o[2], o[5] = pp + k * (z[0] - pp), vv + k * (z[1] - vv)

    def _quasi_static(self, gyro: Vec3, accel: Vec3) -> bool:
        p = self.params
        gx, gy, gz = gyro
        ax, ay, az = accel
        w2 = gx * gx + gy * gy + gz * gz
        f = math.sqrt(ax * ax + ay * ay + az * az)
        return w2 < p.static_rate_rad_s**2 and abs(f - p.gravity_mps2) < p.static_accel_mps2

    # ------------------------------------------------------------------ GPS

    def update_gps(self, sample: GpsInput) -> None:
        """One HIL_GPS. Fixes without a 3-D fix or with invalid values are counted and ignored."""
        try:
            lat = int(sample.lat) * 1e-7
            lon = int(sample.lon) * 1e-7
            alt = int(sample.alt) * 1e-3
            vel = (int(sample.ve) * 0.01, int(sample.vn) * 0.01, -int(sample.vd) * 0.01)
            eph, epv = int(sample.eph) * 0.01, int(sample.epv) * 0.01
            t_us = int(sample.time_usec)
        except (TypeError, ValueError, OverflowError):  # NaN/Inf cannot become ints
            self.rejected_gps += 1
            return
        if int(sample.fix_type) < 3 or not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self.rejected_gps += 1
            return
        if not (abs(alt) < 1e5 and abs(vel[0]) < 300.0 and abs(vel[1]) < 300.0 and abs(vel[2]) < 300.0):
            self.rejected_gps += 1
            return
        if self.home is None:
            self.home = GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=alt)  # later baro heights refer to it
            self.attitude.set_declination(geomag.declination_rad(lat, lon))
        pos_enu = geodetic_to_enu(self.home, GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=alt))
        dt_gps = 0.0 if self._last_gps_us is None else (t_us - self._last_gps_us) * 1e-6
        pf = self.position
        # the attitude filter's accelerometer reference: over the same interval, GPS velocity increment
        # minus the accelerometer's, per second, low-passed
        prev, dv = self._gps_vel_prev, self._dv_imu
        if prev is not None and 0.0 < dt_gps <= 1.0 and self.attitude.initialised:
            amax = self.params.gps_accel_max_mps2
            alpha = dt_gps / (self.params.gps_accel_tau_s + dt_gps)
            r = self._accel_ref
            self._accel_ref = tuple(
                r[i] + alpha * (max(-amax, min(amax, (vel[i] - prev[i] - dv[i]) / dt_gps)) - r[i])
                for i in range(3)
            )  # type: ignore[assignment]
        self._dv_imu = [0.0, 0.0, 0.0]
        self._gps_vel_prev = vel
        self._last_gps_us = t_us
        if not pf.initialised:
            if not self.attitude.initialised:
                return  # position needs the attitude to rotate the accelerometer: wait for an IMU sample
            start, sigma_z = pos_enu, max(epv, pf.params.gps_alt_sigma_min_m)
            if self._baro_n > 0 and self._configured_home is not None:
                # height: the mean of the baro samples so far and the GPS altitude, by their variances
                wb, wg = self._baro_n / pf.params.baro_sigma_m**2, 1.0 / sigma_z**2
                z = (wb * (self._baro_sum / self._baro_n - pf.baro_offset_m) + wg * pos_enu[2]) / (wb + wg)
                start, sigma_z = (pos_enu[0], pos_enu[1], z), math.sqrt(1.0 / (wb + wg))
            pf.initialise(start, vel, sigma_h_m=eph, sigma_v_m=sigma_z)
            self._out = [*start, *vel]
            return
        if self._baro_alt is not None:
            pf.update_baro_offset(self._baro_alt, pos_enu[2], dt_s=dt_gps if dt_gps > 0.0 else 0.1)
        resets = pf.resets
        if not pf.update_gps(pos_enu, vel, sigma_h_m=eph, sigma_v_m=epv, dt_since_last_s=dt_gps):
            self.rejected_gps += 1
        if pf.resets != resets:  # a reset to GPS is a deliberate jump: the output jumps with it
            self._out = [*pf.pos_enu_m, *pf.vel_enu_mps]

    # ------------------------------------------------------------------ output

    def estimate(self) -> StateEstimate:
        att, pf, o = self.attitude, self.position, self._out
        q = att.q
        euler = quat_to_euler(q)
        omega = att.omega
        fresh = self._last_gps_us is not None and (self.t_us - self._last_gps_us) <= (
            self.params.gps_timeout_s * 1e6
        )
        return StateEstimate(
            t_us=self.t_us,
            pos_enu_m=(o[0], o[1], o[2]),
            vel_enu_mps=(o[3], o[4], o[5]),
            q_wxyz=q,
            euler_rad=euler,
            omega_body_rad_s=omega,
            euler_rate_rad_s=_euler_rates(euler[0], euler[1], omega),
            initialised=att.initialised and pf.initialised,
            attitude_valid=att.initialised and not att.in_startup,
            position_valid=pf.initialised and fresh,
            gyro_bias_flu_rad_s=att.bias,
            accel_bias_enu_mps2=pf.accel_bias_enu_mps2,
            rejected_imu=self.rejected_imu,
            rejected_gps=self.rejected_gps,
        )


def _euler_rates(phi: float, theta: float, w: Vec3) -> Vec3:
    """Θ̇ = W⁻¹·ω (ZYX)."""
    sp, cp = math.sin(phi), math.cos(phi)
    ct = math.cos(theta)
    if abs(ct) < 1e-6:
        ct = math.copysign(1e-6, ct)
    tt = math.sin(theta) / ct
    p, q, r = w
    return (p + sp * tt * q + cp * tt * r, cp * q - sp * r, (sp * q + cp * r) / ct)
