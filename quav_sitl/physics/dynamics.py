"""The plant's equations of motion and its fixed-step RK4 integrator (pure functions).

State (packed, see `PlantState.to_vector`): p (ENU, m), v (ENU, m/s), q (w, x, y, z; body FLU → world
ENU), ω (body FLU, rad/s), then the rotor speeds (rad/s) with rotor actuation.

    ṗ = v
    m·v̇ = R(q)·(0, 0, U1) − m·g·e3 + d_F                 (eq. 1, quaternion form)
    q̇ = ½·q ⊗ (0, ω)
    I·ω̇ = τ_act + W⁻ᵀ·d_Γ − ω × I·ω                      (eq. 2 in body coordinates:
                                                          docs/design.md §3 items 2, 13)
    Jr·ω̇_i = −(kr²/ρ)·ω_i − c·ω_i² + (kr/ρ)·u_i          (eq. 8), F_i = b·ω_i² (eq. 9)
    [U1, τ_act] = A·F                                      (eqs. 10–11 from the rotor geometry table)

This module is the reference. `derivative` and `rk4` only use +, −, ×, ÷ and the ``sqrt`` passed in, in
a fixed order, and work on floats or numpy rows alike. The fast paths perform exactly the same IEEE
operations in the same order: `compiled.py` (numba kernels, `Plant`'s default when numba imports; tested
bit for bit), `reference.py` (generated straight-line Python, `Plant`'s pure-Python path; tested bit for bit)
and `batched.derivative_np` (numpy blocks, used by `BatchedPlant`; tested to 1e-12, in practice bit for
bit). Change the physics here first, then mirror it there.

W⁻ᵀ·d_Γ is computed from R(q) without trigonometry (Sφ = R21/Cθ, Cφ = R22/Cθ, Sθ = −R20,
Cθ = √(R21² + R22²)); it is singular at θ = ±π/2, as eq. 2's coordinates are.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from quav_sitl.physics.disturbances import zero_profile
from quav_sitl.physics.model import N_BODY, Command, PlantModel, PlantState, RotorCommand, WrenchCommand

Consts = tuple[Any, ...]
_ZERO3 = (0.0, 0.0, 0.0)
_ZERO6 = (_ZERO3,) * 6


def constants(model: PlantModel) -> Consts:
    """The model's constants as a flat tuple, unpacked once per derivative call (fast in scalar Python)."""
    ixx, iyy, izz = model.inertia_kg_m2
    b, inv_jr = model.thrust_coeff, model.inv_rotor_inertia
    return (
        model.back_emf_damping * inv_jr,  # K1 = (kr²/ρ)/Jr
        model.drag_coeff * inv_jr,  # C = c/Jr
        tuple(a * b / ixx for a in model.rotor_x_coeffs),  # angular acceleration per ω² of rotor i
        tuple(a * b / iyy for a in model.rotor_y_coeffs),
        tuple(a * b / izz for a in model.rotor_z_coeffs),
        (iyy - izz) / ixx,
        (izz - ixx) / iyy,
        (ixx - iyy) / izz,
        1.0 / ixx,
        1.0 / iyy,
        1.0 / izz,
        model.actuation == "rotors",
        model.voltage_gain * inv_jr,  # kv = (kr/ρ)/Jr
        2.0 * b,
        model.gravity_mps2,
    )


def prepare(k: Consts, act: Sequence[Any], inv_m: float) -> tuple[tuple[Any, ...], Any]:
    """Per-step actuation terms ``(a, bm2)``: rotors a_i = kv·u_i and bm2 = 2b/m; wrench
    a = (2·U1/m, τx/Ixx, τy/Iyy, τz/Izz) and bm2 unused (0)."""
    if k[11]:
        kv = k[12]
        return tuple(kv * u for u in act), k[13] * inv_m
    return (act[0] * (2.0 * inv_m), act[1] * k[8], act[2] * k[9], act[3] * k[10]), 0.0


def scaled_force(k: Consts, d_f: tuple[float, float, float], inv_m: float) -> tuple[float, float, float]:
    """d_F/m − g·e3 (per RK4 stage)."""
    return (d_f[0] * inv_m, d_f[1] * inv_m, d_f[2] * inv_m - k[14])


