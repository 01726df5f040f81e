"""Compiled control ticks (numba): the SMC of `smc.py` and the scalar helpers the three controllers share.

`smc_tick` is one `SlidingModeController.update` (eqs. 20–26, 34–35, 44–46, 50–53, 59) on the packed
gains and state arrays of `packing.py`; `kernels_baselines.py` holds the PID and SE(3) ticks. Each
performs the Python reference's IEEE operations in the same order, so the compiled closed loop
(`firmware_bridge.harness.closed_loop`) equals the plain one bit for bit
(tests/test_closed_loop_compiled.py). What that takes, beyond no ``fastmath``:

- ``x ** 2`` in Python calls the C library's ``pow(x, 2.0)``, which differs from ``x * x`` in about
  one case in a thousand; LLVM rewrites a ``pow`` by the constant 2.0 into ``x * x``, so the kernels
  raise to ``two``, a 2.0 read from the gains array at run time (`G_TWO`);
- ``math.hypot`` is CPython's own algorithm (`py_hypot`, not the C library's ``hypot``);
- ``math.cbrt`` is libm's ``cbrt``, called as an external symbol (as `control/compiled.py` does);
- Python's ``min``/``max``/``%`` are written out as the comparisons and ``fmod`` they perform.

The helpers are ``inline="always"`` (inlined into the caller's body: a numba call that passes arrays
costs two atomic reference-count operations per array, more than a tick's arithmetic). Importing this
module imports numba but compiles nothing; `firmware_bridge.harness.closed_loop.ensure_compiled` does.
"""

from __future__ import annotations

import math

from numba import njit
from numba import types as nb

from firmware_bridge.control.packing import (
    C_DHAT,
    C_EUL,
    C_MHAT,
    C_S1,
    C_S2,
    C_SAT,
    C_TAU,
    C_U1,
    C_U2,
    G_C1,
    G_C2,
    G_DH,
    G_DHAT_MAX,
    G_DK1,
    G_DK2,
    G_DN,
    G_DT,
    G_EPS,
    G_EPS2,
    G_ETA2,
    G_G,
    G_GAMMA1,
    G_GAMMA2,
    G_INV_PHI,
    G_J0,
    G_L1,
    G_L2,
    G_MMAX,
    G_MMIN,
    G_RAMP,
    G_SCALE_J,
    G_TAN_TILT,
    G_THRUST_MAX,
    G_UZ_MIN,
    S_CMD,
    S_DHAT,
    S_DPHI,
    S_DTHETA,
    S_MHAT,
)

cbrt = nb.ExternalFunction("cbrt", nb.float64(nb.float64))  # libm's, as math.cbrt
fmod = nb.ExternalFunction("fmod", nb.float64(nb.float64, nb.float64))  # libm's, as float_rem
_P97 = 9.0 / 7.0
_T27 = 134217729.0  # 2**27 + 1, Veltkamp's constant
_DBL_MIN = 2.2250738585072014e-308


# ------------------------------------------------------------------ Python's scalar semantics


@njit(inline="always")
def py_hypot(a, b):  # pragma: no cover - compiled
    """``math.hypot(a, b)``: CPython 3.10–3.11's vector_norm (Modules/mathmodule.c): lossless scaling,
    Veltkamp–Dekker squaring, compensated summation, a differentially corrected square root."""
    x, y = abs(a), abs(b)
    mx = 0.0
    if x > mx:
        mx = x
    if y > mx:
        mx = y
    if math.isinf(mx):
        return mx
    if math.isnan(x) or math.isnan(y):
        return math.nan
    if mx == 0.0:
        return mx
    pre = 1.0
    max_e = math.frexp(mx)[1]
    if max_e < -1023:  # subnormal: rescale first
        x, y, mx, pre = x / _DBL_MIN, y / _DBL_MIN, mx / _DBL_MIN, _DBL_MIN
        max_e = math.frexp(mx)[1]
    scale = math.ldexp(1.0, -max_e)
    csum, frac1, frac2, frac3 = 1.0, 0.0, 0.0, 0.0
    for v in (x, y):
        v = v * scale
        t = v * _T27
        hi = t - (t - v)
        lo = v - hi
        q = hi * hi
        old = csum
        csum += q
        frac1 += (old - csum) + q
        q = 2.0 * hi * lo
        old = csum
        csum += q
        frac2 += (old - csum) + q
        frac3 += lo * lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2 + frac3))
    t = h * _T27
    hi = t - (t - h)
    lo = h - hi
    q = -hi * hi
    old = csum
    csum += q
    frac1 += (old - csum) + q
    q = -2.0 * hi * lo
    old = csum
    csum += q
    frac2 += (old - csum) + q
    q = -lo * lo
    old = csum
    csum += q
    frac3 += (old - csum) + q
    q = csum - 1.0 + (frac1 + frac2 + frac3)
    r = (h + q / (2.0 * h)) / scale
    return r if pre == 1.0 else pre * r


