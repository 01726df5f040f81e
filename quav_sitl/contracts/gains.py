"""A gains file (``gains/<name>.toml``) → `ControllerGains`: one table per controller (the SMC, and the
baselines' PID and SE(3))."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from quav_sitl.contracts.checks import Vec3, non_negative, non_negative_vec, positive, positive_vec
from quav_sitl.contracts.config import InvalidValue


@dataclass(frozen=True)
class SmcGains:
    """Gains of the dual-loop adaptive sliding-mode controller (eqs. 22–26, 34–35, 50–53, 59)."""

    c1: float
    lambda1: Vec3
    gamma1: float
    gamma2: float
    c2: float
    eta2: float
    lambda2: Vec3
    boundary_layer: float  # Φ of sat(σ2/Φ)
    mass_min_kg: float  # eq. 35's lower bound (docs/design.md §3 item 7: positive)
    mass_max_kg: float
    mass_hat_initial_kg: float
    d_hat_max_n: Vec3  # box bound on d̂_F
    tilt_max_rad: float
    differentiator_eps_s: float  # ε of eq. 59
    nominal_inertia_kg_m2: Vec3  # the controller's own I0, from which J0 and C0 are built
    # "absolute": eq. 53 as printed (c2, η2 in N·m per unit σ2); "inertia": c2, η2 are rates (s⁻¹)
    # multiplied by J0 (acceleration-level gains, docs/design.md §4's realistic tuning).
    attitude_gain_scaling: Literal["absolute", "inertia"] = "absolute"

    def __post_init__(self) -> None:
        for name in ("c1", "gamma1", "gamma2", "c2", "boundary_layer", "differentiator_eps_s"):
            positive(name, getattr(self, name))
        non_negative("eta2", self.eta2)
        positive_vec("lambda1", self.lambda1)
        positive_vec("lambda2", self.lambda2)
        positive_vec("nominal_inertia_kg_m2", self.nominal_inertia_kg_m2)
        non_negative_vec("d_hat_max_n", self.d_hat_max_n)
        positive("mass_min_kg", self.mass_min_kg)
        if not self.mass_min_kg < self.mass_max_kg:
            raise InvalidValue("mass_max_kg", f"must be > mass_min_kg ({self.mass_min_kg!r})")
        if not self.mass_min_kg <= self.mass_hat_initial_kg <= self.mass_max_kg:
            raise InvalidValue(
                "mass_hat_initial_kg",
                f"must lie in [mass_min_kg, mass_max_kg] = [{self.mass_min_kg!r}, {self.mass_max_kg!r}]",
            )
        if not 0 < self.tilt_max_rad < math.pi / 2:
            raise InvalidValue("tilt_max_rad", f"must be in (0, pi/2), got {self.tilt_max_rad!r}")


@dataclass(frozen=True)
class PidGains:
    """PX4-shaped cascade: position P → velocity PID (acceleration level) → attitude P → rate PID.

    Velocity-loop gains are in m/s² per m/s (PX4's MPC_*_VEL_*_ACC); rate-loop gains are angular
    accelerations per rad/s, multiplied by the controller's nominal inertia to give torque.
    """

    pos_p: Vec3 = (0.95, 0.95, 1.0)  # 1/s (MPC_XY_P, MPC_Z_P)
    vel_p: Vec3 = (1.8, 1.8, 4.0)  # 1/s (MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC)
    vel_i: Vec3 = (0.4, 0.4, 2.0)  # 1/s² (MPC_*_VEL_I_ACC)
    vel_d: Vec3 = (0.2, 0.2, 0.0)  # 1 (MPC_*_VEL_D_ACC)
    vel_max_mps: Vec3 = (12.0, 12.0, 3.0)
    vel_i_max_mps2: float = 9.81  # anti-windup bound on each velocity integrator
    att_p: Vec3 = (6.5, 6.5, 2.8)  # 1/s (MC_ROLL_P, MC_PITCH_P, MC_YAW_P)
    rate_max_rad_s: Vec3 = (3.8, 3.8, 3.5)
    rate_p: Vec3 = (25.0, 25.0, 10.0)  # 1/s
    rate_i: Vec3 = (50.0, 50.0, 10.0)  # 1/s²
    rate_d: Vec3 = (0.3, 0.3, 0.0)  # 1
    rate_i_max_rad_s2: float = 500.0
    tilt_max_rad: float = 0.6
    hover_mass_kg: float = 3.5  # the mass the thrust feed-forward assumes (PX4: MPC_THR_HOVER)
    nominal_inertia_kg_m2: Vec3 = (0.0038, 0.0038, 0.008)

    def __post_init__(self) -> None:
        for name in (
            "pos_p",
            "vel_p",
            "att_p",
            "rate_p",
            "rate_max_rad_s",
            "vel_max_mps",
            "nominal_inertia_kg_m2",
        ):
            positive_vec(name, getattr(self, name))
        for name in ("vel_i", "vel_d", "rate_i", "rate_d"):
            non_negative_vec(name, getattr(self, name))
        positive("hover_mass_kg", self.hover_mass_kg)
        non_negative("vel_i_max_mps2", self.vel_i_max_mps2)
        non_negative("rate_i_max_rad_s2", self.rate_i_max_rad_s2)
        if not 0 < self.tilt_max_rad < math.pi / 2:
            raise InvalidValue("tilt_max_rad", f"must be in (0, pi/2), got {self.tilt_max_rad!r}")


@dataclass(frozen=True)
class Se3Gains:
    """Lee–Leok–McClamroch (2010) geometric tracking controller on SE(3), with integral action.

    k_x, k_v, k_i are accelerations per m, m/s, m·s (multiplied by ``mass_kg``); k_r, k_w, k_ri are
    angular accelerations (multiplied by the nominal inertia). The integral terms (position and
    attitude) are the usual robustification (Goodarzi, Lee & Lee 2013); set them to 0 for the
    2010 controller as published.
    """

    k_x: Vec3 = (16.0, 16.0, 16.0)
    k_v: Vec3 = (8.0, 8.0, 8.0)
    k_i: Vec3 = (4.0, 4.0, 4.0)
    i_max_mps2: float = 9.81
    k_r: Vec3 = (400.0, 400.0, 100.0)
    k_w: Vec3 = (40.0, 40.0, 20.0)
    k_ri: Vec3 = (400.0, 400.0, 100.0)
    ri_max_rad_s2: float = 500.0
    tilt_max_rad: float = 0.6
    mass_kg: float = 3.5
    nominal_inertia_kg_m2: Vec3 = (0.0038, 0.0038, 0.008)

    def __post_init__(self) -> None:
        for name in ("k_x", "k_v", "k_r", "k_w", "nominal_inertia_kg_m2"):
            positive_vec(name, getattr(self, name))
        non_negative_vec("k_i", self.k_i)
        non_negative_vec("k_ri", self.k_ri)
        positive("mass_kg", self.mass_kg)
        non_negative("i_max_mps2", self.i_max_mps2)
        non_negative("ri_max_rad_s2", self.ri_max_rad_s2)
        if not 0 < self.tilt_max_rad < math.pi / 2:
            raise InvalidValue("tilt_max_rad", f"must be in (0, pi/2), got {self.tilt_max_rad!r}")


@dataclass(frozen=True)
class ControllerGains:
    """A gains file: one table per controller (``smc``; the baselines' ``pid`` and ``se3``)."""

    smc: SmcGains
    pid: PidGains = field(default_factory=PidGains)
    se3: Se3Gains = field(default_factory=Se3Gains)
    description: str = ""
