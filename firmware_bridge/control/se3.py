"""The geometric tracking controller on SE(3) of Lee, Leok & McClamroch (2010) (the second baseline).

    e_x = p − p_d,  e_v = v − v_d
    f_des = m·(−k_x·e_x − k_v·e_v − k_i·∫e_x + g·e3 + a_d)           (tilt-limited)
    b3d = f_des/|f_des|, b2d = b3d × b1c/|·|, b1d = b2d × b3d,   f = f_des·R·e3
    e_R = ½·vee(R_dᵀR − RᵀR_d),  e_Ω = Ω − RᵀR_d·Ω_d
    M = J0·(−k_R·e_R − k_Ω·e_Ω − k_RI·∫e_R) + Ω × J0·Ω − J0·(Ω̂·RᵀR_d·Ω_d)

Ω_d is the reference's feed-forward from the flat outputs (Mellinger & Kumar 2011:
h_Ω = (j − (b3·j)·b3)/|a + g|, Ω_d = (−h_Ω·b2, h_Ω·b1, ψ̇_d·e3·b3)), Ω̇_d is taken as zero.
Gains are accelerations (scaled by the
nominal mass and inertia), see `quav_sitl.contracts.params.Se3Gains`; the integral terms (Goodarzi, Lee & Lee
2013) are on by default because the paper's mass steps and constant disturbances are otherwise
unmatched — set ``k_i = k_ri = 0`` for the controller as published in 2010.
"""

from __future__ import annotations

import math

from firmware_bridge.control.attitude_model import (
    attitude_error,
    attitude_from_thrust,
    clip_abs,
    cross,
    limit_tilt,
    r_times,
    rotation,
    rt_times,
    w_t_times,
)
from firmware_bridge.control.protocol import (
    ControlCommand,
    FiniteInputsGuard,
    ReferencePoint,
    VehicleState,
)
from quav_sitl.contracts.params import ControllerGains, FidelityMode, Vehicle