@njit(inline="always")
def clip(x, lo, hi):  # pragma: no cover - compiled
    """``smc._clip``: lo if x < lo else hi if x > hi else x."""
    return lo if x < lo else (hi if x > hi else x)


@njit(inline="always")
def clip_abs(x, limit):  # pragma: no cover - compiled
    """``attitude_model.clip_abs``."""
    return -limit if x < -limit else (limit if x > limit else x)


@njit(inline="always")
def py_mod(x, y):  # pragma: no cover - compiled
    """Python's float ``x % y`` (CPython's float_rem)."""
    mod = fmod(x, y)
    if mod != 0.0:
        if (y < 0.0) != (mod < 0.0):
            mod += y
    else:
        mod = math.copysign(0.0, y)
    return mod


@njit(inline="always")
def wrap_pi(angle):  # pragma: no cover - compiled
    """``attitude_model.wrap_pi``: (angle + π) % 2π − π."""
    return py_mod(angle + math.pi, 2.0 * math.pi) - math.pi


@njit(inline="always")
def py_max_min_unit(x):  # pragma: no cover - compiled
    """``max(-1.0, min(1.0, x))`` as Python evaluates it (NaN gives 1.0)."""
    m = x if x < 1.0 else 1.0
    return m if m > -1.0 else -1.0


# ------------------------------------------------------------------ the differentiator (eq. 59)


@njit(inline="always")
def differentiate(g, s, o, v):  # pragma: no cover - compiled
    """`FiniteTimeDifferentiator.update(v, dt)` on the state ``s[o:o + 5]`` (x1, x2, x3, v_prev,
    initialised); returns (x2 ≈ v̇, x3 ≈ v̈). The sub-step loop is `compiled.python_steps`."""
    if s[o + 4] == 0.0:  # docs/design.md §3 item 12: x1(0) = v(0), not 0
        s[o], s[o + 1], s[o + 2], s[o + 3], s[o + 4] = v, 0.0, 0.0, v, 1.0
        return 0.0, 0.0
    if not (math.isfinite(v) and g[G_DT] > 0.0):
        return s[o + 1], s[o + 2]
    n = g[G_DN]
    h, eps, eps2, k1, k2 = g[G_DH], g[G_EPS], g[G_EPS2], g[G_DK1], g[G_DK2]
    x1, x2, x3 = s[o], s[o + 1], s[o + 2]
    slope = (v - s[o + 3]) / n if g[G_RAMP] != 0.0 else 0.0
    s[o + 3] = v
    vi = v
    for _ in range(int(n)):
        # (eq. 59): ε³·ẋ3 = −2^{3/5}·4·sig^{1/3}(x1 − v + sig^{9/7}(ε·x2)) − 4·sig^{3/5}(ε²·x3)
        sx = eps * x2
        a = x1 - vi + (sx**_P97 if sx >= 0.0 else -((-sx) ** _P97))
        b = eps2 * x3
        dx3 = k1 * cbrt(a) + k2 * (b**0.6 if b >= 0.0 else -((-b) ** 0.6))
        vi += slope
        x1 += h * x2
        x2 += h * x3
        x3 -= dx3
    s[o], s[o + 1], s[o + 2] = x1, x2, x3
    return x2, x3


# ------------------------------------------------------------------ the SMC


