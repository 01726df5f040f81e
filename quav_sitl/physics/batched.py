"""`BatchedPlant`: N vehicles of one `Setup` as numpy arrays, for Monte Carlo runs and datasets.

It runs `rk4_np`/`derivative_np` — the reference `dynamics.rk4`/`dynamics.derivative` written with
numpy block operations — on a (13 + n_rotors, N) array: the same IEEE operations in the same order as
the single-vehicle `Plant`, so the two agree to ~1e-12
(tests/test_physics.py). All vehicles share the sim clock, the mass schedule and the deterministic
disturbances; each has its own state and command. Gust disturbances (per-vehicle random processes) are
not supported here: use one `Plant` per vehicle for those.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from quav_sitl.contracts.params import Setup
from quav_sitl.physics.dynamics import (
    Consts,
    constants,
    disturbance_samples,
    prepare,
    scaled_force,
    vertical_force,
)
from quav_sitl.physics.model import N_BODY, Actuation, PlantState, build_model, initial_state


def derivative_np(
    x: np.ndarray,
    a: Any,
    bm2: float,
    dfm: tuple[float, float, float],
    d_g: tuple[float, float, float],
    k: Consts,
    free: np.ndarray | None,
) -> np.ndarray:
    """`dynamics.derivative` on a (13 + n, N) array with block operations where rows share an operation
    (rotors; q ⊗ ω). Every element sees the same IEEE operations in the same order as the reference.

    ``a`` is the (n, N) block kv·u with rotors, the 4 rows of `dynamics.prepare` with the wrench.
    """
    k1, c, cx, cy, cz, kx, ky, kz, inv_ixx, inv_iyy, inv_izz, rotors = k[:12]
    out = np.empty_like(x)
    qw, qx, qy, qz, wx, wy, wz = x[6], x[7], x[8], x[9], x[10], x[11], x[12]
    if rotors:
        w = x[N_BODY:]
        s = w * w  # (eq. 9)
        np.subtract(a, w * (k1 + c * w), out=out[N_BODY:])  # (eq. 8)
        ssum = ax = ay = az = None
        for i in range(len(cx)):  # (eqs. 10–11), as the reference
            ssum = s[i] if ssum is None else ssum + s[i]
            if cx[i] != 0.0:
                ax = cx[i] * s[i] if ax is None else ax + cx[i] * s[i]
            if cy[i] != 0.0:
                ay = cy[i] * s[i] if ay is None else ay + cy[i] * s[i]
            if cz[i] != 0.0:
                az = cz[i] * s[i] if az is None else az + cz[i] * s[i]
        ax = 0.0 if ax is None else ax
        ay = 0.0 if ay is None else ay
        az = 0.0 if az is None else az
        t2 = bm2 * ssum
    else:
        t2, ax, ay, az = a[0], a[1], a[2], a[3]
    xz = qx * qz
    wy_ = qw * qy
    yz = qy * qz
    wx_ = qw * qx
    xxyy = qx * qx + qy * qy
    dgx, dgy, dgz = d_g
    if dgx != 0.0 or dgy != 0.0 or dgz != 0.0:  # τ_body += W⁻ᵀ·d_Γ
        r20 = 2.0 * (xz - wy_)
        r21 = 2.0 * (yz + wx_)
        r22 = 1.0 - 2.0 * xxyy
        ic = 1.0 / np.sqrt(r21 * r21 + r22 * r22)
        e = (dgz - r20 * dgx) * ic
        ax = ax + dgx * inv_ixx
        ay = ay + ((r21 * e + r22 * dgy) * ic) * inv_iyy
        az = az + ((r22 * e - r21 * dgy) * ic) * inv_izz
    out[0:3] = x[3:6]
    np.add(t2 * (xz + wy_), dfm[0], out=out[3])  # (eq. 1)
    np.add(t2 * (yz - wx_), dfm[1], out=out[4])
    np.add(t2 * (0.5 - xxyy), dfm[2], out=out[5])
    h = 0.5 * x[10:13]
    p = x[6:10, None, :] * h[None, :, :]  # p[i, j] = q_i·h_j
    np.add(p[1, 0], p[2, 1], out=out[6])
    np.add(out[6], p[3, 2], out=out[6])
    np.negative(out[6], out=out[6])  # qdw = −(qx·hx + qy·hy + qz·hz)
    np.subtract(p[0, 0] + p[2, 2], p[3, 1], out=out[7])  # qw·hx + qy·hz − qz·hy
    np.subtract(p[0, 1] + p[3, 0], p[1, 2], out=out[8])  # qw·hy + qz·hx − qx·hz
    np.subtract(p[0, 2] + p[1, 1], p[2, 0], out=out[9])  # qw·hz + qx·hy − qy·hx
    out[10] = ax + kx * wy * wz if kx != 0.0 else ax
    out[11] = ay + ky * wz * wx if ky != 0.0 else ay
    out[12] = az + kz * wx * wy if kz != 0.0 else az
    if free is not None:
        out[:N_BODY] *= free
    return out


def rk4_np(
    x: np.ndarray,
    act: np.ndarray,
    k: Consts,
    h: float,
    inv_m: float,
    disturbance: tuple[tuple[float, float, float], ...],
    free: np.ndarray | None,
) -> np.ndarray:
    """`dynamics.rk4` with `derivative_np` (same operations, same order)."""
    f0, g0, f1, g1, f2, g2 = disturbance
    if k[11]:
        a: Any = k[12] * act
        bm2 = k[13] * inv_m
    else:
        a, bm2 = prepare(k, act, inv_m)
    m0, m1, m2 = scaled_force(k, f0, inv_m), scaled_force(k, f1, inv_m), scaled_force(k, f2, inv_m)
    hh = 0.5 * h
    d1 = derivative_np(x, a, bm2, m0, g0, k, free)
    d2 = derivative_np(x + hh * d1, a, bm2, m1, g1, k, free)
    d3 = derivative_np(x + hh * d2, a, bm2, m1, g1, k, free)
    d4 = derivative_np(x + h * d3, a, bm2, m2, g2, k, free)
    return x + (h / 6.0) * ((d1 + d4) + 2.0 * (d2 + d3))


class BatchedPlant:
    """N copies of the plant of ``setup``.

    Commands are arrays: rotor voltages of shape (n_rotors, N) with rotor actuation (clamped to
    [0, voltage_max] as the single plant does), (U1, τx, τy, τz) of shape (4, N) with the wrench.
    """

    def __init__(
        self,
        setup: Setup,
        n: int,
        *,
        actuation: Actuation | None = None,
        states: Sequence[PlantState] | None = None,
    ) -> None:
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self.model = build_model(setup, actuation=actuation)
        if self.model.has_gust:
            raise ValueError("BatchedPlant does not support gust disturbances; use one Plant per vehicle")
        self.n = n
        self.steps_per_tick = setup.scenario.rates.physics_steps_per_tick
        self._k = constants(self.model)
        self._h = self.model.dt_s
        self._hz = self.model.physics_hz
        self.reset(states=states)

    def reset(self, *, states: Sequence[PlantState] | None = None) -> None:
        """t = 0; every vehicle at the scenario's initial state, or at ``states`` (one per vehicle)."""
        if states is None:
            states = [initial_state(self.model)] * self.n
        if len(states) != self.n:
            raise ValueError(f"need {self.n} states, got {len(states)}")
        self.x = np.array([s.to_vector() for s in states], dtype=float).T.copy()
        self.on_ground = np.array([s.on_ground for s in states], dtype=bool)
        self._step = 0

    @property
    def t_s(self) -> float:
        return self._step / self._hz

    def state(self, i: int) -> PlantState:
        """Vehicle ``i``'s state."""
        return PlantState.from_vector([float(v) for v in self.x[:, i]], on_ground=bool(self.on_ground[i]))

    def _act(self, command: np.ndarray | Sequence[Any]) -> np.ndarray:
        cmd = np.asarray(command, dtype=float)
        m = self.model
        rows = m.n_rotors if m.actuation == "rotors" else 4
        if cmd.shape != (rows, self.n):
            raise ValueError(f"command must have shape ({rows}, {self.n}), got {cmd.shape}")
        if m.actuation == "rotors":
            cmd = np.minimum(np.maximum(cmd, 0.0), m.voltage_max_v)
        return cmd

    def step_physics(self, command: np.ndarray | Sequence[Any]) -> None:
        """One physics step of every vehicle."""
        self._advance(self._act(command), 1)

    def advance_tick(self, command: np.ndarray | Sequence[Any]) -> None:
        """One control tick (physics_steps_per_tick steps) of every vehicle, command held."""
        self._advance(self._act(command), self.steps_per_tick)

    def _advance(self, act: np.ndarray, steps: int) -> None:
        model, k, h = self.model, self._k, self._h
        lo, hi = model.speed_min_rad_s, model.speed_max_rad_s
        x, on_ground = self.x, self.on_ground
        for _ in range(steps):
            t = self._step / self._hz
            dist = disturbance_samples(model, t, h)
            mass = model.mass_at(t)
            if on_ground.any():
                lift = vertical_force(x, act, k, dist[0][2], mass) > 0.0
                on_ground = on_ground & ~lift
            free = np.where(on_ground, 0.0, 1.0) if on_ground.any() else None
            y = rk4_np(x, act, k, h, 1.0 / mass, dist, free)
            nq = np.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
            y[6:10] = y[6:10] / nq
            if y.shape[0] > N_BODY:
                y[N_BODY:] = np.minimum(np.maximum(y[N_BODY:], lo), hi)
            touch = ~on_ground & (y[2] < 0.0)
            if touch.any():
                nt = np.sqrt(y[6] * y[6] + y[9] * y[9])
                safe = nt > 0.0
                w = np.where(safe, y[6] / np.where(safe, nt, 1.0), 1.0)
                z = np.where(safe, y[9] / np.where(safe, nt, 1.0), 0.0)
                y[6] = np.where(touch, w, y[6])
                y[9] = np.where(touch, z, y[9])
                for row in (2, 3, 4, 5, 7, 8, 10, 11, 12):
                    y[row] = np.where(touch, 0.0, y[row])
                on_ground = on_ground | touch
            x = y
            self._step += 1
        self.x, self.on_ground = x, on_ground