class GeometricSe3(FiniteInputsGuard):
    name = "se3"

    def __init__(
        self,
        *,
        gains: ControllerGains,
        vehicle: Vehicle,
        rate_hz: int,
        mode: FidelityMode = FidelityMode.PAPER,
    ) -> None:
        self.gains = gains.se3
        self.dt_s = 1.0 / rate_hz
        self.g = vehicle.gravity_mps2
        self.inertia = self.gains.nominal_inertia_kg_m2
        self.thrust_max_n = math.inf if mode == "paper" else vehicle.motor.thrust_max_n * len(vehicle.rotors)
        self.invalid_inputs = 0
        self.reset()

    def set_gains(self, gains: ControllerGains) -> None:
        """Swap in ``gains.se3`` from the next tick on without resetting: the integrators stay (clipped
        into the new bounds, a no-op when those did not change)."""
        self.gains = gains.se3
        self.inertia = self.gains.nominal_inertia_kg_m2
        for i in range(3):
            self.pos_int[i] = clip_abs(self.pos_int[i], self.gains.i_max_mps2)
            self.att_int[i] = clip_abs(self.att_int[i], self.gains.ri_max_rad_s2)

    def reset(self) -> None:
        self.last_command = ControlCommand(0.0, (0.0, 0.0, 0.0))
        self.measured_mass_kg: float | None = None  # `set_mass_estimate`, until the next reset
        self.pos_int = [0.0, 0.0, 0.0]
        self.att_int = [0.0, 0.0, 0.0]

    def set_mass_estimate(self, mass_kg: float) -> None:
        """Fly on a measured mass (a controller joining a flight in progress) instead of the gains'
        ``mass_kg``, until the next `reset`; a non-finite or non-positive mass is ignored."""
        if math.isfinite(mass_kg) and mass_kg > 0.0:
            self.measured_mass_kg = mass_kg

    def _update(self, state: VehicleState, reference: ReferencePoint) -> ControlCommand:
        gn, dt, g = self.gains, self.dt_s, self.g
        if not state.armed:
            self.reset()
            return ControlCommand(0.0, (0.0, 0.0, 0.0))
        integrate = not state.on_ground
        p, v = state.pos_enu_m, state.vel_enu_mps
        pd, vd, ad, jd = (
            reference.pos_enu_m,
            reference.vel_enu_mps,
            reference.acc_enu_mps2,
            reference.jerk_enu_mps3,
        )
        acc = []
        for i in range(3):
            ex, ev = p[i] - pd[i], v[i] - vd[i]
            if integrate:
                self.pos_int[i] = clip_abs(self.pos_int[i] + gn.k_i[i] * ex * dt, gn.i_max_mps2)
            acc.append(-gn.k_x[i] * ex - gn.k_v[i] * ev - self.pos_int[i] + ad[i])
        m = gn.mass_kg if self.measured_mass_kg is None else self.measured_mass_kg
        fx, fy, fz, saturated = limit_tilt(
            m * acc[0], m * acc[1], m * (acc[2] + g), gn.tilt_max_rad, 0.05 * m * g
        )
        phi, theta, psi = state.euler_rad
        r = rotation(phi, theta, psi)
        rd, _ = attitude_from_thrust(fx, fy, fz, reference.yaw_rad)
        f = fx * r[0][2] + fy * r[1][2] + fz * r[2][2]
        if f < 0.0:
            f, saturated = 0.0, True
        if f > self.thrust_max_n:
            f, saturated = self.thrust_max_n, True
        # Ω_d from the flat outputs (feed-forward)
        b1 = (rd[0][0], rd[1][0], rd[2][0])
        b2 = (rd[0][1], rd[1][1], rd[2][1])
        b3 = (rd[0][2], rd[1][2], rd[2][2])
        a_ref = math.sqrt(ad[0] ** 2 + ad[1] ** 2 + (ad[2] + g) ** 2)
        jb3 = jd[0] * b3[0] + jd[1] * b3[1] + jd[2] * b3[2]
        h = ((jd[0] - jb3 * b3[0]) / a_ref, (jd[1] - jb3 * b3[1]) / a_ref, (jd[2] - jb3 * b3[2]) / a_ref)
        omega_d = (
            -(h[0] * b2[0] + h[1] * b2[1] + h[2] * b2[2]),
            h[0] * b1[0] + h[1] * b1[1] + h[2] * b1[2],
            reference.yaw_rate_rad_s * b3[2],
        )
        e_r = attitude_error(r, rd)
        w = state.rates_flu_rad_s
        w_d_body = rt_times(r, r_times(rd, omega_d))  # Rᵀ·R_d·Ω_d
        ix, iy, iz = self.inertia
        inertia = (ix, iy, iz)
        alpha = []
        for i in range(3):
            e_w = w[i] - w_d_body[i]
            if integrate:
                self.att_int[i] = clip_abs(self.att_int[i] + gn.k_ri[i] * e_r[i] * dt, gn.ri_max_rad_s2)
            alpha.append(-gn.k_r[i] * e_r[i] - gn.k_w[i] * e_w - self.att_int[i])
        gyro = cross(w, (ix * w[0], iy * w[1], iz * w[2]))
        hat = cross(w, w_d_body)  # Ω̂·RᵀR_d·Ω_d
        tau = tuple(inertia[i] * alpha[i] + gyro[i] - inertia[i] * hat[i] for i in range(3))
        return ControlCommand(
            f,
            tau,  # type: ignore[arg-type]
            u2_nm=w_t_times(phi, theta, tau),  # type: ignore[arg-type]
            euler_cmd_rad=(
                math.atan2(rd[2][1], rd[2][2]),
                math.asin(max(-1.0, min(1.0, -rd[2][0]))),
                math.atan2(rd[1][0], rd[0][0]),
            ),
            thrust_saturated=saturated,
        )
