"""The seed paper's dual-loop adaptive sliding-mode controller (eqs. 20–53, 59), in scalar Python.

Outer loop (`PositionLoop`): position error and sliding surface σ1 (eqs. 20–22), virtual control
U_p = m̂·Ū_p − d̂_F (eqs. 23–24), adaptive laws for d̂_F and m̂ (eq. 26) with the projection of eqs.
34–35 read as docs/design.md §3 item 7 says (m̂ ∈ [m_min, m_max] with m_min > 0; d̂_F boxed; adaptation
frozen while disarmed, on the ground or saturated), then θ_d, φ_d and U1 (eqs. 44–46, with the row
vectors and ψ_d of docs/design.md §3 item 8), U_z kept positive and the commanded tilt limited.

Inner loop (`AttitudeLoop`): Θ_e, Θ̇_r, σ2 (eqs. 50–52) with ψ wrapped, and
U2 = J0·Θ̈_r + C0·Θ̇ − c2·σ2 − η2·sat(σ2/Φ) (eq. 53), with J0, C0 built from the controller's own
nominal inertia. φ̇_d, φ̈_d, θ̇_d, θ̈_d come from the differentiator of eq. 59; ψ_d and its derivatives
from the trajectory. The body torque is τ = W⁻ᵀ·U2 (docs/design.md §3 item 2).

``gains.smc.attitude_gain_scaling = "inertia"`` (realistic mode) multiplies c2 and η2 by J0, so that
they are rates (s⁻¹) independent of the airframe: U2 = J0·(Θ̈_r − c2·σ2 − η2·sat(σ2/Φ)) + C0·Θ̇.

What the paper's proof leaves open (docs/design.md §3 item 14; not "fixed" here): eq. 30 should read
+c1·σ1; eq. 55 drops ½·σ2ᵀ·J̇0·σ2, which the C0·Θ̇ term of eq. 53 does not cancel; eq. 56 needs
η2 ≥ ‖d1‖, but the paper's η2 = 0.25 is below ‖dΓ‖ ≈ 0.6–0.9 N·m — the attitude loop rejects dΓ
through its high gain c2 (and the boundary layer), not through the switching term.
"""

from __future__ import annotations

import math

from firmware_bridge.control.attitude_model import c_times_rate, j_times, w_inv_t_times, wrap_pi
from firmware_bridge.control.differentiator import FiniteTimeDifferentiator
from firmware_bridge.control.protocol import (
    ControlCommand,
    FiniteInputsGuard,
    ReferencePoint,
    Vec3,
    VehicleState,
)
from quav_sitl.contracts.params import ControllerGains, FidelityMode, SmcGains, Vehicle


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _sat(x: float) -> float:
    return -1.0 if x < -1.0 else 1.0 if x > 1.0 else x


def project_mass(m_hat: float, rate: float, m_min: float, m_max: float) -> float:
    """Proj of eqs. 34–35 with the lower bound m_min > 0 (docs/design.md §3 item 7): no growth at the top,
    no shrinking at the bottom."""
    if (m_hat >= m_max and rate > 0.0) or (m_hat <= m_min and rate < 0.0):
        return 0.0
    return rate


def project_box(value: float, rate: float, bound: float) -> float:
    """The same discontinuous projection for one component of d̂_F on [−bound, bound]."""
    if (value >= bound and rate > 0.0) or (value <= -bound and rate < 0.0):
        return 0.0
    return rate


