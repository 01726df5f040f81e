"""The paper's Euler–Lagrange attitude model (eqs. 2, 4–7) with the errata of docs/design.md §3 items 2–3.

Θ = (φ, θ, ψ) are ZYX Euler angles, ω the body rates (FLU), I = diag(Ixx, Iyy, Izz) a diagonal inertia.

- ω = W(Θ)·Θ̇ with W = [[1, 0, −Sθ], [0, Cφ, SφCθ], [0, −Sφ, CφCθ]];
- J(Θ) = Wᵀ·I·W (eq. 4);
- C(Θ, Θ̇) from Christoffel symbols, C_ij = Σ_k ½(∂J_ij/∂Θ_k + ∂J_ik/∂Θ_j − ∂J_jk/∂Θ_i)·Θ̇_k: the C
  of eq. 5's C·Θ̇ for which J̇ − 2C is skew-symmetric;
- eq. 2, J·Θ̈ + C·Θ̇ = U2 + d_Γ, is Euler's rigid-body equation in these coordinates with U2 = Wᵀ·τ_body.

`coriolis_eq7` is eq. 7 as printed with its two typos fixed (c12: ψ → ψ̇; c21 = −c12), kept as an
independent cross-check of `coriolis`. Everything is pure; matrices are 3×3 numpy arrays. The
controller calls these with its own nominal inertia I0 (giving J0, C0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Vec3Like = Sequence[float] | np.ndarray


def w_matrix(euler_rad: Vec3Like) -> np.ndarray:
    """W(Θ), with body rates ω = W·Θ̇ (ZYX angles)."""
    phi, theta = float(euler_rad[0]), float(euler_rad[1])
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])


def w_inverse(euler_rad: Vec3Like) -> np.ndarray:
    """W(Θ)⁻¹, with Θ̇ = W⁻¹·ω (singular at θ = ±π/2)."""
    phi, theta = float(euler_rad[0]), float(euler_rad[1])
    sf, cf = math.sin(phi), math.cos(phi)
    tt, ct = math.tan(theta), math.cos(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def w_partials(euler_rad: Vec3Like) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(∂W/∂φ, ∂W/∂θ, ∂W/∂ψ)."""
    phi, theta = float(euler_rad[0]), float(euler_rad[1])
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    d_phi = np.array([[0.0, 0.0, 0.0], [0.0, -sf, cf * ct], [0.0, -cf, -sf * ct]])
    d_theta = np.array([[0.0, 0.0, -ct], [0.0, 0.0, -sf * st], [0.0, 0.0, -cf * st]])
    return d_phi, d_theta, np.zeros((3, 3))


def w_dot(euler_rad: Vec3Like, euler_rate_rad_s: Vec3Like) -> np.ndarray:
    """Ẇ = Σ_k ∂W/∂Θ_k · Θ̇_k."""
    parts = w_partials(euler_rad)
    return sum(p * float(r) for p, r in zip(parts, euler_rate_rad_s, strict=True))  # type: ignore[return-value]


def inertia_matrix(euler_rad: Vec3Like, inertia_kg_m2: Vec3Like) -> np.ndarray:
    """J(Θ) = Wᵀ·I·W (eq. 4)."""
    w = w_matrix(euler_rad)
    return w.T @ np.diag(np.asarray(inertia_kg_m2, dtype=float)) @ w


def inertia_matrix_eq4(euler_rad: Vec3Like, inertia_kg_m2: Vec3Like) -> np.ndarray:
    """J(Θ) entry by entry as eq. 4 prints it (a cross-check of `inertia_matrix`)."""
    phi, theta = float(euler_rad[0]), float(euler_rad[1])
    ixx, iyy, izz = (float(v) for v in inertia_kg_m2)
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    j13 = -ixx * st
    j23 = (iyy - izz) * sf * cf * ct
    return np.array(  # (eq. 4)
        [
            [ixx, 0.0, j13],
            [0.0, iyy * cf**2 + izz * sf**2, j23],
            [j13, j23, ixx * st**2 + iyy * sf**2 * ct**2 + izz * cf**2 * ct**2],
        ]
    )


def inertia_partials(euler_rad: Vec3Like, inertia_kg_m2: Vec3Like) -> np.ndarray:
    """∂J/∂Θ_k as an array D with D[k] = ∂J/∂Θ_k (k = φ, θ, ψ)."""
    w = w_matrix(euler_rad)
    inertia = np.diag(np.asarray(inertia_kg_m2, dtype=float))
    out = np.empty((3, 3, 3))
    for k, dw in enumerate(w_partials(euler_rad)):
        a = dw.T @ inertia @ w
        out[k] = a + a.T
    return out


