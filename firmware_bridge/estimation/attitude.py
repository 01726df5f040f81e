"""A Mahony complementary attitude filter: gyro propagation, accelerometer and magnetometer correction,
gyro bias by the integral term. Scalar Python (floats and `math`), body FLU, world ENU.

- Propagation: q ← q ⊗ exp(½·ω̄·dt) with ω̄ the mean of this and the previous bias-corrected gyro
  sample (trapezoidal; the estimate is for the sample's time).
- Tilt: the accelerometer measures the specific force f = Rᵀ·(a + g·e3). A quadrotor without drag
  reads mostly its own thrust axis, so aligning f with "up" is only right while a ≈ 0; the filter
  aligns f with the direction of (a_ref + g·e3), where ``a_ref`` is the world acceleration the caller
  knows independently of the attitude (the navigation filter passes one from GPS velocity). Error
  e = f̂ × (R̂ᵀ·ŷ) (Mahony et al. 2008).
- Heading: yaw only. The measured field is rotated to the world with the current estimate and its
  horizontal direction compared with the expected one (the declination: the world magnetic model's at the
  vehicle's place, `set_declination`, as EKF2 looks it up for its GPS position; or a fixed
  ``AttitudeParams.declination_rad``); the correction is applied about world z, so the magnetometer never
  tilts the attitude.
- Gyro bias: b ← b − k_i·e·dt (clamped to ``gyro_bias_max_rad_s``), frozen during the start-up phase.
- Start-up: the first sample sets the attitude from accel + mag (TRIAD: up = f̂, east = (m × up)
  turned by the declination) — valid when the vehicle is not accelerating, e.g. hovering or held
  against wind, at any tilt and heading. For ``startup_s`` the gains are multiplied by
  ``startup_gain`` on the samples the caller marks quasi-static (``boost``), so that the noise of that
  one sample is averaged away quickly; the bias integrator is frozen meanwhile.

Not observable here (stated, not fixed): a horizontal accelerometer bias b is indistinguishable from a
tilt of |b|/g while the heading does not change; calibrate it (`NavigationParams.accel_offset_flu_mps2`,
as PX4's CAL_ACC*_OFF) if it matters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quav_sitl.contracts import geomag
from quav_sitl.contracts.frames import ZURICH, quat_to_euler, rotation_to_quat

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

# The declination at PX4's SITL home, as PX4 looks it up (WMM-2020 on its 10° grid: +3.06° E), the
# declination of `quav_sitl.physics.sensors.ZURICH_FIELD_NED_GAUSS`.
ZURICH_DECLINATION_RAD = geomag.declination_rad(ZURICH.lat_deg, ZURICH.lon_deg)


@dataclass(frozen=True)
class AttitudeParams:
    """Gains of the Mahony filter (rad/s per unit error) and its limits."""

    kp_accel: float = 1.0
    kp_mag: float = 1.0
    ki: float = 0.1
    gyro_bias_max_rad_s: float = 0.1
    # None: the world magnetic model's at the vehicle's place (`MahonyAttitude.set_declination`; Zürich's
    # until told); a number: that declination, fixed
    declination_rad: float | None = None
    accel_min_mps2: float = 2.0  # below this specific force (free fall) the accelerometer is ignored
    startup_s: float = 2.0
    startup_gain: float = 10.0
    gravity_mps2: float = 9.81

    def __post_init__(self) -> None:
        for name in ("kp_accel", "kp_mag", "ki", "gyro_bias_max_rad_s", "accel_min_mps2", "startup_s",
                     "startup_gain", "gravity_mps2"):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"AttitudeParams.{name} must be finite and ≥ 0, got {v!r}")
        d = self.declination_rad
        if d is not None and not (math.isfinite(d) and abs(d) <= math.pi):
            raise ValueError(f"AttitudeParams.declination_rad must be None or in [-π, π], got {d!r}")


def attitude_from_accel_mag(accel_flu: Vec3, mag_flu: Vec3 | None, *, declination_rad: float,
                            yaw_rad: float = 0.0) -> Quat:  # fmt: skip
    """TRIAD: the attitude whose "up" is along the specific force and whose magnetic north is the field's
    horizontal direction (``mag_flu`` None or horizontal-free: heading ``yaw_rad``). Returns q_wxyz.
    """
    ax, ay, az = accel_flu
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if not n > 0.0:
        raise ValueError("attitude_from_accel_mag needs a non-zero specific force")
    ux, uy, uz = ax / n, ay / n, az / n  # world up in body axes
    ex = ey = ez = 0.0
    if mag_flu is not None:
        mx, my, mz = mag_flu
        # m ≈ H·north − Z·up, so m × up = H·(north × up) = H·east
        ex, ey, ez = my * uz - mz * uy, mz * ux - mx * uz, mx * uy - my * ux
    ne = math.sqrt(ex * ex + ey * ey + ez * ez)
    if ne < 1e-9:
        # no usable field: the body x axis projected on the horizontal plane gives the heading yaw_rad
        hx, hy, hz = 1.0 - ux * ux, -ux * uy, -ux * uz
        nh = math.sqrt(hx * hx + hy * hy + hz * hz)
        if nh < 1e-9:
            hx, hy, hz = -uy * ux, 1.0 - uy * uy, -uy * uz
            nh = math.sqrt(hx * hx + hy * hy + hz * hz)
        hx, hy, hz = hx / nh, hy / nh, hz / nh  # the horizontal "forward" direction, in body axes
        # forward is at yaw_rad from east: east = cos·fwd − sin·left, left = up × fwd
        lx, ly, lz = uy * hz - uz * hy, uz * hx - ux * hz, ux * hy - uy * hx
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        ex, ey, ez = c * hx - s * lx, c * hy - s * ly, c * hz - s * lz
        declination = 0.0
    else:
        ex, ey, ez = ex / ne, ey / ne, ez / ne  # magnetic east in body axes
        declination = declination_rad
    # magnetic north = up × east; magnetic north lies `declination` east of true north, so true east is
    # magnetic east turned by +declination about up (towards magnetic north)
    nx, ny, nz = uy * ez - uz * ey, uz * ex - ux * ez, ux * ey - uy * ex
    c, s = math.cos(declination), math.sin(declination)
    gex, gey, gez = c * ex + s * nx, c * ey + s * ny, c * ez + s * nz
    gnx, gny, gnz = uy * gez - uz * gey, uz * gex - ux * gez, ux * gey - uy * gex
    # rows of R (world ← body): world axes E, N, U expressed in body coordinates
    return rotation_to_quat(((gex, gey, gez), (gnx, gny, gnz), (ux, uy, uz)))


class MahonyAttitude:
    """The attitude filter's state and update (FLU body, ENU world). Inputs already in FLU."""

    def __init__(self, *, params: AttitudeParams | None = None) -> None:
        self.params = params if params is not None else AttitudeParams()
        p = self.params
        self.declination_rad = ZURICH_DECLINATION_RAD if p.declination_rad is None else p.declination_rad
        # the expected horizontal direction of the field in ENU: north turned east by the declination
        self._mag_ref_angle = 0.5 * math.pi - self.declination_rad
        self.reset()

    def set_declination(self, declination_rad: float) -> None:
        """The world model's declination at the vehicle's place (ignored if the params fix one)."""
        if self.params.declination_rad is None and math.isfinite(declination_rad):
            self.declination_rad = declination_rad
            self._mag_ref_angle = 0.5 * math.pi - declination_rad

    def reset(self) -> None:
        self.q: Quat = (1.0, 0.0, 0.0, 0.0)
        self.bias: Vec3 = (0.0, 0.0, 0.0)
        self.omega: Vec3 = (0.0, 0.0, 0.0)
        self.initialised = False
        self._startup_left_s = 0.0

    def initialise(
        self, gyro_flu: Vec3, accel_flu: Vec3, mag_flu: Vec3 | None, *, yaw_rad: float = 0.0
    ) -> None:
        """Set the attitude from one accelerometer (and magnetometer) sample (TRIAD); bias zero."""
        self.q = attitude_from_accel_mag(accel_flu, mag_flu, declination_rad=self.declination_rad,
                                         yaw_rad=yaw_rad)  # fmt: skip
        self.bias = (0.0, 0.0, 0.0)
        self.omega = (gyro_flu[0], gyro_flu[1], gyro_flu[2])
        self.initialised = True
        self._startup_left_s = self.params.startup_s

    @property
    def in_startup(self) -> bool:
        return self._startup_left_s > 0.0

    def update(self, gyro_flu: Vec3, accel_flu: Vec3 | None, mag_flu: Vec3 | None, dt_s: float,
               *, accel_ref_enu: Vec3 = (0.0, 0.0, 0.0), boost: bool = True) -> None:  # fmt: skip
        """One sample: propagate with the gyro, correct with accel (about ``accel_ref_enu``) and mag.

        Call `initialise` first. ``accel_flu`` / ``mag_flu`` None: that sensor is absent this tick.
        ``boost``: use the start-up gains if still in the start-up phase (the caller says the vehicle
        is quasi-static, so that ``accel_ref_enu`` = 0 is right).
        """
        p = self.params
        qw, qx, qy, qz = self.q
        bx, by, bz = self.bias
        gx, gy, gz = gyro_flu[0] - bx, gyro_flu[1] - by, gyro_flu[2] - bz
        gain = p.startup_gain if boost and self._startup_left_s > 0.0 else 1.0
        # R (world ← body)
        xx, yy_, zz = qx * qx, qy * qy, qz * qz
        xy, xz, yz_ = qx * qy, qx * qz, qy * qz
        wx_, wy_, wz_ = qw * qx, qw * qy, qw * qz
        r00 = 1.0 - 2.0 * (yy_ + zz)
        r01 = 2.0 * (xy - wz_)
        r02 = 2.0 * (xz + wy_)
        r10 = 2.0 * (xy + wz_)
        r11 = 1.0 - 2.0 * (xx + zz)
        r12 = 2.0 * (yz_ - wx_)
        r20 = 2.0 * (xz - wy_)
        r21 = 2.0 * (yz_ + wx_)
        r22 = 1.0 - 2.0 * (xx + yy_)
        ex = ey = ez = 0.0
        if accel_flu is not None:
            ax, ay, az = accel_flu
            na = math.sqrt(ax * ax + ay * ay + az * az)
            if na > p.accel_min_mps2:
                # the reference direction ŷ = (a_ref + g e3)/|…| in world, then in body: R̂ᵀ ŷ
                yx, yy, yz = accel_ref_enu[0], accel_ref_enu[1], accel_ref_enu[2] + p.gravity_mps2
                ny = math.sqrt(yx * yx + yy * yy + yz * yz)
                if ny > p.accel_min_mps2:
                    yx, yy, yz = yx / ny, yy / ny, yz / ny
                    vx = r00 * yx + r10 * yy + r20 * yz
                    vy = r01 * yx + r11 * yy + r21 * yz
                    vz = r02 * yx + r12 * yy + r22 * yz
                    k = p.kp_accel * gain / na
                    ex = k * (ay * vz - az * vy)
                    ey = k * (az * vx - ax * vz)
                    ez = k * (ax * vy - ay * vx)
        if mag_flu is not None:
            mx, my, mz = mag_flu
            hx = r00 * mx + r01 * my + r02 * mz
            hy = r10 * mx + r11 * my + r12 * mz
            if hx * hx + hy * hy > 1e-12:
                err = math.atan2(hy, hx) - self._mag_ref_angle
                err = (err + math.pi) % (2.0 * math.pi) - math.pi
                k = -p.kp_mag * gain * err  # a world-z rate, into body axes: Rᵀ·e3 = (r20, r21, r22)
                ex += k * r20
                ey += k * r21
                ez += k * r22
        if self._startup_left_s > 0.0:
            self._startup_left_s -= dt_s
        elif p.ki > 0.0:
            kd = p.ki * dt_s
            bx, by, bz = bx - kd * ex, by - kd * ey, bz - kd * ez
            lim = p.gyro_bias_max_rad_s
            if not (-lim <= bx <= lim and -lim <= by <= lim and -lim <= bz <= lim):
                bx, by, bz = (min(lim, max(-lim, b)) for b in (bx, by, bz))
            self.bias = (bx, by, bz)
        # propagate with the trapezoidal mean of the previous and this bias-corrected rate, plus the
        # correction
        ox, oy, oz = self.omega
        self.omega = (gx, gy, gz)
        wx = 0.5 * (ox + gx) + ex
        wy = 0.5 * (oy + gy) + ey
        wz = 0.5 * (oz + gz) + ez
        th2 = 0.5 * dt_s * math.sqrt(wx * wx + wy * wy + wz * wz)
        if th2 > 1e-12:
            s = math.sin(th2) * 0.5 * dt_s / th2
            c = math.cos(th2)
        else:
            s, c = 0.5 * dt_s, 1.0
        dx, dy, dz = wx * s, wy * s, wz * s
        nw = qw * c - qx * dx - qy * dy - qz * dz
        nx = qw * dx + qx * c + qy * dz - qz * dy
        ny_ = qw * dy - qx * dz + qy * c + qz * dx
        nz = qw * dz + qx * dy - qy * dx + qz * c
        n = 1.0 / math.sqrt(nw * nw + nx * nx + ny_ * ny_ + nz * nz)
        if nw < 0.0:
            n = -n
        self.q = (nw * n, nx * n, ny_ * n, nz * n)

    def euler(self) -> Vec3:
        return quat_to_euler(self.q)