@njit(inline="always")
def smc_tick(g, s, armed, on_ground, p, v, eul, rate, trig, ref):  # pragma: no cover - compiled
    """`SlidingModeController._update`: the command into ``s[S_CMD:]``, the state advanced.

    ``p``, ``v``, ``eul`` (φ, θ, ψ), ``rate`` (Θ̇) are tuples; ``trig`` = (sin φ, cos φ, sin θ, cos θ,
    tan θ) of the same φ, θ; ``ref`` = (P_d, Ṗ_d, P̈_d, jerk: 12 floats, ψ_d, ψ̇_d, ψ̈_d)."""
    c = S_CMD
    if not armed:  # attitude.reset(); zero command with m̂ and d̂_F shown
        for o in (S_DPHI, S_DTHETA):
            s[o] = s[o + 1] = s[o + 2] = s[o + 4] = 0.0
        for i in range(21):
            s[c + i] = 0.0
        s[c + C_MHAT] = s[S_MHAT]
        s[c + C_DHAT], s[c + C_DHAT + 1], s[c + C_DHAT + 2] = s[S_DHAT], s[S_DHAT + 1], s[S_DHAT + 2]
        return
    gr = g[G_G]
    c1 = g[G_C1]
    l10, l11, l12 = g[G_L1], g[G_L1 + 1], g[G_L1 + 2]
    # PositionLoop.update. (eq. 20): e_p = P − P_d, and its rate
    ex, ey, ez = p[0] - ref[0], p[1] - ref[1], p[2] - ref[2]
    dex, dey, dez = v[0] - ref[3], v[1] - ref[4], v[2] - ref[5]
    # (eq. 22): σ1 = ė_p + λ1·e_p
    s1x, s1y, s1z = dex + l10 * ex, dey + l11 * ey, dez + l12 * ez
    # (eq. 24): Ū_p = g·e3 + P̈_d − c1·σ1 − λ1·ė_p
    ubx = ref[6] - c1 * s1x - l10 * dex
    uby = ref[7] - c1 * s1y - l11 * dey
    ubz = gr + ref[8] - c1 * s1z - l12 * dez
    # (eq. 23): U_p = m̂·Ū_p − d̂_F
    m_hat = s[S_MHAT]
    dh0, dh1, dh2 = s[S_DHAT], s[S_DHAT + 1], s[S_DHAT + 2]
    ux = m_hat * ubx - dh0
    uy = m_hat * uby - dh1
    uz = m_hat * ubz - dh2
    saturated = False
    if uz < g[G_UZ_MIN]:  # U_z kept positive: eqs. 44–46 divide by it
        uz = g[G_UZ_MIN]
        saturated = True
    hh = py_hypot(ux, uy)
    h_max = uz * g[G_TAN_TILT]
    if hh > h_max:  # commanded tilt limited, U_z kept
        k = h_max / hh
        ux *= k
        uy *= k
        saturated = True
    norm = math.sqrt(ux * ux + uy * uy + uz * uz)
    if norm > g[G_THRUST_MAX]:  # thrust ceiling (realistic mode): keep the direction
        k = g[G_THRUST_MAX] / norm
        ux *= k
        uy *= k
        uz *= k
        saturated = True
    psi_d = ref[12]
    cpsi, spsi = math.cos(psi_d), math.sin(psi_d)
    theta_d = math.atan((ux * cpsi + uy * spsi) / uz)  # (eq. 44)
    ctd = math.cos(theta_d)
    phi_d = math.atan(ctd * (ux * spsi - uy * cpsi) / uz)  # (eq. 45)
    u1 = uz / (math.cos(phi_d) * ctd)  # (eq. 46)
    if (not on_ground) and not saturated:
        dt = g[G_DT]
        # (eq. 26) with the projection of eqs. 34–35 (docs/design.md §3 item 7)
        g1 = g[G_GAMMA1]
        dh = (dh0, dh1, dh2)
        sig = (s1x, s1y, s1z)
        for i in range(3):
            bound = g[G_DHAT_MAX + i]
            val, rate_i = dh[i], g1 * sig[i]
            if (val >= bound and rate_i > 0.0) or (val <= -bound and rate_i < 0.0):  # project_box
                rate_i = 0.0
            s[S_DHAT + i] = clip(val + dt * rate_i, -bound, bound)
        m_rate = -g[G_GAMMA2] * (s1x * ubx + s1y * uby + s1z * ubz)
        m_min, m_max = g[G_MMIN], g[G_MMAX]
        if (m_hat >= m_max and m_rate > 0.0) or (m_hat <= m_min and m_rate < 0.0):  # project_mass
            m_rate = 0.0
        s[S_MHAT] = clip(m_hat + dt * m_rate, m_min, m_max)
    # AttitudeLoop.update
    dphi_d, ddphi_d = differentiate(g, s, S_DPHI, phi_d)  # (eq. 59)
    dtheta_d, ddtheta_d = differentiate(g, s, S_DTHETA, theta_d)  # (eq. 59)
    phi, theta, psi = eul
    dphi, dtheta, dpsi = rate
    l20, l21, l22 = g[G_L2], g[G_L2 + 1], g[G_L2 + 2]
    # (eq. 50) (ψ wrapped: docs/design.md §3 item 8)
    e1, e2, e3 = phi - phi_d, theta - theta_d, wrap_pi(psi - psi_d)
    de1, de2, de3 = dphi - dphi_d, dtheta - dtheta_d, dpsi - ref[13]
    # (eq. 52): σ2 = Θ̇_e + λ2·Θ_e
    q1, q2, q3 = de1 + l20 * e1, de2 + l21 * e2, de3 + l22 * e3
    # (eq. 51) differentiated: Θ̈_r = Θ̈_d − λ2·Θ̇_e
    ar0, ar1, ar2 = ddphi_d - l20 * de1, ddtheta_d - l21 * de2, ref[14] - l22 * de3
    c2, eta, inv_phi = g[G_C2], g[G_ETA2], g[G_INV_PHI]
    # (eq. 53) with sat(σ2/Φ) for sgn(σ2)
    z = q1 * inv_phi
    f1 = -c2 * q1 - eta * (-1.0 if z < -1.0 else (1.0 if z > 1.0 else z))
    z = q2 * inv_phi
    f2 = -c2 * q2 - eta * (-1.0 if z < -1.0 else (1.0 if z > 1.0 else z))
    z = q3 * inv_phi
    f3 = -c2 * q3 - eta * (-1.0 if z < -1.0 else (1.0 if z > 1.0 else z))
    sp, cp, st, ct, tt = trig
    ixx, iyy, izz = g[G_J0], g[G_J0 + 1], g[G_J0 + 2]
    cq0, cq1, cq2 = c_times_rate(sp, cp, st, ct, dphi, dtheta, dpsi, ixx, iyy, izz)
    if g[G_SCALE_J] != 0.0:
        ja0, ja1, ja2 = j_times(sp, cp, st, ct, ixx, iyy, izz, ar0 + f1, ar1 + f2, ar2 + f3)
        u20, u21, u22 = ja0 + cq0, ja1 + cq1, ja2 + cq2
    else:
        ja0, ja1, ja2 = j_times(sp, cp, st, ct, ixx, iyy, izz, ar0, ar1, ar2)
        u20, u21, u22 = ja0 + cq0 + f1, ja1 + cq1 + f2, ja2 + cq2 + f3
    # τ = W⁻ᵀ·U2 (docs/design.md §3 item 2)
    s[c + C_U1] = u1
    s[c + C_TAU] = u20
    s[c + C_TAU + 1] = sp * tt * u20 + cp * u21 + sp / ct * u22
    s[c + C_TAU + 2] = cp * tt * u20 - sp * u21 + cp / ct * u22
    s[c + C_U2], s[c + C_U2 + 1], s[c + C_U2 + 2] = u20, u21, u22
    s[c + C_EUL], s[c + C_EUL + 1], s[c + C_EUL + 2] = phi_d, theta_d, psi_d
    s[c + C_MHAT] = s[S_MHAT]
    s[c + C_DHAT], s[c + C_DHAT + 1], s[c + C_DHAT + 2] = s[S_DHAT], s[S_DHAT + 1], s[S_DHAT + 2]
    s[c + C_S1], s[c + C_S1 + 1], s[c + C_S1 + 2] = s1x, s1y, s1z
    s[c + C_S2], s[c + C_S2 + 1], s[c + C_S2 + 2] = q1, q2, q3
    s[c + C_SAT] = 1.0 if saturated else 0.0