def derivative(
    x: Sequence[Any],
    a: Sequence[Any],
    bm2: Any,
    dfm: tuple[float, float, float],
    d_g: tuple[float, float, float],
    k: Consts,
    free: Any,
    sqrt: Callable[[Any], Any],
) -> list[Any]:
    """ẋ at state ``x``; ``a``, ``bm2`` from `prepare`, ``dfm`` from `scaled_force`, ``d_g`` = d_Γ (N·m).

    ``free`` is None (airborne) or a factor (0.0, or a 0/1 mask) on the rigid-body rates: 0 holds a
    vehicle resting on the ground.
    """
    k1, c, cx, cy, cz, kx, ky, kz, inv_ixx, inv_iyy, inv_izz, rotors = k[:12]
    qw, qx, qy, qz, wx, wy, wz = x[6], x[7], x[8], x[9], x[10], x[11], x[12]
    rotor_dot = []
    if rotors:
        ssum = ax = ay = az = None
        for i in range(len(cx)):
            w = x[N_BODY + i]
            s = w * w  # F_i = b·ω² (eq. 9)
            rotor_dot.append(a[i] - w * (k1 + c * w))  # (eq. 8) divided by Jr
            ssum = s if ssum is None else ssum + s  # U1 = b·Σω² (eq. 10)
            # τ = A·F (eq. 11, general geometry); zero coefficients skipped
            if cx[i] != 0.0:
                ax = cx[i] * s if ax is None else ax + cx[i] * s
            if cy[i] != 0.0:
                ay = cy[i] * s if ay is None else ay + cy[i] * s
            if cz[i] != 0.0:
                az = cz[i] * s if az is None else az + cz[i] * s
        ax = 0.0 if ax is None else ax
        ay = 0.0 if ay is None else ay
        az = 0.0 if az is None else az
        t2 = bm2 * ssum  # 2·U1/m
    else:
        t2, ax, ay, az = a[0], a[1], a[2], a[3]
    xz = qx * qz
    wy_ = qw * qy
    yz = qy * qz
    wx_ = qw * qx
    xxyy = qx * qx + qy * qy
    dgx, dgy, dgz = d_g
    if dgx != 0.0 or dgy != 0.0 or dgz != 0.0:
        # τ_body += W⁻ᵀ·d_Γ (docs/design.md §3 item 13)
        r20 = 2.0 * (xz - wy_)
        r21 = 2.0 * (yz + wx_)
        r22 = 1.0 - 2.0 * xxyy
        ic = 1.0 / sqrt(r21 * r21 + r22 * r22)  # 1/Cθ
        e = (dgz - r20 * dgx) * ic  # (Sθ·d_φ + d_ψ)/Cθ; then τy = Sφ·e + Cφ·d_θ, τz = Cφ·e − Sφ·d_θ
        ax = ax + dgx * inv_ixx
        ay = ay + ((r21 * e + r22 * dgy) * ic) * inv_iyy
        az = az + ((r22 * e - r21 * dgy) * ic) * inv_izz
    # (eq. 1): v̇ = U1·R·e3/m + d_F/m − g·e3, R·e3 = 2·(xz + wy, yz − wx, ½ − x² − y²)
    vdx = t2 * (xz + wy_) + dfm[0]
    vdy = t2 * (yz - wx_) + dfm[1]
    vdz = t2 * (0.5 - xxyy) + dfm[2]
    # q̇ = ½ q ⊗ (0, ω)
    hx, hy, hz = 0.5 * wx, 0.5 * wy, 0.5 * wz
    qdw = -(qx * hx + qy * hy + qz * hz)
    qdx = qw * hx + qy * hz - qz * hy
    qdy = qw * hy + qz * hx - qx * hz
    qdz = qw * hz + qx * hy - qy * hx
    # Euler's equation, diagonal inertia (eq. 2 in body coordinates)
    wdx = ax + kx * wy * wz if kx != 0.0 else ax
    wdy = ay + ky * wz * wx if ky != 0.0 else ay
    wdz = az + kz * wx * wy if kz != 0.0 else az
    if free is None:
        return [x[3], x[4], x[5], vdx, vdy, vdz, qdw, qdx, qdy, qdz, wdx, wdy, wdz, *rotor_dot]
    return [
        x[3] * free, x[4] * free, x[5] * free, vdx * free, vdy * free, vdz * free,
        qdw * free, qdx * free, qdy * free, qdz * free, wdx * free, wdy * free, wdz * free, *rotor_dot,
    ]  # fmt: skip


def _axpy_list(x: Sequence[float], h: float, d: Sequence[float]) -> list[float]:
    return [p + h * e for p, e in zip(x, d, strict=True)]