class PositionLoop:
    """The outer loop (eqs. 20–26, 34–35, 44–46). State: m̂ and d̂_F."""

    def __init__(self, gains: SmcGains, *, gravity_mps2: float, dt_s: float, thrust_max_n: float) -> None:
        self.g = gravity_mps2
        self.dt_s = dt_s
        self.thrust_max_n = thrust_max_n
        self._derive(gains)
        self.reset()

    def _derive(self, gains: SmcGains) -> None:
        """Everything the loop takes from its gains (the constructor and `set_gains` share it)."""
        self.gains = gains
        self.tan_tilt_max = math.tan(gains.tilt_max_rad)
        self.u_z_min_n = 0.05 * gains.mass_min_kg * self.g  # "U_z kept positive"

    def set_gains(self, gains: SmcGains) -> None:
        """New gains from the next tick on, keeping m̂ and d̂_F. They are clipped into the new bounds
        [m_min, m_max] and ±d_hat_max_n (the invariant of the projection), a no-op when those did not
        change."""
        self._derive(gains)
        self.m_hat = _clip(self.m_hat, gains.mass_min_kg, gains.mass_max_kg)
        dh = self.d_hat
        for i, bound in enumerate(gains.d_hat_max_n):
            dh[i] = _clip(dh[i], -bound, bound)

    def reset(self) -> None:
        self.m_hat = self.gains.mass_hat_initial_kg
        self.d_hat = [0.0, 0.0, 0.0]

    def update(
        self, pos: Vec3, vel: Vec3, ref: ReferencePoint, *, adapt: bool
    ) -> tuple[float, float, float, bool, Vec3, Vec3]:
        """Return (U1, φ_d, θ_d, saturated, σ1, U_p) and advance the adaptive laws by one tick."""
        gn = self.gains
        l1 = gn.lambda1
        c1 = gn.c1
        pd, vd, ad = ref.pos_enu_m, ref.vel_enu_mps, ref.acc_enu_mps2
        # (eq. 20): e_p = P − P_d, and its rate
        ex, ey, ez = pos[0] - pd[0], pos[1] - pd[1], pos[2] - pd[2]
        dex, dey, dez = vel[0] - vd[0], vel[1] - vd[1], vel[2] - vd[2]
        # (eq. 22): σ1 = ė_p + λ1·e_p
        s1x, s1y, s1z = dex + l1[0] * ex, dey + l1[1] * ey, dez + l1[2] * ez
        # (eq. 24): Ū_p = g·e3 + P̈_d − c1·σ1 − λ1·ė_p
        ubx = ad[0] - c1 * s1x - l1[0] * dex
        uby = ad[1] - c1 * s1y - l1[1] * dey
        ubz = self.g + ad[2] - c1 * s1z - l1[2] * dez
        # (eq. 23): U_p = m̂·Ū_p − d̂_F
        m_hat = self.m_hat
        dh = self.d_hat
        ux = m_hat * ubx - dh[0]
        uy = m_hat * uby - dh[1]
        uz = m_hat * ubz - dh[2]
        saturated = False
        if uz < self.u_z_min_n:  # U_z kept positive: eqs. 44–46 divide by it
            uz = self.u_z_min_n
            saturated = True
        h = math.hypot(ux, uy)
        h_max = uz * self.tan_tilt_max
        if h > h_max:  # commanded tilt limited, U_z kept
            k = h_max / h
            ux *= k
            uy *= k
            saturated = True
        norm = math.sqrt(ux * ux + uy * uy + uz * uz)
        if norm > self.thrust_max_n:  # thrust ceiling (realistic mode): keep the direction
            k = self.thrust_max_n / norm
            ux *= k
            uy *= k
            uz *= k
            saturated = True
        psi_d = ref.yaw_rad
        cpsi, spsi = math.cos(psi_d), math.sin(psi_d)
        theta_d = math.atan((ux * cpsi + uy * spsi) / uz)  # (eq. 44)
        phi_d = math.atan(math.cos(theta_d) * (ux * spsi - uy * cpsi) / uz)  # (eq. 45)
        u1 = uz / (math.cos(phi_d) * math.cos(theta_d))  # (eq. 46)
        if adapt and not saturated:
            dt = self.dt_s
            # (eq. 26) with the projection of eqs. 34–35 (docs/design.md §3 item 7)
            g1 = gn.gamma1
            bx, by, bz = gn.d_hat_max_n
            dh[0] = _clip(dh[0] + dt * project_box(dh[0], g1 * s1x, bx), -bx, bx)
            dh[1] = _clip(dh[1] + dt * project_box(dh[1], g1 * s1y, by), -by, by)
            dh[2] = _clip(dh[2] + dt * project_box(dh[2], g1 * s1z, bz), -bz, bz)
            m_rate = -gn.gamma2 * (s1x * ubx + s1y * uby + s1z * ubz)
            self.m_hat = _clip(
                m_hat + dt * project_mass(m_hat, m_rate, gn.mass_min_kg, gn.mass_max_kg),
                gn.mass_min_kg,
                gn.mass_max_kg,
            )
        return u1, phi_d, theta_d, saturated, (s1x, s1y, s1z), (ux, uy, uz)


