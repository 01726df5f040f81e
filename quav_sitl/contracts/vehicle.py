"""A vehicle file (``vehicles/<name>.toml``) → `Vehicle`: mass, inertia, the motor of eqs. 8–9, rotor
geometry and actuator mapping, with the allocation matrix and its inverse (generalising eqs. 10–11).

Frames: ENU world, FLU body (docs/design.md §2). Units are in the field names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from quav_sitl.contracts.checks import Vec3, non_negative, positive, positive_vec
from quav_sitl.contracts.config import InvalidValue


@dataclass(frozen=True)
class Rotor:
    """One rotor: hub position in the body frame (FLU, m) and its spin direction seen from above."""

    position_m: Vec3
    spin: Literal["ccw", "cw"]

    @property
    def yaw_sign(self) -> float:
        """Sign of the reaction (drag) torque about body z: a CCW rotor yaws the body clockwise."""
        return -1.0 if self.spin == "ccw" else 1.0


@dataclass(frozen=True)
class Motor:
    """The DC motor and propeller of eqs. 8–9, the same for every rotor.

    Jr·ω̇ = −(kr²/ρ)·ω − c·ω² + (kr/ρ)·u (eq. 8 with the load τd = c·ω²); thrust F = b·ω² (eq. 9).
    """

    thrust_coeff_n_per_rad2_s2: float  # b
    drag_coeff_nm_per_rad2_s2: float  # c
    rotor_inertia_kg_m2: float  # Jr
    torque_constant_nm_per_a: float  # kr (also the back-EMF constant, V·s/rad)
    resistance_ohm: float  # ρ
    voltage_max_v: float
    speed_min_rad_s: float
    speed_max_rad_s: float

    def __post_init__(self) -> None:
        for name in (
            "thrust_coeff_n_per_rad2_s2",
            "drag_coeff_nm_per_rad2_s2",
            "rotor_inertia_kg_m2",
            "torque_constant_nm_per_a",
            "resistance_ohm",
            "voltage_max_v",
            "speed_max_rad_s",
        ):
            positive(name, getattr(self, name))
        non_negative("speed_min_rad_s", self.speed_min_rad_s)
        if not self.speed_min_rad_s < self.speed_max_rad_s:
            raise InvalidValue(
                "speed_min_rad_s",
                f"must be < speed_max_rad_s ({self.speed_max_rad_s!r}), got {self.speed_min_rad_s!r}",
            )

    @property
    def yaw_coeff_m(self) -> float:
        """κ = c/b: reaction torque per newton of thrust."""
        return self.drag_coeff_nm_per_rad2_s2 / self.thrust_coeff_n_per_rad2_s2

    @property
    def thrust_max_n(self) -> float:
        return self.thrust_coeff_n_per_rad2_s2 * self.speed_max_rad_s**2

    def time_constant_s(self, speed_rad_s: float) -> float:
        """Time constant of eq. 8 linearised at ``speed_rad_s``: Jr / (kr²/ρ + 2·c·ω)."""
        damping = self.torque_constant_nm_per_a**2 / self.resistance_ohm
        return self.rotor_inertia_kg_m2 / (damping + 2.0 * self.drag_coeff_nm_per_rad2_s2 * speed_rad_s)


@dataclass(frozen=True)
class Actuators:
    """How the simulator protocol's ``controls[i]`` in [0, 1] map onto this vehicle's rotors.

    ``motor_order[i]`` is the rotor (index into `Vehicle.rotors`) driven by ``controls[i]``.
    ``command`` says what a control value means: ``voltage`` (u = controls·voltage_max_v, eq. 8) or
    ``speed`` (ω = controls·speed_max_rad_s, as third-party PX4 simulators map it).
    """

    motor_order: tuple[int, ...] = (0, 1, 2, 3)
    command: Literal["voltage", "speed"] = "voltage"


@dataclass(frozen=True)
class Vehicle:
    """A multirotor: rigid body, motors and rotor geometry (ENU world, FLU body)."""

    name: str
    mass_kg: float  # nominal take-off mass; a scenario's mass schedule overrides it in flight
    inertia_kg_m2: Vec3  # principal moments about body x, y, z
    motor: Motor
    rotors: tuple[Rotor, ...]
    gravity_mps2: float = 9.81
    actuators: Actuators = field(default_factory=Actuators)
    description: str = ""

    def __post_init__(self) -> None:
        positive("mass_kg", self.mass_kg)
        positive_vec("inertia_kg_m2", self.inertia_kg_m2)
        positive("gravity_mps2", self.gravity_mps2)
        # No triangle-inequality check: the paper's own inertia (0.0038 + 0.0038 < 0.008) violates it.
        if len(self.rotors) < 4:
            raise InvalidValue("rotors", f"needs at least 4 rotors, got {len(self.rotors)}")
        if np.linalg.matrix_rank(self.allocation_matrix()) < 4:
            raise InvalidValue(
                "rotors", "the rotor layout is singular: thrust, roll, pitch and yaw are not independent"
            )
        order = self.actuators.motor_order
        if sorted(order) != list(range(len(self.rotors))):
            raise InvalidValue(
                "actuators.motor_order",
                f"must be a permutation of 0..{len(self.rotors) - 1}, got {list(order)}",
            )

    def allocation_matrix(self) -> np.ndarray:
        """The 4×n matrix from rotor thrusts F_i to [U1, τx, τy, τz] (generalises eqs. 10–11).

        Column i: thrust 1, torque r_i × (0, 0, 1) = (y_i, −x_i) and reaction torque ±κ.
        """
        kappa = self.motor.yaw_coeff_m
        columns = [
            (1.0, rotor.position_m[1], -rotor.position_m[0], rotor.yaw_sign * kappa) for rotor in self.rotors
        ]
        return np.array(columns, dtype=float).T

    def allocation_inverse(self) -> tuple[tuple[float, float, float, float], ...]:
        """The n×4 least-norm (Moore–Penrose) inverse of `allocation_matrix`, row i for rotor i.

        A⁺ = Aᵀ(AAᵀ)⁻¹ (A has full row rank, checked above), in scalar Python: the same bits on every
        CPU. LAPACK's pinv is not: OpenBLAS picks its kernels by CPU, so an AVX-512 machine and an AVX2
        one get inverses that differ in the last bits, and a closed-loop flight from them lands tens of
        centimetres apart (the "bit for bit" of a run would hold only per CPU model).
        """
        kappa = self.motor.yaw_coeff_m
        cols = [(1.0, r.position_m[1], -r.position_m[0], r.yaw_sign * kappa) for r in self.rotors]
        # [AAᵀ | I] → [I | (AAᵀ)⁻¹] by Gauss–Jordan with partial pivoting
        m = [[math.fsum(c[i] * c[j] for c in cols) for j in range(4)] + [float(i == j) for j in range(4)]
             for i in range(4)]  # fmt: skip
        for k in range(4):
            p = max(range(k, 4), key=lambda r: abs(m[r][k]))
            m[k], m[p] = m[p], m[k]
            pivot = m[k][k]
            m[k] = [v / pivot for v in m[k]]
            for r in range(4):
                f = m[r][k]
                if r != k and f != 0.0:
                    m[r] = [a - f * b for a, b in zip(m[r], m[k], strict=True)]
        inv = [row[4:] for row in m]
        return tuple(
            (
                math.fsum(c[j] * inv[j][0] for j in range(4)),
                math.fsum(c[j] * inv[j][1] for j in range(4)),
                math.fsum(c[j] * inv[j][2] for j in range(4)),
                math.fsum(c[j] * inv[j][3] for j in range(4)),
            )
            for c in cols
        )