def _rk4_sum_list(
    x: Sequence[float],
    h6: float,
    k1: Sequence[float],
    k2: Sequence[float],
    k3: Sequence[float],
    k4: Sequence[float],
) -> list[float]:
    return [p + h6 * ((a + d) + 2.0 * (b + c)) for p, a, b, c, d in zip(x, k1, k2, k3, k4, strict=True)]


def rk4(
    x: Any,
    act: Sequence[Any],
    k: Consts,
    h: float,
    inv_m: float,
    disturbance: tuple[tuple[float, float, float], ...],
    free: Any,
    sqrt: Callable[[Any], Any],
    *,
    axpy: Callable[..., Any] = _axpy_list,
    rk4_sum: Callable[..., Any] = _rk4_sum_list,
) -> Any:
    """One classical RK4 step of `derivative`, actuation held (zero-order hold) over the step.

    ``disturbance`` is (d_F(t), d_Γ(t), d_F(t + h/2), d_Γ(t + h/2), d_F(t + h), d_Γ(t + h)).
    ``axpy``/``rk4_sum`` combine stages: lists of floats by default, numpy arrays in the batched plant.
    """
    f0, g0, f1, g1, f2, g2 = disturbance
    a, bm2 = prepare(k, act, inv_m)
    m0, m1, m2 = scaled_force(k, f0, inv_m), scaled_force(k, f1, inv_m), scaled_force(k, f2, inv_m)
    hh = 0.5 * h
    d1 = derivative(x, a, bm2, m0, g0, k, free, sqrt)
    d2 = derivative(axpy(x, hh, d1), a, bm2, m1, g1, k, free, sqrt)
    d3 = derivative(axpy(x, hh, d2), a, bm2, m1, g1, k, free, sqrt)
    d4 = derivative(axpy(x, h, d3), a, bm2, m2, g2, k, free, sqrt)
    return rk4_sum(x, h / 6.0, d1, d2, d3, d4)


def vertical_force(x: Sequence[Any], act: Sequence[Any], k: Consts, d_fz: float, mass_kg: float) -> Any:
    """U1·R22 + d_Fz − m·g at state ``x``: positive when the thrust lifts a vehicle off the ground."""
    if k[11]:
        ssum = 0.0
        for i in range(len(k[2])):
            w = x[N_BODY + i]
            ssum = w * w if i == 0 else ssum + w * w
        u1 = 0.5 * k[13] * ssum
    else:
        u1 = act[0]
    r22 = 1.0 - 2.0 * (x[7] * x[7] + x[8] * x[8])
    return u1 * r22 + d_fz - mass_kg * k[14]


def actuation_of(model: PlantModel, command: Command) -> tuple[float, ...]:
    """The ``act`` tuple of a command, checked against the model's actuation.

    Rotor voltages are clamped to [0, voltage_max] (the ESC's range).
    """
    if model.actuation == "rotors":
        if not isinstance(command, RotorCommand):
            raise TypeError(f"rotor actuation needs a RotorCommand, got {type(command).__name__}")
        if len(command.voltage_v) != model.n_rotors:
            raise ValueError(f"need {model.n_rotors} rotor voltages, got {len(command.voltage_v)}")
        vmax = model.voltage_max_v
        return tuple([min(max(float(u), 0.0), vmax) for u in command.voltage_v])
    if not isinstance(command, WrenchCommand):
        raise TypeError(f"wrench actuation needs a WrenchCommand, got {type(command).__name__}")
    t = command.torque_body_nm
    return (float(command.thrust_n), float(t[0]), float(t[1]), float(t[2]))


def disturbance_samples(
    model: PlantModel,
    t_s: float,
    h: float,
    gust_f: tuple[float, float, float] | None = None,
    gust_g: tuple[float, float, float] | None = None,
) -> tuple[tuple[float, float, float], ...]:
    """(d_F, d_Γ) at t, t + h/2, t + h, with gust values (held over the step) added."""
    fp, gp = model.force_profile, model.torque_profile
    if fp is zero_profile and gp is zero_profile and gust_f is None and gust_g is None:
        return _ZERO6
    out = []
    for t in (t_s, t_s + 0.5 * h, t_s + h):
        f = fp(t)
        g = gp(t)
        if gust_f is not None:
            f = (f[0] + gust_f[0], f[1] + gust_f[1], f[2] + gust_f[2])
        if gust_g is not None:
            g = (g[0] + gust_g[0], g[1] + gust_g[1], g[2] + gust_g[2])
        out.extend((f, g))
    return tuple(out)


