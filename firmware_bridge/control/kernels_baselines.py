"""Compiled control ticks (numba) of the two baselines: `CascadedPid` (`pid.py`) and `GeometricSe3`
(`se3.py`), on the packed arrays of `packing.py`, with the same IEEE operations in the same order as the
Python classes and `attitude_model`'s helpers (see `kernels.py` for what that takes). Rotation matrices
are 9-tuples, row by row. Nothing compiles at import.
"""

from __future__ import annotations

import math

from numba import njit

from firmware_bridge.control.kernels import clip_abs, py_hypot, py_max_min_unit, w_t_times
from firmware_bridge.control.packing import (
    C_EUL,
    C_SAT,
    C_TAU,
    C_U1,
    C_U2,
    G_A_LP,
    G_ATT_P,
    G_DT,
    G_G,
    G_HOVER_M,
    G_I_MAX,
    G_KI,
    G_KR,
    G_KRI,
    G_KV,
    G_KW,
    G_KX,
    G_PID_J,
    G_PID_TAN,
    G_POS_P,
    G_RATE_D,
    G_RATE_I,
    G_RATE_I_MAX,
    G_RATE_MAX,
    G_RATE_P,
    G_RI_MAX,
    G_SE3_J,
    G_SE3_M,
    G_SE3_TAN,
    G_THRUST_MAX,
    G_TWO,
    G_VEL_D,
    G_VEL_I,
    G_VEL_I_MAX,
    G_VEL_MAX,
    G_VEL_P,
    N_STATE,
    S_ACC_F,
    S_ATT_INT,
    S_CMD,
    S_HAS_RATE,
    S_HAS_VEL,
    S_INVALID,
    S_POS_INT,
    S_PREV_RATE,
    S_PREV_VEL,
    S_RATE_INT,
    S_VEL_INT,
)


@njit(inline="always")
def rotation(sf, cf, st, ct, psi):  # pragma: no cover - compiled
    """`attitude_model.rotation`: R = Rz(ψ)·Ry(θ)·Rx(φ) (eq. 36) from sin/cos of φ, θ."""
    sp, cp = math.sin(psi), math.cos(psi)
    return (
        ct * cp, st * sf * cp - cf * sp, cf * st * cp + sf * sp,
        ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp,
        -st, sf * ct, cf * ct,
    )  # fmt: skip


@njit(inline="always")
def attitude_from_thrust(fx, fy, fz, yaw, two):  # pragma: no cover - compiled
    """`attitude_model.attitude_from_thrust` (Lee et al. 2010): R_d as a 9-tuple."""
    n = math.sqrt(fx * fx + fy * fy + fz * fz)
    if n < 1e-9:
        b30, b31, b32 = 0.0, 0.0, 1.0
    else:
        b30, b31, b32 = fx / n, fy / n, fz / n
    c10, c11, c12 = math.cos(yaw), math.sin(yaw), 0.0
    b20 = b31 * c12 - b32 * c11
    b21 = b32 * c10 - b30 * c12
    b22 = b30 * c11 - b31 * c10
    m = math.sqrt(b20**two + b21**two + b22**two)  # Python's ** 2: the C library's pow
    if m < 1e-9:  # thrust horizontal along the heading: keep the old y axis
        b20, b21, b22 = -math.sin(yaw), math.cos(yaw), 0.0
    else:
        b20, b21, b22 = b20 / m, b21 / m, b22 / m
    b10 = b21 * b32 - b22 * b31
    b11 = b22 * b30 - b20 * b32
    b12 = b20 * b31 - b21 * b30
    return (b10, b20, b30, b11, b21, b31, b12, b22, b32)


@njit(inline="always")
def attitude_error(r, rd):  # pragma: no cover - compiled
    """`attitude_model.attitude_error`: e_R = ½·vee(R_dᵀ·R − Rᵀ·R_d)."""
    e21 = rd[2] * r[1] + rd[5] * r[4] + rd[8] * r[7]
    e12 = rd[1] * r[2] + rd[4] * r[5] + rd[7] * r[8]
    e02 = rd[0] * r[2] + rd[3] * r[5] + rd[6] * r[8]
    e20 = rd[2] * r[0] + rd[5] * r[3] + rd[8] * r[6]
    e10 = rd[1] * r[0] + rd[4] * r[3] + rd[7] * r[6]
    e01 = rd[0] * r[1] + rd[3] * r[4] + rd[6] * r[7]
    return 0.5 * (e21 - e12), 0.5 * (e02 - e20), 0.5 * (e10 - e01)


