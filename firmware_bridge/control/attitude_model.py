"""Scalar fast path of the Euler–Lagrange attitude model used inside the controllers.

The reference implementation is `quav_sitl.physics.euler_lagrange` (W(Θ), J(Θ) = Wᵀ·I·W, C by Christoffel
symbols, docs/design.md §3 items 2–3); `tests/test_control_attitude_model.py` holds these functions to it.
Only the products the control laws need are computed, in plain floats:

- J0(Θ)·a, with J of eq. 4 written out;
- C0(Θ, Θ̇)·Θ̇ = Wᵀ·(I·Ẇ·Θ̇ + ω × I·ω), ω = W·Θ̇ — the same vector as the Christoffel C times Θ̇,
  because J·Θ̈ + C·Θ̇ = Wᵀ·(I·ω̇ + ω × I·ω) and ω̇ = W·Θ̈ + Ẇ·Θ̇;
- W⁻ᵀ·U2, the body torque that produces U2 in Euler coordinates (docs/design.md §3 item 2).
"""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]


def j_times(phi: float, theta: float, inertia: Vec3, a: Vec3) -> Vec3:
    """J(Θ)·a with J of eq. 4 (ψ does not appear)."""
    ixx, iyy, izz = inertia
    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    j13 = -ixx * st  # (eq. 4)
    j22 = iyy * cp * cp + izz * sp * sp
    j23 = (iyy - izz) * sp * cp * ct
    j33 = ixx * st * st + iyy * sp * sp * ct * ct + izz * cp * cp * ct * ct
    a1, a2, a3 = a
    return (ixx * a1 + j13 * a3, j22 * a2 + j23 * a3, j13 * a1 + j23 * a2 + j33 * a3)


def c_times_rate(phi: float, theta: float, dphi: float, dtheta: float, dpsi: float, inertia: Vec3) -> Vec3:
    """C(Θ, Θ̇)·Θ̇ (docs/design.md §3 item 3) as Wᵀ·(I·Ẇ·Θ̇ + ω × I·ω)."""
    ixx, iyy, izz = inertia
    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    # ω = W·Θ̇
    wx = dphi - st * dpsi
    wy = cp * dtheta + sp * ct * dpsi
    wz = -sp * dtheta + cp * ct * dpsi
    # Ẇ·Θ̇
    ax = -ct * dtheta * dpsi
    ay = -sp * dphi * dtheta + (cp * ct * dphi - sp * st * dtheta) * dpsi
    az = -cp * dphi * dtheta - (sp * ct * dphi + cp * st * dtheta) * dpsi
    # I·Ẇ·Θ̇ + ω × (I·ω)
    hx, hy, hz = ixx * wx, iyy * wy, izz * wz
    bx = ixx * ax + wy * hz - wz * hy
    by = iyy * ay + wz * hx - wx * hz
    bz = izz * az + wx * hy - wy * hx
    # Wᵀ·b: the C·Θ̇ of eq. 5 (Christoffel form, docs/design.md §3 item 3)
    return (bx, cp * by - sp * bz, -st * bx + sp * ct * by + cp * ct * bz)


def w_inv_t_times(phi: float, theta: float, u2: Vec3) -> Vec3:
    """W⁻ᵀ·U2: the body torque (FLU) whose Euler-coordinate image Wᵀ·τ is U2."""
    sp, cp = math.sin(phi), math.cos(phi)
    ct = math.cos(theta)
    tt = math.tan(theta)
    u_x, u_y, u_z = u2
    return (u_x, sp * tt * u_x + cp * u_y + sp / ct * u_z, cp * tt * u_x - sp * u_y + cp / ct * u_z)


def w_t_times(phi: float, theta: float, tau: Vec3) -> Vec3:
    """Wᵀ·τ: a body torque in Euler-angle coordinates (the U2 it produces)."""
    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    tx, ty, tz = tau
    return (tx, cp * ty - sp * tz, -st * tx + sp * ct * ty + cp * ct * tz)


