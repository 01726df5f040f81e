"""The compiled closed loop (numba): plant, reference and controller of paper mode in one kernel.

`fly_one` flies vehicle ``i`` of a batch for ``n_ticks`` control ticks: per tick, exactly what
`simulate.run_setup`'s plain loop does — `state_from_plant` (ZYX Euler angles from q, Θ̇ = W⁻¹·ω), the
reference (eq. 60's spiral, or a hover point), the `FiniteInputsGuard` and one controller tick
(`control.kernels.smc_tick`, `kernels_baselines.pid_tick` / `se3_tick`), the wrench command held by
`Plant.advance_tick` (a non-finite one counted and the last held), a recorded row every
``rec_every``-th tick, the plant's `quav_sitl.physics.compiled.advance`, and the divergence test. The
operations are the reference's, in its order, so the two loops agree bit for bit
(tests/test_closed_loop_compiled.py). `fly_smc`, `fly_pid` and `fly_se3` (`FLY`) run the vehicles of a batch
one after the other, without the GIL, so that `CompiledBatch` can fly blocks of vehicles on threads (each
vehicle is independent: the same bits either way). The controller is a compile-time constant of
`fly_one` (``numba.literally``): each compiles, and is cached, on its own, and a call dispatches at once.

The layouts of the arrays are in `firmware_bridge.harness.closed_loop_layout` (``I_*``, ``T_*``) and
`firmware_bridge.control.packing`. Importing this module imports numba and compiles nothing.
"""

from __future__ import annotations

import math

from numba import literally, njit

from firmware_bridge.control.kernels import py_max_min_unit, smc_tick
from firmware_bridge.control.kernels_baselines import pid_tick, se3_tick
from firmware_bridge.control.packing import C_SAT, C_TAU, C_U1, G_TWO, S_CMD, S_INVALID
from firmware_bridge.harness.closed_loop_layout import (
    DIVERGED,
    DIVERGED_POS_M,
    I_GROUND,
    I_HZ,
    I_INVALID_CMD,
    I_REC,
    I_SAT,
    I_STATUS,
    I_STEP,
    I_TICKS,
    R_FULL,
    T_HOVER,
    T_KIND,
)
from quav_sitl.physics.compiled import _M_MASS, _M_NMASS, _S_NOW, advance, now


@njit(inline="always")
def _reference(tr, t):  # pragma: no cover - compiled
    """`trajectories.Spiral.sample` / `Hover.sample` at ``t``: (P_d, Ṗ_d, P̈_d, jerk, ψ_d, ψ̇_d, ψ̈_d)."""
    if tr[T_KIND] == T_HOVER:
        return (tr[1], tr[2], tr[3], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, tr[4], 0.0, 0.0)
    r, w, cx, cy, cz, climb, yaw = tr[1], tr[2], tr[3], tr[4], tr[5], tr[6], tr[7]
    rw, rw2, rw3 = tr[8], tr[9], tr[10]
    c, s = math.cos(w * t), math.sin(w * t)
    return (
        cx + r * c, cy + r * s, cz + climb * t,  # (eq. 60)
        -rw * s, rw * c, climb,  # (eq. 60) differentiated analytically
        -rw2 * c, -rw2 * s, 0.0,
        rw3 * s, -rw3 * c, 0.0,
        yaw, 0.0, 0.0,
    )  # fmt: skip


