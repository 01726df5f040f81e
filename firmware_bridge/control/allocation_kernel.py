"""The control allocation as one compiled call (numba): `Allocator.allocate`'s loop on packed arrays.

`python_allocate` is `Allocator.allocate_reference` (eqs. 8–11, the priority saturation) written on a
float64 array of the allocator's constants (`pack`) and an output array: the same IEEE operations in the
same order, Python's ``min``/``max`` written as the comparisons they make (NaN and −0.0 behave the
same), the wrench's sums started from 0.0 as ``sum`` starts from 0. `compile_kernel` compiles this very
function with ``@njit(cache=True)`` (no ``fastmath``), so the compiled allocation equals the reference
bit for bit (tests/test_control_allocation.py). In a 250 Hz control tick it costs ~2 µs instead of ~8.

Nothing compiles, and numba is not imported, when this module is imported: `control.compiled.
ensure_compiled` compiles it beside the differentiator, before a control tick runs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# the packed constants: scalars, then m_t, m_x, m_y, m_z (n each), the allocation matrix's 4 rows
# (n each) and the motor order (n)
A_LO, A_HI, A_T_LO, A_T_HI, A_B, A_BY_VOLTAGE, A_KR, A_COEF, A_U_MAX, A_W_MAX, A_N = range(11)
A_HEAD = 11


def pack(allocator: Any) -> np.ndarray:
    """The constants of an `Allocator` as one float64 array (the very floats its Python path uses)."""
    a = allocator
    n = a.n
    head = [a.f_min, a.f_max, *a.thrust_range_n, a.b, 1.0 if a.by_voltage else 0.0, a.kr,
            a.rho / a.kr * a.c, a.u_max, a.w_max, float(n)]  # fmt: skip
    rows = [v for row in a.rows for v in row]
    assert len(rows) == 4 * n
    return np.array([*head, *a.m_t, *a.m_x, *a.m_y, *a.m_z, *rows, *a.order], dtype=np.float64)


def output_array(n: int) -> np.ndarray:
    """Where `python_allocate` writes: controls (n), rotor thrusts (n), the wrench (4)."""
    return np.zeros(2 * n + 4)


def python_allocate(u1, tx, ty, tz, c, out):  # type: ignore[no-untyped-def]
    """One allocation of (U1, τ) on packed constants ``c``; writes controls, thrusts and the wrench to
    ``out`` and returns (thrust saturated, k_rp, k_y). `compile_kernel` compiles this function."""
    lo, hi, t_lo, t_hi = c[A_LO], c[A_HI], c[A_T_LO], c[A_T_HI]
    n = int(c[A_N])
    mt, mx, my, mz = A_HEAD, A_HEAD + n, A_HEAD + 2 * n, A_HEAD + 3 * n
    rows, order = A_HEAD + 4 * n, A_HEAD + 8 * n
    if not math.isfinite(u1):
        u1 = 0.0
    thrust_sat = not (t_lo <= u1 <= t_hi)
    if t_lo > u1:  # u1 = min(max(u1, t_lo), t_hi)
        u1 = t_lo
    if t_hi < u1:
        u1 = t_hi
    if not math.isfinite(tx):
        tx = 0.0
    if not math.isfinite(ty):
        ty = 0.0
    if not math.isfinite(tz):
        tz = 0.0
    forces = out[n : 2 * n]
    for i in range(n):
        forces[i] = c[mt + i] * u1
    # roll and pitch, scaled to fit (_max_scale on rp = m_x·τx + m_y·τy)
    k_rp = 1.0
    for i in range(n):
        d = c[mx + i] * tx + c[my + i] * ty
        if d > 1e-15:
            q = (hi - forces[i]) / d
            if q < k_rp:
                k_rp = q
        elif d < -1e-15:
            q = (lo - forces[i]) / d
            if q < k_rp:
                k_rp = q
    if not k_rp > 0.0:  # max(0.0, k): 0.0 unless k > 0.0 (also for −0.0 and NaN)
        k_rp = 0.0
    for i in range(n):
        forces[i] = forces[i] + k_rp * (c[mx + i] * tx + c[my + i] * ty)
    # yaw last (_max_scale on m_z·τz)
    k_y = 1.0
    for i in range(n):
        d = c[mz + i] * tz
        if d > 1e-15:
            q = (hi - forces[i]) / d
            if q < k_y:
                k_y = q
        elif d < -1e-15:
            q = (lo - forces[i]) / d
            if q < k_y:
                k_y = q
    if not k_y > 0.0:
        k_y = 0.0
    for i in range(n):
        f = forces[i] + k_y * (c[mz + i] * tz)
        forces[i] = hi if f > hi else (lo if f < lo else f)
    for r in range(4):
        acc = 0.0
        for i in range(n):
            acc = acc + c[rows + r * n + i] * forces[i]
        out[2 * n + r] = acc
    b = c[A_B]
    if c[A_BY_VOLTAGE] != 0.0:
        kr, coef, u_max = c[A_KR], c[A_COEF], c[A_U_MAX]
        for i in range(n):
            f = forces[int(c[order + i])]
            w = math.sqrt((f if f > 0.0 else 0.0) / b)  # (eq. 9)
            u = (kr * w + coef * w * w) / u_max  # (eq. 8), ω̇ = 0
            out[i] = 1.0 if u > 1.0 else (0.0 if u < 0.0 else u)
    else:
        w_max = c[A_W_MAX]
        for i in range(n):
            f = forces[int(c[order + i])]
            u = math.sqrt((f if f > 0.0 else 0.0) / b) / w_max
            out[i] = 1.0 if u > 1.0 else (0.0 if u < 0.0 else u)
    return thrust_sat, k_rp, k_y


def compile_kernel() -> Any:
    """The numba dispatcher of `python_allocate`, compiled for floats (or loaded from numba's cache)."""
    import numba

    dispatcher = numba.njit(cache=True)(python_allocate)
    c = np.zeros(A_HEAD + 9)
    c[A_N] = c[A_B] = c[A_HI] = c[A_U_MAX] = c[A_W_MAX] = 1.0
    dispatcher(0.0, 0.0, 0.0, 0.0, c, output_array(1))  # compile (or load the cache)
    return dispatcher