@njit(inline="always")
def rt_times(r, v0, v1, v2):  # pragma: no cover - compiled
    return (
        r[0] * v0 + r[3] * v1 + r[6] * v2,
        r[1] * v0 + r[4] * v1 + r[7] * v2,
        r[2] * v0 + r[5] * v1 + r[8] * v2,
    )


@njit(inline="always")
def limit_tilt(fx, fy, fz, tan_tilt, fz_min):  # pragma: no cover - compiled
    """`attitude_model.limit_tilt` (``tan_tilt`` = math.tan(tilt_max_rad), as it computes it)."""
    saturated = False
    if fz < fz_min:
        fz = fz_min
        saturated = True
    h = py_hypot(fx, fy)
    h_max = fz * tan_tilt
    if h > h_max:
        k = h_max / h
        fx, fy = fx * k, fy * k
        saturated = True
    return fx, fy, fz, saturated


@njit(inline="always")
def _command(s, u1, t0, t1, t2, trig, rd, saturated):  # pragma: no cover - compiled
    """The baselines' ControlCommand: u1, τ, u2 = Wᵀ·τ, the Euler angles of R_d, saturated."""
    c = S_CMD
    sp, cp, st, ct = trig[0], trig[1], trig[2], trig[3]
    s[c + C_U1], s[c + C_TAU], s[c + C_TAU + 1], s[c + C_TAU + 2] = u1, t0, t1, t2
    s[c + C_U2], s[c + C_U2 + 1], s[c + C_U2 + 2] = w_t_times(sp, cp, st, ct, t0, t1, t2)
    s[c + C_EUL] = math.atan2(rd[7], rd[8])
    s[c + C_EUL + 1] = math.asin(py_max_min_unit(-rd[6]))
    s[c + C_EUL + 2] = math.atan2(rd[3], rd[0])
    s[c + C_SAT] = 1.0 if saturated else 0.0


@njit(inline="always")
def _reset(s, keep_from):  # pragma: no cover - compiled
    """reset(): every state entry below the command zeroed; the command ControlCommand(0.0, (0, 0, 0))."""
    for i in range(keep_from):
        s[i] = 0.0
    c = S_CMD
    for i in range(21):
        s[c + i] = 0.0
    s[c + 10] = s[c + 11] = s[c + 12] = s[c + 13] = math.nan
    for i in range(S_INVALID + 1, N_STATE):
        s[i] = 0.0


@njit(inline="always")
def _pid_velocity_axis(g, s, i, integrate, a_lp, p, v, pv, ref):  # pragma: no cover - compiled
    """One axis of the PID's velocity loop: the acceleration setpoint (filter and integrator advanced)."""
    dt = g[G_DT]
    # measured acceleration: a low-passed difference of the velocity (PX4's vel_dot)
    af = s[S_ACC_F + i] + a_lp * ((v - pv) / dt - s[S_ACC_F + i])
    s[S_ACC_F + i] = af
    v_sp = clip_abs(g[G_POS_P + i] * (ref[i] - p) + ref[3 + i], g[G_VEL_MAX + i])
    ev = v_sp - v
    if integrate:
        s[S_VEL_INT + i] = clip_abs(s[S_VEL_INT + i] + g[G_VEL_I + i] * ev * dt, g[G_VEL_I_MAX])
    ad = ref[6 + i]
    # D on the velocity error's rate: the trajectory's acceleration against the measured one
    return ad + g[G_VEL_P + i] * ev + s[S_VEL_INT + i] + g[G_VEL_D + i] * (ad - af)