# ------------------------------------------------------------------ the Euler–Lagrange model


@njit(inline="always")
def j_times(sp, cp, st, ct, ixx, iyy, izz, a1, a2, a3):  # pragma: no cover - compiled
    """`attitude_model.j_times`: J(Θ)·a with J of eq. 4."""
    j13 = -ixx * st  # (eq. 4)
    j22 = iyy * cp * cp + izz * sp * sp
    j23 = (iyy - izz) * sp * cp * ct
    j33 = ixx * st * st + iyy * sp * sp * ct * ct + izz * cp * cp * ct * ct
    return ixx * a1 + j13 * a3, j22 * a2 + j23 * a3, j13 * a1 + j23 * a2 + j33 * a3


@njit(inline="always")
def c_times_rate(sp, cp, st, ct, dphi, dtheta, dpsi, ixx, iyy, izz):  # pragma: no cover - compiled
    """`attitude_model.c_times_rate`: C(Θ, Θ̇)·Θ̇ as Wᵀ·(I·Ẇ·Θ̇ + ω × I·ω) (docs/design.md §3 item 3)."""
    wx = dphi - st * dpsi  # ω = W·Θ̇
    wy = cp * dtheta + sp * ct * dpsi
    wz = -sp * dtheta + cp * ct * dpsi
    ax = -ct * dtheta * dpsi  # Ẇ·Θ̇
    ay = -sp * dphi * dtheta + (cp * ct * dphi - sp * st * dtheta) * dpsi
    az = -cp * dphi * dtheta - (sp * ct * dphi + cp * st * dtheta) * dpsi
    hx, hy, hz = ixx * wx, iyy * wy, izz * wz
    bx = ixx * ax + wy * hz - wz * hy
    by = iyy * ay + wz * hx - wx * hz
    bz = izz * az + wx * hy - wy * hx
    return bx, cp * by - sp * bz, -st * bx + sp * ct * by + cp * ct * bz


@njit(inline="always")
def w_t_times(sp, cp, st, ct, tx, ty, tz):  # pragma: no cover - compiled
    """`attitude_model.w_t_times`: Wᵀ·τ."""
    return tx, cp * ty - sp * tz, -st * tx + sp * ct * ty + cp * ct * tz
