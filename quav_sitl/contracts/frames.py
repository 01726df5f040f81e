"""The one conversions module: world and body frames, quaternions, Euler angles, geodetic points.

Conventions (docs/design.md §2):

- numerical code: world ENU (z up), body FLU; MAVLink: world NED, body FRD. Convert only at the
  MAVLink boundary, with these functions.
- quaternions are ``(w, x, y, z)`` tuples (``q_wxyz``), Hamilton product, and rotate body vectors into
  the world: v_world = q ⊗ v_body ⊗ q*. The rotation matrix of ``q`` is R with v_world = R·v_body.
- Euler angles are ZYX (roll φ, pitch θ, yaw ψ): R = Rz(ψ)·Ry(θ)·Rx(φ), the matrix of eq. 36 (eq. 3
  with its R(2,2) typo fixed: docs/design.md §3 item 1).
- geodetic points: latitude/longitude in degrees, altitude in metres above mean sea level; local
  positions are ENU metres from a home point on a locally flat Earth (equirectangular, R = 6 371 km),
  accurate to centimetres within a few kilometres of home.

Every function is pure and works on plain floats and tuples (fast in scalar Python).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

EARTH_RADIUS_M = 6_371_000.0
_SQRT_HALF = math.sqrt(0.5)
# The rotation taking ENU components to NED (x↔y, z → −z): π about (1, 1, 0)/√2.
Q_NED_FROM_ENU: Quat = (0.0, _SQRT_HALF, _SQRT_HALF, 0.0)
# The rotation taking FRD components to FLU (y → −y, z → −z): π about x.
Q_FLU_FROM_FRD: Quat = (0.0, 1.0, 0.0, 0.0)


# --------------------------------------------------------------------------------------- vectors


def enu_to_ned(v: Vec3) -> Vec3:
    """A world vector from ENU to NED components."""
    return (v[1], v[0], -v[2])


def ned_to_enu(v: Vec3) -> Vec3:
    """A world vector from NED to ENU components."""
    return (v[1], v[0], -v[2])


def flu_to_frd(v: Vec3) -> Vec3:
    """A body vector from FLU to FRD components."""
    return (v[0], -v[1], -v[2])


def frd_to_flu(v: Vec3) -> Vec3:
    """A body vector from FRD to FLU components."""
    return (v[0], -v[1], -v[2])


# --------------------------------------------------------------------------------------- quaternions


def quat_multiply(p: Quat, q: Quat) -> Quat:
    """The Hamilton product p ⊗ q (apply q first, then p)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def quat_conjugate(q: Quat) -> Quat:
    """q* (the inverse of a unit quaternion)."""
    return (q[0], -q[1], -q[2], -q[3])