@njit(inline="always")
def _pid_rate_axis(g, s, i, integrate, e_r, yaw_ff, w, prev):  # pragma: no cover - compiled
    """One axis of the PID's attitude P and rate PID: the angular acceleration."""
    dt = g[G_DT]
    w_sp = clip_abs(-g[G_ATT_P + i] * e_r + yaw_ff, g[G_RATE_MAX + i])
    ew = w_sp - w
    if integrate:
        s[S_RATE_INT + i] = clip_abs(s[S_RATE_INT + i] + g[G_RATE_I + i] * ew * dt, g[G_RATE_I_MAX])
    return g[G_RATE_P + i] * ew + s[S_RATE_INT + i] - g[G_RATE_D + i] * (w - prev) / dt


@njit(inline="always")
def _se3_position_axis(g, s, i, integrate, ex, ev, ad):  # pragma: no cover - compiled
    if integrate:
        s[S_POS_INT + i] = clip_abs(s[S_POS_INT + i] + g[G_KI + i] * ex * g[G_DT], g[G_I_MAX])
    return -g[G_KX + i] * ex - g[G_KV + i] * ev - s[S_POS_INT + i] + ad


@njit(inline="always")
def _se3_attitude_axis(g, s, i, integrate, e_r, e_w):  # pragma: no cover - compiled
    if integrate:
        s[S_ATT_INT + i] = clip_abs(s[S_ATT_INT + i] + g[G_KRI + i] * e_r * g[G_DT], g[G_RI_MAX])
    return -g[G_KR + i] * e_r - g[G_KW + i] * e_w - s[S_ATT_INT + i]


@njit(inline="always")
def pid_tick(g, s, armed, on_ground, p, v, eul, w, trig, ref):  # pragma: no cover - compiled
    """`CascadedPid._update` (``w``: body rates; other arguments as `kernels.smc_tick`)."""
    if not armed:
        _reset(s, S_CMD)
        return
    gr = g[G_G]
    integrate = not on_ground
    if s[S_HAS_VEL] != 0.0:
        pv = (s[S_PREV_VEL], s[S_PREV_VEL + 1], s[S_PREV_VEL + 2])
    else:
        pv = v
    s[S_PREV_VEL], s[S_PREV_VEL + 1], s[S_PREV_VEL + 2], s[S_HAS_VEL] = v[0], v[1], v[2], 1.0
    a_lp = g[G_A_LP]
    acc0 = _pid_velocity_axis(g, s, 0, integrate, a_lp, p[0], v[0], pv[0], ref)
    acc1 = _pid_velocity_axis(g, s, 1, integrate, a_lp, p[1], v[1], pv[1], ref)
    acc2 = _pid_velocity_axis(g, s, 2, integrate, a_lp, p[2], v[2], pv[2], ref)
    m = g[G_HOVER_M]
    fx, fy, fz, saturated = limit_tilt(m * acc0, m * acc1, m * (acc2 + gr), g[G_PID_TAN], 0.05 * m * gr)
    r = rotation(trig[0], trig[1], trig[2], trig[3], eul[2])
    rd = attitude_from_thrust(fx, fy, fz, ref[12], g[G_TWO])
    u1 = fx * r[2] + fy * r[5] + fz * r[8]  # projection on the current body z (PX4)
    if u1 < 0.0:
        u1, saturated = 0.0, True
    if u1 > g[G_THRUST_MAX]:
        u1, saturated = g[G_THRUST_MAX], True
    e_r = attitude_error(r, rd)
    yaw_ff = rt_times(r, 0.0, 0.0, ref[13])
    if s[S_HAS_RATE] != 0.0:
        prev = (s[S_PREV_RATE], s[S_PREV_RATE + 1], s[S_PREV_RATE + 2])
    else:
        prev = w
    s[S_PREV_RATE], s[S_PREV_RATE + 1], s[S_PREV_RATE + 2], s[S_HAS_RATE] = w[0], w[1], w[2], 1.0
    al0 = _pid_rate_axis(g, s, 0, integrate, e_r[0], yaw_ff[0], w[0], prev[0])
    al1 = _pid_rate_axis(g, s, 1, integrate, e_r[1], yaw_ff[1], w[1], prev[1])
    al2 = _pid_rate_axis(g, s, 2, integrate, e_r[2], yaw_ff[2], w[2], prev[2])
    ix, iy, iz = g[G_PID_J], g[G_PID_J + 1], g[G_PID_J + 2]
    h0, h1, h2 = ix * w[0], iy * w[1], iz * w[2]
    gy0, gy1, gy2 = w[1] * h2 - w[2] * h1, w[2] * h0 - w[0] * h2, w[0] * h1 - w[1] * h0  # cross
    t0, t1, t2 = ix * al0 + gy0, iy * al1 + gy1, iz * al2 + gy2
    _command(s, u1, t0, t1, t2, trig, rd, saturated)


