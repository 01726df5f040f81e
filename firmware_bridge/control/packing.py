"""The built-in controllers' gains and state as float64 arrays, for the compiled closed loop.

`firmware_bridge.control.kernels` (the SMC) and `kernels_baselines` (PID, SE(3)) run one control tick
of `SlidingModeController`, `CascadedPid` and `GeometricSe3` on two arrays per vehicle: the gains
(``pack_gains``: every constant the Python classes derive in their constructors, computed here by the
same Python expressions, so the kernels read the very same floats) and the state (``initial_state``:
integrators, adaptive estimates, differentiators, and the last command the `FiniteInputsGuard` repeats
after a non-finite input). The offsets below are the layout; the kernels read them as compile-time
constants. No numba here: this module imports nothing compiled.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_bridge.control.differentiator import _K1, _K2, FiniteTimeDifferentiator
from quav_sitl.contracts.params import ControllerGains, FidelityMode, Vehicle

KINDS = {"smc": 0, "pid": 1, "se3": 2}
SMC, PID, SE3 = 0, 1, 2

# ------------------------------------------------------------------ the gains array (common head)
G_G, G_DT, G_THRUST_MAX, G_TWO = range(4)  # gravity, 1/rate, thrust ceiling, 2.0 (a runtime exponent)
# SMC (eqs. 22–26, 34–35, 44–46, 50–53, 59)
G_C1, G_L1 = 4, 5  # c1, λ1 (3)
G_UZ_MIN, G_TAN_TILT = 8, 9  # 0.05·m_min·g, tan(tilt_max)
G_GAMMA1, G_GAMMA2, G_DHAT_MAX = 10, 11, 12  # γ1, γ2, d̂_F box (3)
G_MMIN, G_MMAX, G_MHAT0 = 15, 16, 17
G_L2, G_C2, G_ETA2, G_INV_PHI = 18, 21, 22, 23  # λ2 (3), c2, η2, 1/Φ
G_J0, G_SCALE_J = 24, 27  # nominal inertia (3), attitude_gain_scaling == "inertia"
# the differentiator (eq. 59): sub-steps n, h, ε, ε², k1, k2, ramp hold
G_DN, G_DH, G_EPS, G_EPS2, G_DK1, G_DK2, G_RAMP = 28, 29, 30, 31, 32, 33, 34
# PID (its own block; the head above is shared)
G_POS_P, G_VEL_MAX, G_VEL_I, G_VEL_I_MAX = 4, 7, 10, 13
G_VEL_P, G_VEL_D, G_HOVER_M, G_PID_TAN = 14, 17, 20, 21
G_ATT_P, G_RATE_MAX, G_RATE_I, G_RATE_I_MAX = 22, 25, 28, 31
G_RATE_P, G_RATE_D, G_PID_J, G_A_LP = 32, 35, 38, 41
# SE(3)
G_KX, G_KV, G_KI, G_I_MAX = 4, 7, 10, 13
G_KR, G_KW, G_KRI, G_RI_MAX = 14, 17, 20, 23
G_SE3_M, G_SE3_TAN, G_SE3_J = 24, 25, 26
N_GAINS = 48

# ------------------------------------------------------------------ the state array
# the last command (`ControlCommand`'s fields, what the guard repeats), at the same place for all three
S_CMD = 32
C_U1, C_TAU, C_U2, C_EUL, C_MHAT, C_DHAT, C_S1, C_S2, C_SAT = 0, 1, 4, 7, 10, 11, 14, 17, 20
N_CMD = 21
S_INVALID = S_CMD + N_CMD  # invalid_inputs (a count, as a float)
N_STATE = 64
# SMC: m̂, d̂_F (3), then each differentiator (x1, x2, x3, v_prev, initialised)
S_MHAT, S_DHAT, S_DPHI, S_DTHETA = 0, 1, 4, 9
# PID: vel_int (3), rate_int (3), prev_rate (3) + set, prev_vel (3) + set, acc_filt (3)
S_VEL_INT, S_RATE_INT, S_PREV_RATE, S_HAS_RATE, S_PREV_VEL, S_HAS_VEL, S_ACC_F = 0, 3, 6, 9, 10, 13, 14
# SE(3): pos_int (3), att_int (3)
S_POS_INT, S_ATT_INT = 0, 3


def _thrust_max(vehicle: Vehicle, mode: str) -> float:
    return math.inf if mode == "paper" else vehicle.motor.thrust_max_n * len(vehicle.rotors)


def pack_gains(
    kind: str, *, gains: ControllerGains, vehicle: Vehicle, rate_hz: int, mode: FidelityMode
) -> np.ndarray:
    """The gains array of controller ``kind`` (``smc``, ``pid``, ``se3``), built as its class builds them."""
    out = np.zeros(N_GAINS)
    dt = 1.0 / rate_hz
    g = vehicle.gravity_mps2
    out[G_G], out[G_DT], out[G_THRUST_MAX], out[G_TWO] = g, dt, _thrust_max(vehicle, mode), 2.0
    if kind == "smc":
        gn = gains.smc
        out[G_C1], out[G_L1 : G_L1 + 3] = gn.c1, gn.lambda1
        out[G_UZ_MIN] = 0.05 * gn.mass_min_kg * g  # PositionLoop._derive
        out[G_TAN_TILT] = math.tan(gn.tilt_max_rad)
        out[G_GAMMA1], out[G_GAMMA2], out[G_DHAT_MAX : G_DHAT_MAX + 3] = gn.gamma1, gn.gamma2, gn.d_hat_max_n
        out[G_MMIN], out[G_MMAX], out[G_MHAT0] = gn.mass_min_kg, gn.mass_max_kg, gn.mass_hat_initial_kg
        out[G_L2 : G_L2 + 3], out[G_C2], out[G_ETA2] = gn.lambda2, gn.c2, gn.eta2
        out[G_INV_PHI] = 1.0 / gn.boundary_layer
        out[G_J0 : G_J0 + 3] = gn.nominal_inertia_kg_m2
        out[G_SCALE_J] = 1.0 if gn.attitude_gain_scaling == "inertia" else 0.0
        # FiniteTimeDifferentiator.update's per-call constants (they depend on ε and dt only)
        d = FiniteTimeDifferentiator(eps_s=gn.differentiator_eps_s)
        eps = d.eps_s
        eps2 = eps * eps
        inv_eps3 = 1.0 / (eps2 * eps)
        n = max(1, math.ceil(dt / d.max_substep_s - 1e-9))
        h = dt / n
        out[G_DN], out[G_DH], out[G_EPS], out[G_EPS2] = n, h, eps, eps2
        out[G_DK1], out[G_DK2] = _K1 * inv_eps3 * h, _K2 * inv_eps3 * h
        out[G_RAMP] = 1.0 if d.hold == "ramp" else 0.0
    elif kind == "pid":
        gp = gains.pid
        out[G_POS_P : G_POS_P + 3], out[G_VEL_MAX : G_VEL_MAX + 3] = gp.pos_p, gp.vel_max_mps
        out[G_VEL_I : G_VEL_I + 3], out[G_VEL_I_MAX] = gp.vel_i, gp.vel_i_max_mps2
        out[G_VEL_P : G_VEL_P + 3], out[G_VEL_D : G_VEL_D + 3] = gp.vel_p, gp.vel_d
        out[G_HOVER_M], out[G_PID_TAN] = gp.hover_mass_kg, math.tan(gp.tilt_max_rad)
        out[G_ATT_P : G_ATT_P + 3], out[G_RATE_MAX : G_RATE_MAX + 3] = gp.att_p, gp.rate_max_rad_s
        out[G_RATE_I : G_RATE_I + 3], out[G_RATE_I_MAX] = gp.rate_i, gp.rate_i_max_rad_s2
        out[G_RATE_P : G_RATE_P + 3], out[G_RATE_D : G_RATE_D + 3] = gp.rate_p, gp.rate_d
        out[G_PID_J : G_PID_J + 3] = gp.nominal_inertia_kg_m2
        from firmware_bridge.control.pid import ACC_FILTER_S

        out[G_A_LP] = dt / (dt + ACC_FILTER_S)
    elif kind == "se3":
        gs = gains.se3
        out[G_KX : G_KX + 3], out[G_KV : G_KV + 3], out[G_KI : G_KI + 3] = gs.k_x, gs.k_v, gs.k_i
        out[G_I_MAX], out[G_RI_MAX] = gs.i_max_mps2, gs.ri_max_rad_s2
        out[G_KR : G_KR + 3], out[G_KW : G_KW + 3], out[G_KRI : G_KRI + 3] = gs.k_r, gs.k_w, gs.k_ri
        out[G_SE3_M], out[G_SE3_TAN] = gs.mass_kg, math.tan(gs.tilt_max_rad)
        out[G_SE3_J : G_SE3_J + 3] = gs.nominal_inertia_kg_m2
    else:
        raise ValueError(f"no compiled kernel for controller '{kind}' (expected one of {', '.join(KINDS)})")
    return out


def initial_state(kind: str, gains: np.ndarray) -> np.ndarray:
    """The state array of a freshly reset controller (``reset()``): zero integrators, m̂ = m̂₀, d̂_F = 0,
    differentiators uninitialised, and the guard's last command ``ControlCommand(0.0, (0, 0, 0))``."""
    out = np.zeros(N_STATE)
    if kind == "smc":
        out[S_MHAT] = gains[G_MHAT0]
    c = S_CMD
    out[c + C_MHAT] = math.nan  # ControlCommand's defaults: m̂ and d̂_F NaN, the rest 0
    out[c + C_DHAT : c + C_DHAT + 3] = math.nan
    return out
