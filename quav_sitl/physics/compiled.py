"""The compiled fast path (numba): a whole control tick of the plant, and a sensor reading, per call.

- `advance` runs n physics steps of `dynamics.step_vector` on a state array in place: the scenario's
  disturbances at the RK4 stage times, the mass schedule, the gusts (held over each step, then advanced
  with normals the caller drew), the take-off test, RK4, the quaternion re-normalisation, the rotor-speed
  clamp and the touch-down;
- `now` gives d_F, d_Γ and the world acceleration at an instant (`Plant.truth`);
- `sense` is `now` followed by `SensorModel.imu` (`Plant.sensors`); `CompiledSensorModel` is a
  `SensorModel` whose noise state lives in an array so that `sense` can advance it.

Each kernel performs exactly the reference's IEEE operations in the same order: `dynamics.derivative`,
`dynamics.rk4`, `dynamics.vertical_force`, `dynamics.touch_down`, `disturbances.make_profile` (its
``+ phase``, ``+ offset`` and ``* scale`` kept even where they are 0 or 1), `GustProcess`,
`MassSchedule.mass_at`, `reference.compile_accel`, `SensorModel.imu`; Python's ``min``/``max`` are written as
the comparisons they make (NaN and −0.0 behave the same). Compiled with ``@njit(cache=True)`` and no
``fastmath``: LLVM neither reassociates nor fuses a multiply-add, ``sqrt`` is correctly rounded, and
``sin`` and ``**`` call the C library's ``sin`` and ``pow``, as CPython's ``math`` does. So the results
equal the reference bit for bit (tests/test_physics_compiled.py holds them to that over whole flights
of every shipped scenario). Division by zero raises ZeroDivisionError, as in Python.

The model and sensor constants are packed once into float64 arrays (`pack_model`, `pack_sensors`, with
the ``_M_*``/``_S_*`` offsets below) so that a call crosses into numba with a handful of arguments
(about 1 µs of dispatch). Importing this module imports numba; `backend.resolve` falls back to the
pure-Python reference when that fails. Change the physics in `dynamics.py` first, then here.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from quav_sitl.contracts.frames import ZURICH, GeoPoint
from quav_sitl.contracts.params import (
    ConstantDisturbance,
    Disturbance,
    NoiseProfile,
    RampDisturbance,
    SinusoidDisturbance,
)
from quav_sitl.physics.disturbances import GustProcess
from quav_sitl.physics.dynamics import constants
from quav_sitl.physics.model import N_BODY, PlantModel
from quav_sitl.physics.sensors import (
    BLOCK,
    ISA_EXPONENT,
    ISA_LAPSE_K_PER_M,
    ISA_P0_HPA,
    ISA_T0_K,
    KELVIN,
    ImuSample,
    SensorModel,
)

Vec3 = tuple[float, float, float]

# ------------------------------------------------------------------------------ the packed model array
# scalars: the `dynamics.constants` entries by name, then the speed limits, rotor count, state length,
# physics step and rate
_M_K1, _M_C, _M_KX, _M_KY, _M_KZ, _M_IIXX, _M_IIYY, _M_IIZZ, _M_KV, _M_B2, _M_G = range(11)
_M_WMIN, _M_WMAX, _M_NROT, _M_NX, _M_H, _M_HZ = range(11, 17)
# disturbance profiles: kind, then 13 parameters: constant value·scale (3); sinusoid amplitude (3),
# ω (3), phase (3), offset (3), scale; ramp rate (3), start, stop, scale
_NONE, _CONSTANT, _SINUSOID, _RAMP = 0.0, 1.0, 2.0, 3.0  # a gust's deterministic part is none
_M_FORCE, _M_TORQUE = 17, 31
# gust processes: on (0/1), decay, drive (3), mean (3)
_M_GUST_F, _M_GUST_T = 45, 53
_M_NMASS, _M_COEF = 61, 62  # the mass schedule's length; the offset of the rotor coefficients
_M_MASS = 63  # the mass times (n), the masses (n), then the rotors' x, y, z coefficients (n_rot each)


def _profile_row(dist: Disturbance, scale: float) -> list[float]:
    """[kind, 13 parameters] of `disturbances.make_profile(dist, scale=scale)`."""
    if isinstance(dist, SinusoidDisturbance):
        return [
            _SINUSOID, *dist.amplitude, *dist.omega_rad_s, *dist.phase_rad, *dist.offset, float(scale)
        ]  # fmt: skip
    if isinstance(dist, ConstantDisturbance):  # make_profile multiplies once, when it is built
        v = dist.value
        return [_CONSTANT, v[0] * scale, v[1] * scale, v[2] * scale, *([0.0] * 10)]
    if isinstance(dist, RampDisturbance):
        return [_RAMP, *dist.rate_per_s, dist.start_s, dist.stop_s, float(scale), *([0.0] * 7)]
    return [_NONE, *([0.0] * 13)]


def _gust_row(gust: GustProcess | None) -> list[float]:
    return [0.0] * 8 if gust is None else [1.0, gust.decay, *gust.drive, *gust.mean]


def pack_model(
    model: PlantModel, gust_f: GustProcess | None = None, gust_g: GustProcess | None = None
) -> np.ndarray:
    """The model (with its gust processes' constants) as the float64 array the kernels read."""
    k = constants(model)  # the reference's constants: the same floats
    rotors = model.actuation == "rotors"
    n_rot = model.n_rotors if rotors else 0
    dist = model.scenario.disturbance
    sched = model.scenario.mass
    head = [k[0], k[1], k[5], k[6], k[7], k[8], k[9], k[10], k[12], k[13], k[14]]
    head += [
        model.speed_min_rad_s,
        model.speed_max_rad_s,
        n_rot,
        N_BODY + n_rot,
        model.dt_s,
        model.physics_hz,
    ]
    head += _profile_row(dist.force_n, 1.0) + _profile_row(dist.torque_nm, dist.torque_scale)
    head += _gust_row(gust_f) + _gust_row(gust_g)
    n_mass = len(sched.times_s)
    head += [n_mass, _M_MASS + 2 * n_mass]
    if len(head) != _M_MASS:
        raise AssertionError(f"model array header has {len(head)} entries, the layout {_M_MASS}")
    coeffs = [*k[2], *k[3], *k[4]] if rotors else []
    return np.array([*head, *sched.times_s, *sched.values_kg, *coeffs], dtype=np.float64)


def state_array(
    x: list[float], gust_f: GustProcess | None, gust_g: GustProcess | None, steps: int
) -> np.ndarray:
    """`advance`'s state array: ``x``, the gusts' x (zero when absent), room for ``steps`` steps' normals."""
    zero: Vec3 = (0.0, 0.0, 0.0)
    gusts = [*(zero if gust_f is None else gust_f.x), *(zero if gust_g is None else gust_g.x)]
    return np.array([*x, *gusts, *([0.0] * (6 * steps))], dtype=np.float64)


# ------------------------------------------------------------------------------ the tick kernel
# One function body on purpose: numba reference-counts every array passed to a compiled helper (two
# atomic operations per array and call, ~100 ns for a derivative), which cost more than the arithmetic
# of a step. Inside one body the arrays are only indexed, never passed on or sliced.


@njit(cache=True)
def advance(x, act, m, step0, n_steps, on_ground):  # pragma: no cover - compiled
    """``n_steps`` physics steps from step ``step0`` (t = step/hz) on the state array ``x`` in place;
    the new on_ground.

    Each step is `dynamics.step_vector` with `dynamics.disturbance_samples` (gusts held over the step).
    ``x`` has `state_array`'s layout: the packed state, the gusts' x (force, torque), then per step the
    standard normals that advance the gusts after it (force first), as `Plant.step_physics` draws them.
    """
    nx = int(m[_M_NX])
    hz = m[_M_HZ]
    gx = nx  # the gusts' states
    nrm = nx + 6  # the normals
    n_rot = int(m[_M_NROT])
    h = m[_M_H]
    hh = 0.5 * h
    h6 = h / 6.0
    gravity = m[_M_G]
    k1, c = m[_M_K1], m[_M_C]
    kx, ky, kz = m[_M_KX], m[_M_KY], m[_M_KZ]
    iixx, iiyy, iizz = m[_M_IIXX], m[_M_IIYY], m[_M_IIZZ]
    lo, hi = m[_M_WMIN], m[_M_WMAX]
    cf = int(m[_M_COEF])
    n_mass = int(m[_M_NMASS])
    gust_f, gust_t = m[_M_GUST_F] != 0.0, m[_M_GUST_T] != 0.0
    cols = 3 * (gust_f + gust_t)
    a = np.empty(max(n_rot, 4))
    d = np.empty(18)  # (d_F, d_Γ) at t, t + h/2, t + h; then d_F/m − g·e3 in place of d_F
    k = np.empty((4, nx))  # the RK4 stage derivatives
    xs = np.empty(nx)  # the stage state
    for j in range(n_steps):
        t = (step0 + j) / hz
        # dynamics.disturbance_samples: disturbances.make_profile at the stage times, gusts added
        for st in range(3):
            ts = t if st == 0 else (t + 0.5 * h if st == 1 else t + h)
            for w in range(2):
                base = _M_FORCE if w == 0 else _M_TORQUE
                o = 6 * st + 3 * w
                kind, p = m[base], base + 1
                if kind == _CONSTANT:
                    for i in range(3):
                        d[o + i] = m[p + i]
                elif kind == _SINUSOID:  # (amplitude·sin(ω·t + phase) + offset)·scale
                    sc = m[p + 12]
                    for i in range(3):
                        d[o + i] = (m[p + i] * math.sin(m[p + 3 + i] * ts + m[p + 6 + i]) + m[p + 9 + i]) * sc
                elif kind == _RAMP:
                    start = m[p + 3]
                    span = ts - start
                    if 0.0 > span:  # max(t - start, 0.0)
                        span = 0.0
                    lim = m[p + 4] - start
                    if lim < span:  # min(span, stop - start)
                        span = lim
                    sc = m[p + 5]
                    for i in range(3):
                        d[o + i] = m[p + i] * span * sc
                else:
                    for i in range(3):
                        d[o + i] = 0.0
                gb = _M_GUST_F if w == 0 else _M_GUST_T
                if m[gb] != 0.0:  # + GustProcess.value() = mean + x
                    for i in range(3):
                        d[o + i] = d[o + i] + (m[gb + 5 + i] + x[gx + 3 * w + i])
        # MassSchedule.mass_at
        km = 0
        for i in range(n_mass):
            if t >= m[_M_MASS + i]:
                km = i
        mass = m[_M_MASS + n_mass + km]
        if on_ground:  # dynamics.vertical_force > 0: take-off
            if n_rot > 0:
                ssum = 0.0
                for i in range(n_rot):
                    wi = x[N_BODY + i]
                    ssum = wi * wi if i == 0 else ssum + wi * wi
                u1 = 0.5 * m[_M_B2] * ssum
            else:
                u1 = act[0]
            r22 = 1.0 - 2.0 * (x[7] * x[7] + x[8] * x[8])
            if u1 * r22 + d[2] - mass * gravity > 0.0:
                on_ground = False
        inv_m = 1.0 / mass
        # dynamics.prepare, dynamics.scaled_force
        if n_rot > 0:
            kv = m[_M_KV]
            for i in range(n_rot):
                a[i] = kv * act[i]
            bm2 = m[_M_B2] * inv_m
        else:
            a[0] = act[0] * (2.0 * inv_m)
            a[1] = act[1] * iixx
            a[2] = act[2] * iiyy
            a[3] = act[3] * iizz
            bm2 = 0.0
        for o in range(0, 18, 6):
            d[o] = d[o] * inv_m
            d[o + 1] = d[o + 1] * inv_m
            d[o + 2] = d[o + 2] * inv_m - gravity
        # dynamics.rk4: stage sg reads x + c·k[sg − 1] (c = h/2, h/2, h) and the samples at o
        for sg in range(4):
            if sg == 0:
                for i in range(nx):
                    xs[i] = x[i]
            else:
                cs = h if sg == 3 else hh
                for i in range(nx):
                    xs[i] = x[i] + cs * k[sg - 1, i]
            o = 6 * ((sg + 1) // 2)
            # dynamics.derivative of xs into k[sg]
            if n_rot > 0:
                ssum = ax = ay = az = 0.0
                hax = hay = haz = False
                n1 = cf + n_rot
                n2 = n1 + n_rot
                for i in range(n_rot):
                    wi = xs[N_BODY + i]
                    sq = wi * wi  # F_i = b·ω² (eq. 9)
                    k[sg, N_BODY + i] = a[i] - wi * (k1 + c * wi)  # (eq. 8) divided by Jr
                    ssum = sq if i == 0 else ssum + sq
                    cx, cy, cz = m[cf + i], m[n1 + i], m[n2 + i]
                    if cx != 0.0:  # τ = A·F (eq. 11): the first term starts the sum, zeros skipped
                        ax = ax + cx * sq if hax else cx * sq
                        hax = True
                    if cy != 0.0:
                        ay = ay + cy * sq if hay else cy * sq
                        hay = True
                    if cz != 0.0:
                        az = az + cz * sq if haz else cz * sq
                        haz = True
                t2 = bm2 * ssum
            else:
                t2, ax, ay, az = a[0], a[1], a[2], a[3]
            qw, qx, qy, qz = xs[6], xs[7], xs[8], xs[9]
            wx, wy, wz = xs[10], xs[11], xs[12]
            xz = qx * qz
            wy_ = qw * qy
            yz = qy * qz
            wx_ = qw * qx
            xxyy = qx * qx + qy * qy
            dgx, dgy, dgz = d[o + 3], d[o + 4], d[o + 5]
            if dgx != 0.0 or dgy != 0.0 or dgz != 0.0:  # τ_body += W⁻ᵀ·d_Γ
                r20 = 2.0 * (xz - wy_)
                r21 = 2.0 * (yz + wx_)
                r22 = 1.0 - 2.0 * xxyy
                ic = 1.0 / math.sqrt(r21 * r21 + r22 * r22)
                e = (dgz - r20 * dgx) * ic
                ax = ax + dgx * iixx
                ay = ay + ((r21 * e + r22 * dgy) * ic) * iiyy
                az = az + ((r22 * e - r21 * dgy) * ic) * iizz
            ox, oy, oz = 0.5 * wx, 0.5 * wy, 0.5 * wz  # ½ω
            k[sg, 0] = xs[3]
            k[sg, 1] = xs[4]
            k[sg, 2] = xs[5]
            k[sg, 3] = t2 * (xz + wy_) + d[o]
            k[sg, 4] = t2 * (yz - wx_) + d[o + 1]
            k[sg, 5] = t2 * (0.5 - xxyy) + d[o + 2]
            k[sg, 6] = -(qx * ox + qy * oy + qz * oz)
            k[sg, 7] = qw * ox + qy * oz - qz * oy
            k[sg, 8] = qw * oy + qz * ox - qx * oz
            k[sg, 9] = qw * oz + qx * oy - qy * ox
            k[sg, 10] = ax + kx * wy * wz if kx != 0.0 else ax
            k[sg, 11] = ay + ky * wz * wx if ky != 0.0 else ay
            k[sg, 12] = az + kz * wx * wy if kz != 0.0 else az
            if on_ground:  # free = 0.0: the rigid body held
                for i in range(N_BODY):
                    k[sg, i] = k[sg, i] * 0.0
        for i in range(nx):
            x[i] = x[i] + h6 * ((k[0, i] + k[3, i]) + 2.0 * (k[1, i] + k[2, i]))
        # dynamics.step_vector: re-normalise q, clamp the rotor speeds, touch down
        nq = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
        x[6], x[7], x[8], x[9] = x[6] / nq, x[7] / nq, x[8] / nq, x[9] / nq
        for i in range(N_BODY, nx):
            v = x[i]
            if lo > v:  # min(max(v, lo), hi)
                v = lo
            if hi < v:
                v = hi
            x[i] = v
        if not on_ground and x[2] < 0.0:  # dynamics.touch_down
            nt = math.sqrt(x[6] * x[6] + x[9] * x[9])
            if nt > 0.0:
                x[6], x[9] = x[6] / nt, x[9] / nt
            else:
                x[6], x[9] = 1.0, 0.0
            x[2] = x[3] = x[4] = x[5] = x[7] = x[8] = x[10] = x[11] = x[12] = 0.0
            on_ground = True
        # GustProcess.advance: x ← a·x + drive·n, force first
        col = nrm + j * cols
        if gust_f:
            decay = m[_M_GUST_F + 1]
            for i in range(3):
                x[gx + i] = decay * x[gx + i] + m[_M_GUST_F + 2 + i] * x[col + i]
            col += 3
        if gust_t:
            decay = m[_M_GUST_T + 1]
            for i in range(3):
                x[gx + 3 + i] = decay * x[gx + 3 + i] + m[_M_GUST_T + 2 + i] * x[col + i]
    return on_ground


# ------------------------------------------------------------------------------ instants and sensors
# the sensor array (`pack_sensors`): constants, the biases (the sensors' state), a reading, `now`'s values
_S_G, _S_ALT, _S_FX, _S_FY, _S_FZ, _S_QUIET = range(6)
_S_COEFFS = 6  # (white σ, bias decay φ, bias drive) for accel, gyro, mag, baro
_S_BIAS = 18  # accel 3, gyro 3, mag 3, baro 1
_S_OUT = 28  # the IMU reading: accel, gyro, mag FRD (9), pressure, pressure altitude, temperature
_S_NOW = 40  # d_F, d_Γ, world acceleration
_S_LEN = 49


@njit(cache=True)
def now(x, act, m, step, on_ground, sa):  # pragma: no cover - compiled
    """`Plant._disturbance_now` and `Plant._accel` at step ``step`` into the sensor array ``sa``
    (`pack_sensors`) at `_S_NOW`: d_F (3), d_Γ (3), the world acceleration (3; zero on the ground).

    The disturbance is `advance`'s stage sample written out again (one body each: see above); the tests
    hold both to the reference."""
    out = sa  # one array type for every caller: compiled once
    t = step / m[_M_HZ]
    gx = int(m[_M_NX])
    for w in range(2):
        base = _M_FORCE if w == 0 else _M_TORQUE
        o = _S_NOW + 3 * w
        kind, p = m[base], base + 1
        if kind == _CONSTANT:
            for i in range(3):
                out[o + i] = m[p + i]
        elif kind == _SINUSOID:
            sc = m[p + 12]
            for i in range(3):
                out[o + i] = (m[p + i] * math.sin(m[p + 3 + i] * t + m[p + 6 + i]) + m[p + 9 + i]) * sc
        elif kind == _RAMP:
            start = m[p + 3]
            span = t - start
            if 0.0 > span:
                span = 0.0
            lim = m[p + 4] - start
            if lim < span:
                span = lim
            sc = m[p + 5]
            for i in range(3):
                out[o + i] = m[p + i] * span * sc
        else:
            for i in range(3):
                out[o + i] = 0.0
        gb = _M_GUST_F if w == 0 else _M_GUST_T
        if m[gb] != 0.0:
            for i in range(3):
                out[o + i] = out[o + i] + (m[gb + 5 + i] + x[gx + 3 * w + i])
    n_mass = int(m[_M_NMASS])
    km = 0
    for i in range(n_mass):
        if t >= m[_M_MASS + i]:
            km = i
    mass = m[_M_MASS + n_mass + km]
    o = _S_NOW
    if on_ground:
        out[o + 6] = out[o + 7] = out[o + 8] = 0.0
        return
    inv_m = 1.0 / mass
    n_rot = int(m[_M_NROT])
    if n_rot > 0:  # reference.compile_accel: v̇ of dynamics.derivative
        ss = 0.0
        for i in range(n_rot):
            wi = x[N_BODY + i]
            ss = wi * wi if i == 0 else ss + wi * wi
        t2 = (m[_M_B2] * inv_m) * ss
    else:
        t2 = act[0] * (2.0 * inv_m)
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    xz = qx * qz
    wy_ = qw * qy
    yz = qy * qz
    wx_ = qw * qx
    xxyy = qx * qx + qy * qy
    out[o + 6] = t2 * (xz + wy_) + out[o] * inv_m
    out[o + 7] = t2 * (yz - wx_) + out[o + 1] * inv_m
    out[o + 8] = t2 * (0.5 - xxyy) + (out[o + 2] * inv_m - m[_M_G])


def pack_sensors(model: SensorModel) -> np.ndarray:
    """The sensors' constants, their biases and room for a reading, as one float64 array."""
    f = model.field_enu_gauss
    head = [model.gravity_mps2, model.home.alt_m, f[0], f[1], f[2], 1.0 if model._quiet_imu else 0.0]
    out = np.zeros(_S_LEN)
    out[:_S_BIAS] = [*head, *(v for c in model._coeffs for v in c)]
    out[_S_BIAS:_S_OUT] = model._bias
    return out


@njit(cache=True)
def _imu(z, qw, qx, qy, qz, gx, gy, gz, fx, fy, fz, sa, block, row):  # pragma: no cover - compiled
    """`SensorModel.imu`: the reading into ``sa[_S_OUT:_S_OUT + 12]``, the biases advanced with
    ``block[row]`` (with a noise profile)."""
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    fz = fz + sa[_S_G]
    ax = r00 * fx + r10 * fy + r20 * fz
    ay = r01 * fx + r11 * fy + r21 * fz
    az = r02 * fx + r12 * fy + r22 * fz
    mx_, my_, mz_ = sa[_S_FX], sa[_S_FY], sa[_S_FZ]
    mx = r00 * mx_ + r10 * my_ + r20 * mz_
    my = r01 * mx_ + r11 * my_ + r21 * mz_
    mz = r02 * mx_ + r12 * my_ + r22 * mz_
    alt = sa[_S_ALT] + z
    p = ISA_P0_HPA * (1.0 - ISA_LAPSE_K_PER_M * alt / ISA_T0_K) ** ISA_EXPONENT  # isa_pressure_hpa
    if sa[_S_QUIET] == 0.0:
        c, b = _S_COEFFS, _S_BIAS
        wa, pa, da = sa[c], sa[c + 1], sa[c + 2]
        wg, pg, dg = sa[c + 3], sa[c + 4], sa[c + 5]
        wm, pm, dm = sa[c + 6], sa[c + 7], sa[c + 8]
        wb, pb, db = sa[c + 9], sa[c + 10], sa[c + 11]
        ax += sa[b] + wa * block[row, 0]
        ay += sa[b + 1] + wa * block[row, 1]
        az += sa[b + 2] + wa * block[row, 2]
        gx += sa[b + 3] + wg * block[row, 3]
        gy += sa[b + 4] + wg * block[row, 4]
        gz += sa[b + 5] + wg * block[row, 5]
        mx += sa[b + 6] + wm * block[row, 6]
        my += sa[b + 7] + wm * block[row, 7]
        mz += sa[b + 8] + wm * block[row, 8]
        p += sa[b + 9] + wb * block[row, 9]
        for i in range(3):
            sa[b + i] = pa * sa[b + i] + da * block[row, 10 + i]
            sa[b + 3 + i] = pg * sa[b + 3 + i] + dg * block[row, 13 + i]
            sa[b + 6 + i] = pm * sa[b + 6 + i] + dm * block[row, 16 + i]
        sa[b + 9] = pb * sa[b + 9] + db * block[row, 19]
    o = _S_OUT
    sa[o], sa[o + 1], sa[o + 2] = ax, -ay, -az
    sa[o + 3], sa[o + 4], sa[o + 5] = gx, -gy, -gz
    sa[o + 6], sa[o + 7], sa[o + 8] = mx, -my, -mz
    sa[o + 9] = p
    sa[o + 10] = ISA_T0_K / ISA_LAPSE_K_PER_M * (1.0 - (p / ISA_P0_HPA) ** (1.0 / ISA_EXPONENT))
    sa[o + 11] = ISA_T0_K - ISA_LAPSE_K_PER_M * alt - KELVIN


@njit(cache=True)
def imu(z, q, omega, accel, sa, block, row):  # pragma: no cover - compiled
    """`SensorModel.imu` on tuples (`CompiledSensorModel.imu`)."""
    _imu(
        z, q[0], q[1], q[2], q[3], omega[0], omega[1], omega[2], accel[0], accel[1], accel[2], sa, block, row
    )


@njit(cache=True)
def sense(x, act, m, step, on_ground, sa, block, row):  # pragma: no cover - compiled
    """`Plant.sensors`: `now`, then the IMU reading from its acceleration."""
    now(x, act, m, step, on_ground, sa)
    o = _S_NOW + 6
    _imu(x[2], x[6], x[7], x[8], x[9], x[10], x[11], x[12], sa[o], sa[o + 1], sa[o + 2], sa, block, row)


class CompiledSensorModel(SensorModel):
    """`SensorModel` with its biases in `array` (`pack_sensors`) and `imu` compiled: the same draws, the
    same bits. `Plant` drives it through `sense`."""

    def __init__(
        self,
        noise: NoiseProfile,
        *,
        imu_rate_hz: float,
        gps_rate_hz: float,
        gravity_mps2: float = 9.81,
        home: GeoPoint = ZURICH,
        field_ned_gauss: Vec3 | None = None,  # None: the field at the home
    ) -> None:
        super().__init__(
            noise, imu_rate_hz=imu_rate_hz, gps_rate_hz=gps_rate_hz, gravity_mps2=gravity_mps2, home=home,
            field_ned_gauss=field_ned_gauss,
        )  # fmt: skip
        self.array = pack_sensors(self)
        self.block = np.zeros((1, 20))  # this block of normals (BLOCK ticks × 20)
        self._reading = self.array[_S_OUT:_S_NOW]
        self.now_view = self.array[_S_NOW:_S_LEN]  # `now`'s values (d_F, d_Γ, acceleration)

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.array[_S_BIAS:_S_OUT] = self._bias

    @property
    def biases(self) -> dict[str, tuple[float, ...]]:
        b = self.array[_S_BIAS:_S_OUT].tolist()
        return {"accel": tuple(b[0:3]), "gyro": tuple(b[3:6]), "mag": tuple(b[6:9]), "baro": (b[9],)}

    def row(self, rng: np.random.Generator) -> int:
        """The row of `block` with this tick's normals, drawing a new block as `SensorModel._normals` does
        (BLOCK ticks at once); 0, and nothing drawn, with a quiet profile."""
        if self._quiet_imu:
            return 0
        if rng is not self._block_rng or self._block_pos >= BLOCK:
            self.block = rng.standard_normal((BLOCK, 20))
            self._block_rng, self._block_pos = rng, 0
        pos = self._block_pos
        self._block_pos = pos + 1
        return pos

    def reading(self, t_us: int) -> ImuSample:
        """The `ImuSample` the last kernel call wrote."""
        v = self._reading.tolist()
        return ImuSample(
            t_us, (v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7], v[8]), v[9], 0.0, v[10], v[11]
        )

    def imu(
        self,
        t_us: int,
        pos_enu_m: Vec3,
        q_wxyz: tuple[float, float, float, float],
        omega_body_rad_s: Vec3,
        accel_enu_mps2: Vec3,
        rng: np.random.Generator,
    ) -> ImuSample:
        row = self.row(rng)
        f = float
        q, w, a = q_wxyz, omega_body_rad_s, accel_enu_mps2
        imu(f(pos_enu_m[2]), (f(q[0]), f(q[1]), f(q[2]), f(q[3])), (f(w[0]), f(w[1]), f(w[2])),
            (f(a[0]), f(a[1]), f(a[2])), self.array, self.block, row)  # fmt: skip
        return self.reading(t_us)