@njit(inline="always")
def se3_tick(g, s, armed, on_ground, p, v, eul, w, trig, ref):  # pragma: no cover - compiled
    """`GeometricSe3._update` (arguments as `pid_tick`)."""
    if not armed:
        _reset(s, S_CMD)
        return
    gr = g[G_G]
    integrate = not on_ground
    acc0 = _se3_position_axis(g, s, 0, integrate, p[0] - ref[0], v[0] - ref[3], ref[6])
    acc1 = _se3_position_axis(g, s, 1, integrate, p[1] - ref[1], v[1] - ref[4], ref[7])
    acc2 = _se3_position_axis(g, s, 2, integrate, p[2] - ref[2], v[2] - ref[5], ref[8])
    m = g[G_SE3_M]
    fx, fy, fz, saturated = limit_tilt(m * acc0, m * acc1, m * (acc2 + gr), g[G_SE3_TAN], 0.05 * m * gr)
    r = rotation(trig[0], trig[1], trig[2], trig[3], eul[2])
    two = g[G_TWO]
    rd = attitude_from_thrust(fx, fy, fz, ref[12], two)
    f = fx * r[2] + fy * r[5] + fz * r[8]
    if f < 0.0:
        f, saturated = 0.0, True
    if f > g[G_THRUST_MAX]:
        f, saturated = g[G_THRUST_MAX], True
    # Ω_d from the flat outputs (feed-forward)
    b10, b11, b12 = rd[0], rd[3], rd[6]
    b20, b21, b22 = rd[1], rd[4], rd[7]
    b30, b31, b32 = rd[2], rd[5], rd[8]
    ad0, ad1, ad2 = ref[6], ref[7], ref[8]
    jd0, jd1, jd2 = ref[9], ref[10], ref[11]
    a_ref = math.sqrt(ad0**two + ad1**two + (ad2 + gr) ** two)
    jb3 = jd0 * b30 + jd1 * b31 + jd2 * b32
    h0, h1, h2 = (jd0 - jb3 * b30) / a_ref, (jd1 - jb3 * b31) / a_ref, (jd2 - jb3 * b32) / a_ref
    od0 = -(h0 * b20 + h1 * b21 + h2 * b22)
    od1 = h0 * b10 + h1 * b11 + h2 * b12
    od2 = ref[13] * b32
    e_r = attitude_error(r, rd)
    # Rᵀ·R_d·Ω_d
    q0 = rd[0] * od0 + rd[1] * od1 + rd[2] * od2
    q1 = rd[3] * od0 + rd[4] * od1 + rd[5] * od2
    q2 = rd[6] * od0 + rd[7] * od1 + rd[8] * od2
    wd = rt_times(r, q0, q1, q2)
    al0 = _se3_attitude_axis(g, s, 0, integrate, e_r[0], w[0] - wd[0])
    al1 = _se3_attitude_axis(g, s, 1, integrate, e_r[1], w[1] - wd[1])
    al2 = _se3_attitude_axis(g, s, 2, integrate, e_r[2], w[2] - wd[2])
    ix, iy, iz = g[G_SE3_J], g[G_SE3_J + 1], g[G_SE3_J + 2]
    hx, hy, hz = ix * w[0], iy * w[1], iz * w[2]
    gy0, gy1, gy2 = w[1] * hz - w[2] * hy, w[2] * hx - w[0] * hz, w[0] * hy - w[1] * hx
    ht0 = w[1] * wd[2] - w[2] * wd[1]  # Ω̂·RᵀR_d·Ω_d
    ht1 = w[2] * wd[0] - w[0] * wd[2]
    ht2 = w[0] * wd[1] - w[1] * wd[0]
    t0 = ix * al0 + gy0 - ix * ht0
    t1 = iy * al1 + gy1 - iy * ht1
    t2 = iz * al2 + gy2 - iz * ht2
    _command(s, f, t0, t1, t2, trig, rd, saturated)