def coriolis(euler_rad: Vec3Like, euler_rate_rad_s: Vec3Like, inertia_kg_m2: Vec3Like) -> np.ndarray:
    """C(Θ, Θ̇) from Christoffel symbols of J (docs/design.md §3 item 3; the C of eqs. 5–6)."""
    d = inertia_partials(euler_rad, inertia_kg_m2)  # d[k, i, j] = ∂J_ij/∂Θ_k
    rate = np.asarray(euler_rate_rad_s, dtype=float)
    # Γ[i, j, k] = ½(∂_k J_ij + ∂_j J_ik − ∂_i J_jk)
    gamma = 0.5 * (np.einsum("kij->ijk", d) + np.einsum("jik->ijk", d) - np.einsum("ijk->ijk", d))
    return gamma @ rate


def coriolis_eq7(euler_rad: Vec3Like, euler_rate_rad_s: Vec3Like, inertia_kg_m2: Vec3Like) -> np.ndarray:
    """C(Θ, Θ̇) as eq. 7 prints it, with its two typos fixed (c12: ψ → ψ̇; c21 = −c12)."""
    phi, theta = float(euler_rad[0]), float(euler_rad[1])
    dphi, dtheta, dpsi = (float(v) for v in euler_rate_rad_s)
    ixx, iyy, izz = (float(v) for v in inertia_kg_m2)
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    # (eq. 7)
    c11 = 0.0
    c12 = -ixx * dpsi * ct + (iyy - izz) * (dtheta * sf * cf + dpsi * sf**2 * ct - dpsi * cf**2 * ct)
    c13 = (izz - iyy) * dpsi * sf * cf * ct**2
    c21 = -c12
    c22 = (izz - iyy) * dphi * sf * cf
    c23 = -ixx * dpsi * st * ct + iyy * dpsi * sf**2 * st * ct + izz * dpsi * cf**2 * st * ct
    c31 = -ixx * dtheta * ct + (iyy - izz) * dpsi * ct**2 * sf * cf
    c32 = (
        (izz - iyy) * (dtheta * sf * cf * st + dphi * sf**2 * ct - dphi * cf**2 * ct)
        + ixx * dpsi * st * ct
        - iyy * dpsi * sf**2 * st * ct
        - izz * dpsi * cf**2 * st * ct
    )
    c33 = (
        ixx * dtheta * st * ct
        + iyy * (dphi * cf * sf * ct**2 - dtheta * sf**2 * ct * st)
        - izz * (dphi * cf * sf * ct**2 + dtheta * cf**2 * ct * st)
    )
    return np.array([[c11, c12, c13], [c21, c22, c23], [c31, c32, c33]])


def inertia_matrix_dot(
    euler_rad: Vec3Like, euler_rate_rad_s: Vec3Like, inertia_kg_m2: Vec3Like
) -> np.ndarray:
    """J̇ = Σ_k ∂J/∂Θ_k · Θ̇_k."""
    d = inertia_partials(euler_rad, inertia_kg_m2)
    return np.tensordot(np.asarray(euler_rate_rad_s, dtype=float), d, axes=1)


def euler_accel(
    euler_rad: Vec3Like,
    euler_rate_rad_s: Vec3Like,
    u2_nm: Vec3Like,
    inertia_kg_m2: Vec3Like,
    *,
    d_gamma_nm: Vec3Like = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Θ̈ from eq. 2: J·Θ̈ = U2 − C·Θ̇ + d_Γ."""
    j = inertia_matrix(euler_rad, inertia_kg_m2)
    c = coriolis(euler_rad, euler_rate_rad_s, inertia_kg_m2)
    rhs = np.asarray(u2_nm, float) - c @ np.asarray(euler_rate_rad_s, float) + np.asarray(d_gamma_nm, float)
    return np.linalg.solve(j, rhs)  # (eq. 2)


def u2_from_body_torque(euler_rad: Vec3Like, torque_body_nm: Vec3Like) -> np.ndarray:
    """U2 = Wᵀ·τ_body (docs/design.md §3 item 2)."""
    return w_matrix(euler_rad).T @ np.asarray(torque_body_nm, dtype=float)


def body_torque_from_u2(euler_rad: Vec3Like, u2_nm: Vec3Like) -> np.ndarray:
    """τ_body = W⁻ᵀ·U2 (what the mixer must produce for a generalised torque U2)."""
    return w_inverse(euler_rad).T @ np.asarray(u2_nm, dtype=float)