@njit(cache=True, nogil=True)
def fly_one(
    i, kind, xs, ms, acts, gs, cs, trs, iv, rec, sa, armed, spt, n_ticks, tick0, rec_every
):  # pragma: no cover - compiled
    """Vehicle ``i``: ``n_ticks`` ticks from global tick ``tick0`` (stops at divergence); rows into
    ``rec[i, iv[i, I_REC]:]`` (all `R_FULL` columns, or err_norm_m alone when ``rec`` has one).
    ``kind`` (0 SMC, 1 PID, 2 SE(3)) is a compile-time constant: each controller compiles on its own."""
    literally(kind)
    x, m, g, s, tr, act, sai = xs[i], ms[i], gs[i], cs[i], trs[i], acts[i], sa[i]
    full = rec.shape[2] > 1
    hz = iv[i, I_HZ]
    two = g[G_TWO]
    n_mass = int(m[_M_NMASS])
    c = S_CMD
    on_ground = iv[i, I_GROUND] != 0
    for k in range(n_ticks):
        if iv[i, I_STATUS] != 0:
            return
        step = iv[i, I_STEP]
        t_us = step * 1_000_000 // hz
        t_s = t_us / 1e6
        # state_from_plant: ZYX Euler angles of q (quat_to_euler), Θ̇ = W⁻¹·ω (euler_rates)
        px, py, pz, vx, vy, vz = x[0], x[1], x[2], x[3], x[4], x[5]
        qw, qx, qy, qz = x[6], x[7], x[8], x[9]
        wx, wy, wz = x[10], x[11], x[12]
        r20 = 2.0 * (qx * qz - qw * qy)
        r21 = 2.0 * (qy * qz + qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        r10 = 2.0 * (qx * qy + qw * qz)
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        phi, theta, psi = math.atan2(r21, r22), math.asin(py_max_min_unit(-r20)), math.atan2(r10, r00)
        sp, cp = math.sin(phi), math.cos(phi)
        st, ct, tt = math.sin(theta), math.cos(theta), math.tan(theta)
        dphi = wx + sp * tt * wy + cp * tt * wz
        dtheta = cp * wy - sp * wz
        dpsi = (sp * wy + cp * wz) / ct
        ref = _reference(tr, t_s)
        # FiniteInputsGuard: a non-finite input is counted and answered with the last command
        total = (
            px + py + pz + vx + vy + vz + phi + theta + psi + dphi + dtheta + dpsi + wx + wy + wz
            + ref[0] + ref[1] + ref[2] + ref[3] + ref[4] + ref[5] + ref[6] + ref[7] + ref[8]
            + ref[9] + ref[10] + ref[11] + ref[12] + ref[13] + ref[14]
        )  # fmt: skip
        if total - total == 0.0:
            p, v, eul, trig = (px, py, pz), (vx, vy, vz), (phi, theta, psi), (sp, cp, st, ct, tt)
            if kind == 0:
                smc_tick(g, s, armed, on_ground, p, v, eul, (dphi, dtheta, dpsi), trig, ref)
            elif kind == 1:
                pid_tick(g, s, armed, on_ground, p, v, eul, (wx, wy, wz), trig, ref)
            else:
                se3_tick(g, s, armed, on_ground, p, v, eul, (wx, wy, wz), trig, ref)
        else:
            s[S_INVALID] += 1.0
        if s[c + C_SAT] != 0.0:
            iv[i, I_SAT] += 1
        # Plant.advance_tick(WrenchCommand(u1, τ)): a non-finite command is counted, the last one held
        a0, a1, a2, a3 = s[c + C_U1], s[c + C_TAU], s[c + C_TAU + 1], s[c + C_TAU + 2]
        if math.isfinite(a0) and math.isfinite(a1) and math.isfinite(a2) and math.isfinite(a3):
            act[0], act[1], act[2], act[3] = a0, a1, a2, a3
        else:
            iv[i, I_INVALID_CMD] += 1
        if (tick0 + k) % rec_every == 0:
            row = iv[i, I_REC]
            iv[i, I_REC] = row + 1
            e0, e1, e2 = px - ref[0], py - ref[1], pz - ref[2]
            err = math.sqrt(e0**two + e1**two + e2**two)
            out = rec[i, row]
            if not full:
                out[0] = err
            else:
                _record_row(out, s, t_s, t_us, x, ref, e0, e1, e2, err, phi, theta, psi, armed)
                now(x, (act[0], act[1], act[2], act[3]), m, step, on_ground, sai)  # Plant.truth()
                km = 0
                t_plant = step / hz
                for j in range(n_mass):  # MassSchedule.mass_at
                    if t_plant >= m[_M_MASS + j]:
                        km = j
                out[R_FULL - 7] = m[_M_MASS + n_mass + km]
                for j in range(6):
                    out[R_FULL - 6 + j] = sai[_S_NOW + j]
        on_ground = advance(x, (act[0], act[1], act[2], act[3]), m, step, spt, on_ground)
        iv[i, I_GROUND] = 1 if on_ground else 0
        iv[i, I_STEP] = step + spt
        iv[i, I_TICKS] += 1
        if not (abs(x[0]) < DIVERGED_POS_M and abs(x[1]) < DIVERGED_POS_M and abs(x[2]) < DIVERGED_POS_M):
            iv[i, I_STATUS] = DIVERGED  # also catches NaN
            return
        if not math.isfinite(x[6] + x[7] + x[8] + x[9] + x[10] + x[11] + x[12] + x[3] + x[4] + x[5]):
            iv[i, I_STATUS] = DIVERGED
            return


@njit(inline="always")
def _record_row(
    out, s, t_s, t_us, x, ref, e0, e1, e2, err, phi, theta, psi, armed
):  # pragma: no cover - compiled
    """The telemetry columns of `simulate.run_setup`'s row (the truth columns are written after)."""
    c = S_CMD
    out[0], out[1] = t_s, t_us
    for j in range(6):
        out[2 + j] = x[j]  # pos_enu_m, vel_enu_mps
    out[8], out[9], out[10] = ref[0], ref[1], ref[2]
    out[11], out[12], out[13], out[14] = e0, e1, e2, err
    out[15], out[16], out[17] = phi, theta, psi
    # euler_cmd (3), u1, u2 (3), τ (3), m̂, d̂_F (3), σ1 (3), σ2 (3), saturated: the command block
    out[18], out[19], out[20] = s[c + 7], s[c + 8], s[c + 9]
    out[21] = s[c]
    for j in range(3):
        out[22 + j] = s[c + 4 + j]
        out[25 + j] = s[c + 1 + j]
    for j in range(10):
        out[28 + j] = s[c + 10 + j]
    out[38] = s[c + 20]
    out[39] = 1.0 if armed else 0.0


@njit(cache=True, nogil=True)
def fly_smc(
    xs, ms, acts, gs, cs, trs, iv, rec, sa, armed, spt, n_ticks, tick0, rec_every
):  # pragma: no cover - compiled
    """Every vehicle of the batch with the SMC, one after the other, without the GIL (`CompiledBatch`
    runs blocks of vehicles on threads)."""
    for i in range(xs.shape[0]):
        fly_one(i, 0, xs, ms, acts, gs, cs, trs, iv, rec, sa, armed, spt, n_ticks, tick0, rec_every)


@njit(cache=True, nogil=True)
def fly_pid(
    xs, ms, acts, gs, cs, trs, iv, rec, sa, armed, spt, n_ticks, tick0, rec_every
):  # pragma: no cover - compiled
    """`fly_smc` with the PID."""
    for i in range(xs.shape[0]):
        fly_one(i, 1, xs, ms, acts, gs, cs, trs, iv, rec, sa, armed, spt, n_ticks, tick0, rec_every)


@njit(cache=True, nogil=True)
def fly_se3(
    xs, ms, acts, gs, cs, trs, iv, rec, sa, armed, spt, n_ticks, tick0, rec_every
):  # pragma: no cover - compiled
    """`fly_smc` with SE(3)."""
    for i in range(xs.shape[0]):
        fly_one(i, 2, xs, ms, acts, gs, cs, trs, iv, rec, sa, armed, spt, n_ticks, tick0, rec_every)


FLY = (fly_smc, fly_pid, fly_se3)  # by `packing.KINDS` index