def euler_rates(phi: float, theta: float, rates_flu: Vec3) -> Vec3:
    """Θ̇ = W⁻¹·ω."""
    sp, cp = math.sin(phi), math.cos(phi)
    ct = math.cos(theta)
    tt = math.tan(theta)
    p, q, r = rates_flu
    return (p + sp * tt * q + cp * tt * r, cp * q - sp * r, (sp * q + cp * r) / ct)


def clip_abs(x: float, limit: float) -> float:
    """x limited to [−limit, limit]."""
    return -limit if x < -limit else limit if x > limit else x


def wrap_pi(angle: float) -> float:
    """The angle in [−π, π)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


Mat3 = tuple[Vec3, Vec3, Vec3]


def rotation(phi: float, theta: float, psi: float) -> Mat3:
    """R = Rz(ψ)·Ry(θ)·Rx(φ) (eq. 36), rows as tuples; v_world = R·v_body."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    return (
        (ct * cp, st * sf * cp - cf * sp, cf * st * cp + sf * sp),
        (ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp),
        (-st, sf * ct, cf * ct),
    )


def attitude_from_thrust(fx: float, fy: float, fz: float, yaw: float) -> tuple[Mat3, float]:
    """The desired rotation whose body z is along f and whose heading is ``yaw`` (Lee et al. 2010:
    b3 = f/|f|, b2 = b3 × b1c/|·|, b1 = b2 × b3 with b1c = (cos ψ, sin ψ, 0)); also |f|."""
    n = math.sqrt(fx * fx + fy * fy + fz * fz)
    if n < 1e-9:
        fx, fy, fz, n = 0.0, 0.0, 1.0, 0.0
        b3 = (0.0, 0.0, 1.0)
    else:
        b3 = (fx / n, fy / n, fz / n)
    c1 = (math.cos(yaw), math.sin(yaw), 0.0)
    b2 = (b3[1] * c1[2] - b3[2] * c1[1], b3[2] * c1[0] - b3[0] * c1[2], b3[0] * c1[1] - b3[1] * c1[0])
    m = math.sqrt(b2[0] ** 2 + b2[1] ** 2 + b2[2] ** 2)
    if m < 1e-9:  # thrust horizontal along the heading: keep the old y axis
        b2 = (-math.sin(yaw), math.cos(yaw), 0.0)
    else:
        b2 = (b2[0] / m, b2[1] / m, b2[2] / m)
    b1 = (b2[1] * b3[2] - b2[2] * b3[1], b2[2] * b3[0] - b2[0] * b3[2], b2[0] * b3[1] - b2[1] * b3[0])
    return ((b1[0], b2[0], b3[0]), (b1[1], b2[1], b3[1]), (b1[2], b2[2], b3[2])), n


def attitude_error(r: Mat3, rd: Mat3) -> Vec3:
    """e_R = ½·vee(R_dᵀ·R − Rᵀ·R_d) (Lee et al. 2010), in the body frame."""

    # E = R_dᵀ·R; e_R = ½·(E32 − E23, E13 − E31, E21 − E12)
    def e(i: int, j: int) -> float:
        return rd[0][i] * r[0][j] + rd[1][i] * r[1][j] + rd[2][i] * r[2][j]

    return (0.5 * (e(2, 1) - e(1, 2)), 0.5 * (e(0, 2) - e(2, 0)), 0.5 * (e(1, 0) - e(0, 1)))


def rt_times(r: Mat3, v: Vec3) -> Vec3:
    """Rᵀ·v."""
    return (
        r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
        r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
        r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
    )


def r_times(r: Mat3, v: Vec3) -> Vec3:
    """R·v."""
    return (
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
    )


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def limit_tilt(
    fx: float, fy: float, fz: float, tilt_max_rad: float, fz_min: float
) -> tuple[float, float, float, bool]:
    """Keep f's vertical part ≥ fz_min and its tilt from vertical ≤ tilt_max (vertical kept)."""
    saturated = False
    if fz < fz_min:
        fz = fz_min
        saturated = True
    h = math.hypot(fx, fy)
    h_max = fz * math.tan(tilt_max_rad)
    if h > h_max:
        k = h_max / h
        fx, fy = fx * k, fy * k
        saturated = True
    return fx, fy, fz, saturated