def quat_normalize(q: Quat) -> Quat:
    """q / |q|. Raises ValueError for a zero quaternion."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n == 0.0:
        raise ValueError("cannot normalise a zero quaternion")
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_canonical(q: Quat) -> Quat:
    """The representative with w ≥ 0 (q and −q are the same rotation)."""
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """R(q)·v for a unit quaternion q (body → world when q is the attitude)."""
    w, x, y, z = q
    # v + 2w(u×v) + 2u×(u×v), u = (x, y, z)
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    )


def quat_rotate_inverse(q: Quat, v: Vec3) -> Vec3:
    """R(q)ᵀ·v (world → body when q is the attitude)."""
    return quat_rotate(quat_conjugate(q), v)


def quat_to_rotation(q: Quat) -> Mat3:
    """The rotation matrix of a unit quaternion, rows as tuples."""
    w, x, y, z = q
    return (
        (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)),
        (2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)),
        (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)),
    )


def rotation_to_quat(r: Mat3) -> Quat:
    """The unit quaternion (w ≥ 0) of a rotation matrix (Shepperd's method, stable for all angles)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
    trace = r00 + r11 + r22
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    return quat_canonical(quat_normalize(q))


# --------------------------------------------------------------------------------------- Euler ZYX


def euler_to_rotation(euler_rad: Vec3) -> Mat3:
    """R = Rz(ψ)·Ry(θ)·Rx(φ) for (φ, θ, ψ): the matrix of eq. 36 (eq. 3 with R(2,2) fixed)."""
    phi, theta, psi = euler_rad
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    return (  # (eq. 36)
        (ct * cp, st * sf * cp - cf * sp, cf * st * cp + sf * sp),
        (ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp),
        (-st, sf * ct, cf * ct),
    )


def rotation_to_euler(r: Mat3) -> Vec3:
    """(φ, θ, ψ) of R = Rz(ψ)·Ry(θ)·Rx(φ), θ ∈ [−π/2, π/2], φ, ψ ∈ (−π, π]."""
    st = max(-1.0, min(1.0, -r[2][0]))
    return (math.atan2(r[2][1], r[2][2]), math.asin(st), math.atan2(r[1][0], r[0][0]))


def euler_to_quat(euler_rad: Vec3) -> Quat:
    """The unit quaternion (w ≥ 0) of ZYX Euler angles (φ, θ, ψ)."""
    phi, theta, psi = euler_rad
    cf, sf = math.cos(0.5 * phi), math.sin(0.5 * phi)
    ct, st = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cp, sp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    q = (
        cf * ct * cp + sf * st * sp,
        sf * ct * cp - cf * st * sp,
        cf * st * cp + sf * ct * sp,
        cf * ct * sp - sf * st * cp,
    )
    return quat_canonical(q)


def quat_to_euler(q: Quat) -> Vec3:
    """ZYX Euler angles (φ, θ, ψ) of a unit quaternion."""
    w, x, y, z = q
    r20 = 2.0 * (x * z - w * y)
    r21 = 2.0 * (y * z + w * x)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    r10 = 2.0 * (x * y + w * z)
    r00 = 1.0 - 2.0 * (y * y + z * z)
    return (math.atan2(r21, r22), math.asin(max(-1.0, min(1.0, -r20))), math.atan2(r10, r00))


def wrap_pi(angle_rad: float) -> float:
    """The angle in (−π, π]."""
    a = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


# --------------------------------------------------------------------------------------- ENU/FLU ↔ NED/FRD


def q_enu_flu_to_ned_frd(q: Quat) -> Quat:
    """An attitude body-FLU→world-ENU to body-FRD→world-NED (what MAVLink's attitude quaternions carry)."""
    return quat_canonical(quat_multiply(quat_multiply(Q_NED_FROM_ENU, q), Q_FLU_FROM_FRD))


def q_ned_frd_to_enu_flu(q: Quat) -> Quat:
    """The inverse of `q_enu_flu_to_ned_frd`."""
    return quat_canonical(quat_multiply(quat_multiply(Q_NED_FROM_ENU, q), Q_FLU_FROM_FRD))


def euler_enu_flu_to_ned_frd(euler_rad: Vec3) -> Vec3:
    """ZYX Euler angles of an ENU/FLU attitude, re-expressed as the NED/FRD attitude's Euler angles.

    roll is unchanged, pitch changes sign, yaw_ned = π/2 − yaw_enu (wrapped).
    """
    phi, theta, psi = euler_rad
    return (phi, -theta, wrap_pi(0.5 * math.pi - psi))


def euler_ned_frd_to_enu_flu(euler_rad: Vec3) -> Vec3:
    """The inverse of `euler_enu_flu_to_ned_frd`."""
    phi, theta, psi = euler_rad
    return (phi, -theta, wrap_pi(0.5 * math.pi - psi))


# --------------------------------------------------------------------------------------- geodetic


@dataclass(frozen=True)
class GeoPoint:
    """A point on Earth: latitude and longitude (degrees), altitude above mean sea level (m)."""

    lat_deg: float
    lon_deg: float
    alt_m: float


# PX4's default SITL home (PX4_HOME_LAT/LON/ALT): Zürich.
ZURICH = GeoPoint(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)


def enu_to_geodetic(home: GeoPoint, pos_enu_m: Vec3) -> GeoPoint:
    """The geodetic point at ``pos_enu_m`` from ``home`` (locally flat Earth)."""
    lat = home.lat_deg + math.degrees(pos_enu_m[1] / EARTH_RADIUS_M)
    lon = home.lon_deg + math.degrees(pos_enu_m[0] / (EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg))))
    return GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=home.alt_m + pos_enu_m[2])


def geodetic_to_enu(home: GeoPoint, point: GeoPoint) -> Vec3:
    """The inverse of `enu_to_geodetic`: ENU metres of ``point`` from ``home``."""
    north = math.radians(point.lat_deg - home.lat_deg) * EARTH_RADIUS_M
    east = math.radians(point.lon_deg - home.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg))
    return (east, north, point.alt_m - home.alt_m)
