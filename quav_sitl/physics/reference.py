"""The pure-Python reference backend: `dynamics.rk4` unrolled for one model into straight-line Python.

`compile_rk4(model)` writes out `dynamics.derivative` four times with the model's constants as
literals, every rotor unrolled and every intermediate a local variable, then compiles it. It performs
exactly the floating-point operations of the reference (`dynamics.rk4` with `dynamics.derivative`) in
the same order, so the two agree bit for bit (tests/test_physics.py holds it to that); it is about four
times faster. It is `Plant`'s ``backend="reference"`` (also when numba is missing: `backend.py`); the
numba kernels of `compiled.py` are the default and about eight times faster again.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from quav_sitl.contracts.params import ConstantDisturbance, Disturbance, RampDisturbance, SinusoidDisturbance
from quav_sitl.physics.dynamics import constants
from quav_sitl.physics.model import N_BODY, PlantModel

Rk4Step = Callable[..., list[float]]


def _deriv_lines(k: tuple[Any, ...], xs: list[str], out: str, fm: str, gi: str, grounded: bool) -> list[str]:
    """Lines computing `dynamics.derivative` of state locals ``xs`` into locals ``{out}0..``."""
    k1, c, cx, cy, cz, kx, ky, kz, inv_ixx, inv_iyy, inv_izz, rotors = k[:12]
    r = repr
    lines = []
    qw, qx, qy, qz, wx, wy, wz = xs[6:13]
    if rotors:
        terms: dict[str, str | None] = {"_ss": None, "_ax": None, "_ay": None, "_az": None}
        for i in range(len(cx)):
            w = xs[N_BODY + i]
            lines.append(f"_s{i} = {w} * {w}")
            lines.append(f"{out}{N_BODY + i} = _a{i} - {w} * ({r(k1)} + {r(c)} * {w})")
            terms["_ss"] = f"_s{i}" if terms["_ss"] is None else f"({terms['_ss']} + _s{i})"
            for name, coeffs in (("_ax", cx), ("_ay", cy), ("_az", cz)):
                if coeffs[i] != 0.0:
                    term = f"{r(coeffs[i])} * _s{i}"
                    terms[name] = term if terms[name] is None else f"({terms[name]} + {term})"
        for name, expr in terms.items():
            lines.append(f"{name} = {'0.0' if expr is None else expr}")
        lines.append("_t2 = _bm2 * _ss")
    else:
        lines.append("_t2, _ax, _ay, _az = _a0, _a1, _a2, _a3")
    lines += [
        f"_xz = {qx} * {qz}",
        f"_wy = {qw} * {qy}",
        f"_yz = {qy} * {qz}",
        f"_wx = {qw} * {qx}",
        f"_xxyy = {qx} * {qx} + {qy} * {qy}",
        f"_dgx, _dgy, _dgz = {gi}",
        "if _dgx != 0.0 or _dgy != 0.0 or _dgz != 0.0:",
        "    _r20 = 2.0 * (_xz - _wy)",
        "    _r21 = 2.0 * (_yz + _wx)",
        "    _r22 = 1.0 - 2.0 * _xxyy",
        "    _ic = 1.0 / sqrt(_r21 * _r21 + _r22 * _r22)",
        "    _e = (_dgz - _r20 * _dgx) * _ic",
        f"    _ax = _ax + _dgx * {r(inv_ixx)}",
        f"    _ay = _ay + ((_r21 * _e + _r22 * _dgy) * _ic) * {r(inv_iyy)}",
        f"    _az = _az + ((_r22 * _e - _r21 * _dgy) * _ic) * {r(inv_izz)}",
        f"_hx, _hy, _hz = 0.5 * {wx}, 0.5 * {wy}, 0.5 * {wz}",
    ]
    body = [
        xs[3],
        xs[4],
        xs[5],
        f"_t2 * (_xz + _wy) + {fm}x",
        f"_t2 * (_yz - _wx) + {fm}y",
        f"_t2 * (0.5 - _xxyy) + {fm}z",
        f"-({qx} * _hx + {qy} * _hy + {qz} * _hz)",
        f"{qw} * _hx + {qy} * _hz - {qz} * _hy",
        f"{qw} * _hy + {qz} * _hx - {qx} * _hz",
        f"{qw} * _hz + {qx} * _hy - {qy} * _hx",
        f"_ax + {r(kx)} * {wy} * {wz}" if kx != 0.0 else "_ax",
        f"_ay + {r(ky)} * {wz} * {wx}" if ky != 0.0 else "_ay",
        f"_az + {r(kz)} * {wx} * {wy}" if kz != 0.0 else "_az",
    ]
    for j, expr in enumerate(body):
        if grounded:
            lines.append(f"{out}{j} = ({expr}) * 0.0")
        elif j >= 3:  # ṗ = v is not copied: `_source` reads the stage's velocity directly
            lines.append(f"{out}{j} = {expr}")
    return lines


def _source(model: PlantModel, grounded: bool, post: bool, inline: bool = False) -> str:
    k = constants(model)
    rotors = model.actuation == "rotors"
    n = N_BODY + (model.n_rotors if rotors else 0)
    xs = [f"x{i}" for i in range(n)]
    n_act = model.n_rotors if rotors else 4
    acts = [f"_u{i}" for i in range(n_act)]
    lines = [
        f"def rk4(x, act, h, inv_m, {'t0' if inline else 'd'}):",
        f"    {', '.join(xs)}, = x",
        f"    {', '.join(acts)}, = act",
    ]
    if inline:  # the deterministic disturbances at the stage times, as compile_disturbance computes them
        lines += ["    t1 = t0 + 0.5 * h", "    t2 = t0 + h"]
        rows = _disturbance_rows(model, ("t0", "t1", "t2"), lines, "    ")
        for j in range(3):
            for name, row in ((f"_F{j}", rows[2 * j]), (f"_g{j}", rows[2 * j + 1])):
                for axis, expr in zip("xyz", row, strict=True):
                    lines.append(f"    {name}{axis} = {expr}")
    else:
        lines.append("    _f0, _g0, _f1, _g1, _f2, _g2 = d")
    if rotors:
        lines += [f"    _a{i} = {k[12]!r} * _u{i}" for i in range(n_act)]
        lines.append(f"    _bm2 = {k[13]!r} * inv_m")
    else:
        lines.append("    _a0 = _u0 * (2.0 * inv_m)")
        lines += [f"    _a{i} = _u{i} * {k[7 + i]!r}" for i in range(1, 4)]
    for j in range(3):
        fx, fy, fz = (f"_F{j}x", f"_F{j}y", f"_F{j}z") if inline else (f"_f{j}[0]", f"_f{j}[1]", f"_f{j}[2]")
        lines.append(f"    _m{j}x, _m{j}y, _m{j}z = {fx} * inv_m, {fy} * inv_m, {fz} * inv_m - {k[14]!r}")
    lines.append("    hh = 0.5 * h")
    g = ["_g0x, _g0y, _g0z", "_g1x, _g1y, _g1z", "_g2x, _g2y, _g2z"] if inline else ["_g0", "_g1", "_g2"]
    stages = [
        ("x", "a", "_m0", g[0]),
        ("y", "b", "_m1", g[1]),
        ("z", "c", "_m1", g[1]),
        ("w", "e", "_m2", g[2]),
    ]
    prev = None
    for s, (var, out, fm, gi) in enumerate(stages):
        if s > 0:
            hstep = "h" if s == 3 else "hh"
            # stage states; positions are not needed (the derivative does not read them)
            for i in range(3, n):
                lines.append(f"    {var}{i} = x{i} + {hstep} * {prev}{i}")
        names = [f"{var}{i}" for i in range(n)]
        lines += ["    " + ln for ln in _deriv_lines(k, names, out, fm, gi, grounded)]
        prev = out
    lines.append("    h6 = h / 6.0")
    for i in range(n):
        if i < 3 and not grounded:
            a, b, c, e = f"x{i + 3}", f"y{i + 3}", f"z{i + 3}", f"w{i + 3}"
        else:
            a, b, c, e = f"a{i}", f"b{i}", f"c{i}", f"e{i}"
        lines.append(f"    o{i} = x{i} + h6 * (({a} + {e}) + 2.0 * ({b} + {c}))")
    if post:
        # as dynamics.step_vector: re-normalise q, clamp the rotor speeds
        lines.append("    _n = sqrt(o6 * o6 + o7 * o7 + o8 * o8 + o9 * o9)")
        lines.append("    o6, o7, o8, o9 = o6 / _n, o7 / _n, o8 / _n, o9 / _n")
        lo, hi = repr(model.speed_min_rad_s), repr(model.speed_max_rad_s)
        for i in range(N_BODY, n):
            lines.append(f"    o{i} = {lo} if o{i} < {lo} else ({hi} if o{i} > {hi} else o{i})")
    lines.append(f"    return [{', '.join(f'o{i}' for i in range(n))}]")
    return "\n".join(lines) + "\n"


def compile_rk4(model: PlantModel, *, post: bool = False, inline: bool = False) -> tuple[Rk4Step, Rk4Step]:
    """(airborne, grounded) generated RK4 steps ``rk4(x, act, h, inv_m, d) -> list`` for ``model``.

    ``d`` is the 6-tuple of `dynamics.disturbance_samples`. Equal bit for bit to `dynamics.rk4`; with
    ``post`` also to the re-normalisation and rotor-speed clamp of `dynamics.step_vector` that follow it.
    With ``inline`` the last argument is the step's start time ``t0`` instead of ``d``: the scenario's
    deterministic disturbances are computed inside (no gusts), as `compile_disturbance` computes them.
    """
    out: list[Any] = []
    for grounded in (False, True):
        namespace: dict[str, Any] = {"sqrt": math.sqrt, "sin": math.sin}
        source = _source(model, grounded, post, inline)
        exec(compile(source, f"<quav_sitl.physics.reference:{model.vehicle.name}>", "exec"), namespace)
        out.append(namespace["rk4"])
    return out[0], out[1]


def _profile_exprs(dist: Disturbance, scale: float, t: str) -> list[str]:
    """Expressions equal to `disturbances.make_profile(dist, scale=scale)(t)`, operation for operation."""
    r = repr
    if isinstance(dist, SinusoidDisturbance):
        out = []
        # `+ 0.0` and `* 1.0` are exact identities on these values: left out
        for a, w, p, o in zip(dist.amplitude, dist.omega_rad_s, dist.phase_rad, dist.offset, strict=True):
            arg = f"{r(w)} * {t}" + (f" + {r(p)}" if p != 0.0 else "")
            e = f"{r(a)} * sin({arg})" + (f" + {r(o)}" if o != 0.0 else "")
            out.append(f"({e}) * {r(scale)}" if scale != 1.0 else e)
        return out
    if isinstance(dist, ConstantDisturbance):
        return [r(v * scale) for v in dist.value]
    if isinstance(dist, RampDisturbance):
        span = f"min(max({t} - {r(dist.start_s)}, 0.0), {r(dist.stop_s - dist.start_s)})"
        return [f"{r(v)} * {span} * {r(scale)}" for v in dist.rate_per_s]
    return ["0.0", "0.0", "0.0"]


def _disturbance_rows(
    model: PlantModel, times: tuple[str, ...], lines: list[str], indent: str
) -> list[list[str]]:
    """[force exprs, torque exprs] per time name; identical sin(...) terms become locals appended to
    ``lines`` (eqs. 62–63 share their arguments)."""
    dist = model.scenario.disturbance
    sines: dict[str, str] = {}

    def cse(expr: str) -> str:
        if " * sin(" not in expr:
            return expr
        head, rest = expr.split(" * sin(", 1)
        arg, tail = rest.split(")", 1)
        key = f"sin({arg})"
        if key not in sines:
            sines[key] = f"_sn{len(sines)}"
            lines.append(f"{indent}{sines[key]} = {key}")
        return f"{head} * {sines[key]}{tail}"

    rows = []
    for t in times:
        for d, scale in ((dist.force_n, 1.0), (dist.torque_nm, dist.torque_scale)):
            rows.append([cse(e) for e in _profile_exprs(d, scale, t)])
    return rows


def compile_disturbance(
    model: PlantModel, *, stages: bool = True
) -> Callable[[float, float], tuple[tuple[float, float, float], ...]]:
    """``samples(t, h)``: the deterministic (d_F, d_Γ) at t, t + h/2, t + h, as
    `dynamics.disturbance_samples` without gusts, bit for bit, in one call; with ``stages=False`` only
    (d_F(t), d_Γ(t))."""
    times = ("t0", "t1", "t2") if stages else ("t0",)
    lines = ["def samples(t0, h):", "    t1 = t0 + 0.5 * h", "    t2 = t0 + h"]
    rows = _disturbance_rows(model, times, lines, "    ")
    lines.append(f"    return ({', '.join('(' + ', '.join(r) + ')' for r in rows)})")
    namespace: dict[str, Any] = {"sin": math.sin}
    exec(compile("\n".join(lines) + "\n", "<quav_sitl.physics.reference:disturbance>", "exec"), namespace)
    return namespace["samples"]


def compile_accel(model: PlantModel) -> Callable[..., tuple[float, float, float]]:
    """``accel(x, act, inv_m, d_f)``: v̇ of `dynamics.derivative` (airborne), bit for bit.

    Only the terms v̇ needs (thrust and attitude; d_Γ does not enter v̇).
    """
    k = constants(model)
    rotors = model.actuation == "rotors"
    n = N_BODY + (model.n_rotors if rotors else 0)
    r = repr
    lines = [
        "def accel(x, act, inv_m, d_f):",
        "    qw, qx, qy, qz = x[6], x[7], x[8], x[9]",
    ]
    if rotors:
        kv, bm2 = k[12], k[13]
        ss = None
        for i in range(N_BODY, n):
            lines.append(f"    _s{i} = x[{i}] * x[{i}]")
            ss = f"_s{i}" if ss is None else f"({ss} + _s{i})"
        lines.append(f"    _t2 = ({r(bm2)} * inv_m) * {ss}")
        del kv
    else:
        lines.append("    _t2 = act[0] * (2.0 * inv_m)")
    lines += [
        "    _xz = qx * qz",
        "    _wy = qw * qy",
        "    _yz = qy * qz",
        "    _wx = qw * qx",
        "    _xxyy = qx * qx + qy * qy",
        "    return (",
        "        _t2 * (_xz + _wy) + d_f[0] * inv_m,",
        "        _t2 * (_yz - _wx) + d_f[1] * inv_m,",
        f"        _t2 * (0.5 - _xxyy) + (d_f[2] * inv_m - {r(k[14])}),",
        "    )",
    ]
    namespace: dict[str, Any] = {}
    exec(compile("\n".join(lines) + "\n", "<quav_sitl.physics.reference:accel>", "exec"), namespace)
    return namespace["accel"]
