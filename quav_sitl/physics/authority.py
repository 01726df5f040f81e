"""Actuator authority of a scenario: can the rotors hold its reference against its disturbances?

For every sample time of the run and every mass of its schedule, the quasi-static wrench that flies the
reference is

    U1 = ‖m·(a_ref + g·e3) − d_F‖,   τ_body = −W(Θ)⁻ᵀ·d_Γ·torque_scale (cancel the disturbance torque),

with Θ the attitude that points the thrust along m·(a_ref + g·e3) − d_F at the reference yaw (eqs.
43–46). Its rotor thrusts F = A⁺·[U1, reserve·τ_body] (A: the allocation of eqs. 10–11) must lie in
[0, F_max]. ``reserve`` = 2 leaves half the torque authority the disturbance uses for the controller.
Eq. 63's yaw torque is the binding constraint at light masses: reaction torque can only reach κ·U1.
A gust is checked at the corners of its mean ± 3σ box, each held constant.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np

from quav_sitl.contracts.params import (
    ConstantDisturbance,
    Disturbances,
    GustDisturbance,
    HoverReference,
    Scenario,
    SpiralReference,
    Vehicle,
)
from quav_sitl.physics.disturbances import make_profile


@dataclass(frozen=True)
class AuthorityReport:
    """Extremes of F_i / F_max over the run: feasible when 0 ≤ min and max ≤ 1."""

    min_fraction: float
    max_fraction: float
    worst_t_s: float
    worst_mass_kg: float

    @property
    def feasible(self) -> bool:
        return self.min_fraction >= 0.0 and self.max_fraction <= 1.0


def _reference_accel(scenario: Scenario, t_s: float) -> tuple[float, float, float]:
    ref = scenario.reference
    if isinstance(ref, SpiralReference):  # eq. 60: −r·ω²·(cos ωt, sin ωt, 0)
        k = -ref.radius_m * ref.omega_rad_s**2
        return (k * math.cos(ref.omega_rad_s * t_s), k * math.sin(ref.omega_rad_s * t_s), 0.0)
    if isinstance(ref, HoverReference):
        return (0.0, 0.0, 0.0)
    return (0.0, 0.0, 0.0)  # waypoints: cruise segments, accelerations left to the trajectory's design


def authority(
    vehicle: Vehicle,
    scenario: Scenario,
    *,
    torque_scale: float | None = None,
    reserve: float = 2.0,
    samples_per_s: float = 50.0,
    max_samples: int = 20_001,
) -> AuthorityReport:
    """The `AuthorityReport` of ``scenario`` on ``vehicle`` (``torque_scale`` overrides the file's).

    Samples the run evenly at ``samples_per_s`` (at most ``max_samples`` samples for long runs).
    """
    scale = scenario.disturbance.torque_scale if torque_scale is None else torque_scale
    dist = scenario.disturbance
    force = make_profile(dist.force_n)
    torque = make_profile(dist.torque_nm, scale=scale)
    if isinstance(dist.force_n, GustDisturbance) or isinstance(dist.torque_nm, GustDisturbance):
        # a gust: check its mean ± 3σ (every sign combination of the corners)
        return _gust_authority(vehicle, scenario, scale=scale, reserve=reserve, samples_per_s=samples_per_s)
    pinv = np.linalg.pinv(vehicle.allocation_matrix())
    f_max = vehicle.motor.thrust_max_n
    g = vehicle.gravity_mps2
    yaw = scenario.reference.yaw_rad
    cy, sy = math.cos(yaw), math.sin(yaw)
    n = min(int(scenario.duration_s * samples_per_s) + 1, max_samples)
    t = np.linspace(0.0, scenario.duration_s, n)
    acc = np.array([_reference_accel(scenario, float(ti)) for ti in t])
    d_f = np.array([force(float(ti)) for ti in t])
    d_g = np.array([torque(float(ti)) for ti in t])
    lo, hi, worst, worst_badness = math.inf, -math.inf, (0.0, 0.0), -math.inf
    for mass in sorted(set(scenario.mass.values_kg)):
        v = mass * (acc + np.array([0.0, 0.0, g])) - d_f
        u1 = np.linalg.norm(v, axis=1)
        nx, ny, nz = (v / u1[:, None]).T
        if np.any(nz <= 0.0):  # the thrust would have to point down (e.g. a d_F larger than the weight)
            k = int(np.argmax(nz <= 0.0))
            return AuthorityReport(min_fraction=-math.inf, max_fraction=math.inf, worst_t_s=float(t[k]),
                                   worst_mass_kg=mass)  # fmt: skip
        theta = np.arctan((nx * cy + ny * sy) / nz)  # (eq. 44)
        phi = np.arctan(np.cos(theta) * (nx * sy - ny * cy) / nz)  # (eq. 45)
        sf, cf, tt, ct = np.sin(phi), np.cos(phi), np.tan(theta), np.cos(theta)
        d0, d1, d2 = d_g.T
        tau = -np.array(
            [d0, sf * tt * d0 + cf * d1 + sf / ct * d2, cf * tt * d0 - sf * d1 + cf / ct * d2]
        )  # W⁻ᵀ·d_Γ
        fr = pinv @ np.vstack([u1, reserve * tau]) / f_max
        f_lo, f_hi = fr.min(axis=0), fr.max(axis=0)
        badness = np.maximum(-f_lo, f_hi - 1.0)
        k = int(np.argmax(badness))
        if badness[k] > worst_badness:
            worst_badness, worst = float(badness[k]), (float(t[k]), mass)
        lo, hi = min(lo, float(f_lo.min())), max(hi, float(f_hi.max()))
    return AuthorityReport(min_fraction=lo, max_fraction=hi, worst_t_s=worst[0], worst_mass_kg=worst[1])


def _corners(d: object) -> list[object]:
    if not isinstance(d, GustDisturbance):
        return [d]
    out = []
    for signs in itertools.product((-3.0, 3.0), repeat=3):
        value = tuple(m + k * s for m, k, s in zip(d.mean, signs, d.sigma, strict=True))
        out.append(ConstantDisturbance(kind="constant", value=value))  # type: ignore[arg-type]
    return out


def _gust_authority(
    vehicle: Vehicle, scenario: Scenario, *, scale: float, reserve: float, samples_per_s: float
) -> AuthorityReport:
    """The worst `authority` over the mean ± 3σ corners of the gusts, each taken as a constant."""
    dist = scenario.disturbance
    reports = []
    for f in _corners(dist.force_n):
        for g in _corners(dist.torque_nm):
            fixed = Disturbances(force_n=f, torque_nm=g, torque_scale=dist.torque_scale)  # type: ignore[arg-type]
            sc = dataclasses.replace(scenario, disturbance=fixed)
            reports.append(
                authority(vehicle, sc, torque_scale=scale, reserve=reserve, samples_per_s=samples_per_s)
            )
    lo = min(reports, key=lambda r: r.min_fraction)
    hi = max(reports, key=lambda r: r.max_fraction)
    worst = lo if -lo.min_fraction >= hi.max_fraction - 1.0 else hi
    return AuthorityReport(
        min_fraction=lo.min_fraction,
        max_fraction=hi.max_fraction,
        worst_t_s=worst.worst_t_s,
        worst_mass_kg=worst.worst_mass_kg,
    )


def max_torque_scale(
    vehicle: Vehicle, scenario: Scenario, *, reserve: float = 2.0, tol: float = 1e-3
) -> float:
    """The largest torque_scale in [0, 1] for which `authority` is feasible (bisection)."""
    if authority(vehicle, scenario, torque_scale=1.0, reserve=reserve).feasible:
        return 1.0
    lo, hi = 0.0, 1.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if authority(vehicle, scenario, torque_scale=mid, reserve=reserve).feasible:
            lo = mid
        else:
            hi = mid
    return lo
