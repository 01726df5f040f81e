"""A cascaded PID in PX4's shape (the first baseline).

    position P ─▶ velocity PID (acceleration level, + feed-forward) ─▶ thrust vector
    ─▶ attitude P (on the rotation error) ─▶ body-rate PID (angular acceleration) ─▶ τ = I0·α

As in PX4's mc_pos_control / mc_att_control / mc_rate_control: the velocity setpoint is P on position
plus the trajectory's velocity, the thrust vector is m_hover·(a_sp + g·e3) with the tilt limited, the
collective thrust is its projection on the current body z, the attitude error is the geometric one
(½·vee(R_dᵀR − RᵀR_d)), the rate loop's derivative acts on the measured rate, and both integrators are
clamped and frozen while disarmed or on the ground. Gains: `quav_sitl.contracts.params.PidGains` (tuning in
README.md). No mass adaptation: the velocity integrator absorbs a wrong m_hover, slowly — that is the
baseline's honest behaviour under the paper's mass steps. A controller joining a flight in progress
flies on the mass it measured instead (`set_mass_estimate`).
"""

from __future__ import annotations

import math

from firmware_bridge.control.attitude_model import (
    Mat3,
    Vec3,
    attitude_error,
    attitude_from_thrust,
    clip_abs,
    cross,
    limit_tilt,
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

ACC_FILTER_S = 0.02  # time constant of the measured-acceleration low-pass (D term)


class CascadedPid(FiniteInputsGuard):
    name = "pid"

    def __init__(
        self,
        *,
        gains: ControllerGains,
        vehicle: Vehicle,
        rate_hz: int,
        mode: FidelityMode = FidelityMode.PAPER,
    ) -> None:
        self.gains = gains.pid
        self.dt_s = 1.0 / rate_hz
        self.g = vehicle.gravity_mps2
        self.inertia = self.gains.nominal_inertia_kg_m2
        self.thrust_max_n = (
            float("inf") if mode == "paper" else vehicle.motor.thrust_max_n * len(vehicle.rotors)
        )
        self.invalid_inputs = 0
        self.reset()

    def set_gains(self, gains: ControllerGains) -> None:
        """Swap in ``gains.pid`` from the next tick on without resetting: the integrators (clipped into
        the new anti-windup bounds, a no-op when those did not change) and the D terms' memory stay."""
        self.gains = gains.pid
        self.inertia = self.gains.nominal_inertia_kg_m2
        for i in range(3):
            self.vel_int[i] = clip_abs(self.vel_int[i], self.gains.vel_i_max_mps2)
            self.rate_int[i] = clip_abs(self.rate_int[i], self.gains.rate_i_max_rad_s2)

    def reset(self) -> None:
        self.last_command = ControlCommand(0.0, (0.0, 0.0, 0.0))
        self.measured_mass_kg: float | None = None  # `set_mass_estimate`, until the next reset
        self.vel_int = [0.0, 0.0, 0.0]
        self.rate_int = [0.0, 0.0, 0.0]
        self.prev_rate: tuple[float, float, float] | None = None
        self.prev_vel: tuple[float, float, float] | None = None
        self.acc_filt = [0.0, 0.0, 0.0]

    def set_mass_estimate(self, mass_kg: float) -> None:
        """Fly on a measured mass (a controller joining a flight in progress) instead of the gains'
        ``hover_mass_kg``, until the next `reset`; a non-finite or non-positive mass is ignored."""
        if math.isfinite(mass_kg) and mass_kg > 0.0:
            self.measured_mass_kg = mass_kg

    def _update(self, state: VehicleState, reference: ReferencePoint) -> ControlCommand:
        gn, dt = self.gains, self.dt_s
        if not state.armed:
            self.reset()
            return ControlCommand(0.0, (0.0, 0.0, 0.0))
        integrate = not state.on_ground
        p, v = state.pos_enu_m, state.vel_enu_mps
        pd, vd, ad = reference.pos_enu_m, reference.vel_enu_mps, reference.acc_enu_mps2
        prev_v = self.prev_vel if self.prev_vel is not None else v
        self.prev_vel = v
        a_lp = dt / (dt + ACC_FILTER_S)
        acc = []
        for i in range(3):
            # measured acceleration: a low-passed difference of the velocity (PX4's vel_dot)
            self.acc_filt[i] += a_lp * ((v[i] - prev_v[i]) / dt - self.acc_filt[i])
            v_sp = clip_abs(gn.pos_p[i] * (pd[i] - p[i]) + vd[i], gn.vel_max_mps[i])
            ev = v_sp - v[i]
            if integrate:
                self.vel_int[i] = clip_abs(self.vel_int[i] + gn.vel_i[i] * ev * dt, gn.vel_i_max_mps2)
            # D on the velocity error's rate: the trajectory's acceleration against the measured one
            acc.append(ad[i] + gn.vel_p[i] * ev + self.vel_int[i] + gn.vel_d[i] * (ad[i] - self.acc_filt[i]))
        m = gn.hover_mass_kg if self.measured_mass_kg is None else self.measured_mass_kg
        fx, fy, fz, saturated = limit_tilt(
            m * acc[0], m * acc[1], m * (acc[2] + self.g), gn.tilt_max_rad, 0.05 * m * self.g
        )
        phi, theta, psi = state.euler_rad
        r = rotation(phi, theta, psi)
        rd, _ = attitude_from_thrust(fx, fy, fz, reference.yaw_rad)
        u1 = fx * r[0][2] + fy * r[1][2] + fz * r[2][2]  # projection on the current body z (PX4)
        if u1 < 0.0:
            u1, saturated = 0.0, True
        if u1 > self.thrust_max_n:
            u1, saturated = self.thrust_max_n, True
        e_r = attitude_error(r, rd)
        yaw_ff = rt_times(r, (0.0, 0.0, reference.yaw_rate_rad_s))
        w = state.rates_flu_rad_s
        prev = self.prev_rate if self.prev_rate is not None else w
        self.prev_rate = w
        alpha = []
        for i in range(3):
            w_sp = clip_abs(-gn.att_p[i] * e_r[i] + yaw_ff[i], gn.rate_max_rad_s[i])
            ew = w_sp - w[i]
            if integrate:
                self.rate_int[i] = clip_abs(self.rate_int[i] + gn.rate_i[i] * ew * dt, gn.rate_i_max_rad_s2)
            alpha.append(gn.rate_p[i] * ew + self.rate_int[i] - gn.rate_d[i] * (w[i] - prev[i]) / dt)
        ix, iy, iz = self.inertia
        gyro = cross(w, (ix * w[0], iy * w[1], iz * w[2]))
        tau = (ix * alpha[0] + gyro[0], iy * alpha[1] + gyro[1], iz * alpha[2] + gyro[2])
        return ControlCommand(
            u1,
            tau,
            u2_nm=w_t_times(phi, theta, tau),
            euler_cmd_rad=_euler_of(rd),
            thrust_saturated=saturated,
        )


def _euler_of(r: Mat3) -> Vec3:
    return (
        math.atan2(r[2][1], r[2][2]),
        math.asin(max(-1.0, min(1.0, -r[2][0]))),
        math.atan2(r[1][0], r[0][0]),
    )