def step_vector(
    model: PlantModel,
    k: Consts,
    x: Sequence[float],
    on_ground: bool,
    act: Sequence[float],
    t_s: float,
    h: float,
    disturbance: tuple[tuple[float, float, float], ...],
    *,
    fast: tuple[Callable[..., list[float]], Callable[..., list[float]]] | None = None,
) -> tuple[list[float], bool]:
    """One physics step on the packed vector (the scalar hot path of `step` and `Plant`).

    ``fast`` is `reference.compile_rk4(model, post=True)`'s (airborne, grounded) pair (RK4, re-normalisation
    and clamp in one); None uses the reference `rk4` and the same post-processing in Python.
    """
    mass = model.mass_at(t_s)
    if on_ground and vertical_force(x, act, k, disturbance[0][2], mass) > 0.0:
        on_ground = False  # take-off: the thrust exceeds the weight
    if fast is None:
        y = rk4(x, act, k, h, 1.0 / mass, disturbance, 0.0 if on_ground else None, math.sqrt)
        # re-normalise the quaternion, clamp the rotor speeds
        n = math.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
        y[6], y[7], y[8], y[9] = y[6] / n, y[7] / n, y[8] / n, y[9] / n
        lo, hi = model.speed_min_rad_s, model.speed_max_rad_s
        for i in range(N_BODY, len(y)):
            y[i] = min(max(y[i], lo), hi)
    else:
        y = fast[1 if on_ground else 0](x, act, h, 1.0 / mass, disturbance)
    if not on_ground and y[2] < 0.0:
        touch_down(y)
        on_ground = True
    return y, on_ground


def touch_down(y: list[float]) -> None:
    """An inelastic contact with the ground plane z = 0, in place: the vehicle comes to rest level,
    keeping its heading (the twist of q about z)."""
    nt = math.sqrt(y[6] * y[6] + y[9] * y[9])
    if nt > 0.0:
        y[6], y[9] = y[6] / nt, y[9] / nt
    else:
        y[6], y[9] = 1.0, 0.0
    y[2] = y[3] = y[4] = y[5] = y[7] = y[8] = y[10] = y[11] = y[12] = 0.0


def step(
    model: PlantModel,
    state: PlantState,
    command: Command,
    *,
    t_s: float,
    dt_s: float | None = None,
    gust_force_n: tuple[float, float, float] | None = None,
    gust_torque_nm: tuple[float, float, float] | None = None,
) -> PlantState:
    """Advance ``state`` from ``t_s`` by one RK4 step (``dt_s`` defaults to the scenario's physics step).

    Pure: the mass comes from the scenario's schedule at ``t_s``, the disturbances from its profiles at
    the RK4 stage times; a gust (a random process the caller keeps) enters as values held over the step.
    """
    h = model.dt_s if dt_s is None else dt_s
    act = actuation_of(model, command)
    dist = disturbance_samples(model, t_s, h, gust_force_n, gust_torque_nm)
    y, on_ground = step_vector(model, constants(model), state.to_vector(), state.on_ground, act, t_s, h, dist)
    return PlantState.from_vector(y, on_ground=on_ground)


def acceleration(
    model: PlantModel,
    state: PlantState,
    command: Command,
    *,
    t_s: float,
    gust_force_n: tuple[float, float, float] | None = None,
    gust_torque_nm: tuple[float, float, float] | None = None,
) -> tuple[float, float, float]:
    """The world (ENU) acceleration at ``state`` under ``command`` (zero while resting on the ground)."""
    act = actuation_of(model, command)
    dist = disturbance_samples(model, t_s, 0.0, gust_force_n, gust_torque_nm)
    return accel_of(
        constants(model), state.to_vector(), act, model.mass_at(t_s), dist[0], dist[1], state.on_ground
    )


def accel_of(
    k: Consts,
    x: Sequence[float],
    act: Sequence[float],
    mass_kg: float,
    d_f: tuple[float, float, float],
    d_g: tuple[float, float, float],
    on_ground: bool,
) -> tuple[float, float, float]:
    """v̇ of `derivative` at ``x`` (zero on the ground)."""
    inv_m = 1.0 / mass_kg
    a, bm2 = prepare(k, act, inv_m)
    d = derivative(x, a, bm2, scaled_force(k, d_f, inv_m), d_g, k, 0.0 if on_ground else None, math.sqrt)
    return (d[3], d[4], d[5])