class AttitudeLoop:
    """The inner loop (eqs. 50–53) with the differentiators of eq. 59 on φ_d and θ_d."""

    def __init__(self, gains: SmcGains, *, dt_s: float) -> None:
        self.dt_s = dt_s
        self.diff_phi = FiniteTimeDifferentiator(eps_s=gains.differentiator_eps_s)
        self.diff_theta = FiniteTimeDifferentiator(eps_s=gains.differentiator_eps_s)
        self.set_gains(gains)

    def set_gains(self, gains: SmcGains) -> None:
        """New gains from the next tick on; the differentiators keep their state (only ε changes)."""
        self.gains = gains
        self.inertia = gains.nominal_inertia_kg_m2
        self.scale_by_inertia = gains.attitude_gain_scaling == "inertia"
        self.diff_phi.eps_s = gains.differentiator_eps_s  # validated > 0 by SmcGains
        self.diff_theta.eps_s = gains.differentiator_eps_s

    def reset(self) -> None:
        self.diff_phi.reset()
        self.diff_theta.reset()

    def update(
        self, euler: Vec3, euler_rate: Vec3, phi_d: float, theta_d: float, ref: ReferencePoint
    ) -> tuple[Vec3, Vec3, Vec3]:
        """Return (τ_body, U2, σ2)."""
        gn = self.gains
        dt = self.dt_s
        _, dphi_d, ddphi_d = self.diff_phi.update(phi_d, dt)  # (eq. 59)
        _, dtheta_d, ddtheta_d = self.diff_theta.update(theta_d, dt)  # (eq. 59)
        phi, theta, psi = euler
        dphi, dtheta, dpsi = euler_rate
        l2 = gn.lambda2
        # (eq. 50) (ψ wrapped: docs/design.md §3 item 8)
        e1, e2, e3 = phi - phi_d, theta - theta_d, wrap_pi(psi - ref.yaw_rad)
        de1, de2, de3 = dphi - dphi_d, dtheta - dtheta_d, dpsi - ref.yaw_rate_rad_s
        # (eq. 52): σ2 = Θ̇_e + λ2·Θ_e
        s1, s2, s3 = de1 + l2[0] * e1, de2 + l2[1] * e2, de3 + l2[2] * e3
        # (eq. 51) differentiated: Θ̈_r = Θ̈_d − λ2·Θ̇_e
        ar = (ddphi_d - l2[0] * de1, ddtheta_d - l2[1] * de2, ref.yaw_acc_rad_s2 - l2[2] * de3)
        c2, eta, inv_phi = gn.c2, gn.eta2, 1.0 / gn.boundary_layer
        # (eq. 53) with sat(σ2/Φ) for sgn(σ2)
        f1 = -c2 * s1 - eta * _sat(s1 * inv_phi)
        f2 = -c2 * s2 - eta * _sat(s2 * inv_phi)
        f3 = -c2 * s3 - eta * _sat(s3 * inv_phi)
        cq = c_times_rate(phi, theta, dphi, dtheta, dpsi, self.inertia)
        if self.scale_by_inertia:
            ja = j_times(phi, theta, self.inertia, (ar[0] + f1, ar[1] + f2, ar[2] + f3))
            u2 = (ja[0] + cq[0], ja[1] + cq[1], ja[2] + cq[2])
        else:
            ja = j_times(phi, theta, self.inertia, ar)
            u2 = (ja[0] + cq[0] + f1, ja[1] + cq[1] + f2, ja[2] + cq[2] + f3)
        return w_inv_t_times(phi, theta, u2), u2, (s1, s2, s3)


class SlidingModeController(FiniteInputsGuard):
    """The dual-loop adaptive SMC behind the `Controller` Protocol."""

    name = "smc"

    def __init__(
        self,
        *,
        gains: ControllerGains,
        vehicle: Vehicle,
        rate_hz: int,
        mode: FidelityMode = FidelityMode.PAPER,
    ) -> None:
        self.gains = gains.smc
        self.dt_s = 1.0 / rate_hz
        # paper mode: ideal wrench, no ceiling; realistic: what the rotors can give
        thrust_max = math.inf if mode == "paper" else vehicle.motor.thrust_max_n * len(vehicle.rotors)
        self.position = PositionLoop(
            self.gains, gravity_mps2=vehicle.gravity_mps2, dt_s=self.dt_s, thrust_max_n=thrust_max
        )
        self.attitude = AttitudeLoop(self.gains, dt_s=self.dt_s)
        self.invalid_inputs = 0
        self.last_command = ControlCommand(0.0, (0.0, 0.0, 0.0))

    def set_gains(self, gains: ControllerGains) -> None:
        """Swap in ``gains.smc`` from the next tick on without resetting: m̂, d̂_F (clipped into the new
        bounds) and the differentiators' state are kept (the ground station's PARAM_SET)."""
        self.gains = gains.smc
        self.position.set_gains(gains.smc)
        self.attitude.set_gains(gains.smc)

    def reset(self) -> None:
        self.position.reset()
        self.attitude.reset()
        self.last_command = ControlCommand(0.0, (0.0, 0.0, 0.0))

    def set_mass_estimate(self, mass_kg: float) -> None:
        """Start m̂ from a measured mass (a controller joining a flight in progress) instead of
        ``mass_hat_initial_kg``; projected into [mass_min_kg, mass_max_kg] as eq. 34 keeps it."""
        gn = self.position.gains
        if math.isfinite(mass_kg):
            self.position.m_hat = _clip(mass_kg, gn.mass_min_kg, gn.mass_max_kg)

    def _update(self, state: VehicleState, reference: ReferencePoint) -> ControlCommand:
        if not state.armed:
            self.attitude.reset()
            return ControlCommand(
                0.0, (0.0, 0.0, 0.0), mass_hat_kg=self.position.m_hat, d_hat_f_n=tuple(self.position.d_hat)
            )
        u1, phi_d, theta_d, saturated, s1, _ = self.position.update(
            state.pos_enu_m, state.vel_enu_mps, reference, adapt=not state.on_ground
        )
        tau, u2, s2 = self.attitude.update(state.euler_rad, state.euler_rate_rad_s, phi_d, theta_d, reference)
        dh = self.position.d_hat
        return ControlCommand(
            u1,
            tau,
            u2_nm=u2,
            euler_cmd_rad=(phi_d, theta_d, reference.yaw_rad),
            mass_hat_kg=self.position.m_hat,
            d_hat_f_n=(dh[0], dh[1], dh[2]),
            sigma1=s1,
            sigma2=s2,
            thrust_saturated=saturated,
        )
