"""Control allocation: a wrench [U1, τx, τy, τz] to motor commands in [0, 1] (realistic mode).

Inverse mixing from the rotor geometry (`Vehicle.allocation_matrix`, eqs. 10–11 generalised; its
Moore–Penrose inverse), with strict priority saturation:

1. the collective thrust U1, clipped into what the rotors can give together;
2. roll and pitch torque, scaled down (direction kept) until every rotor thrust fits;
3. yaw torque, scaled down last — yaw authority is the weakest (κ = c/b ≈ 0.03 m against l = 0.5 m)
   and the first to give way, as in PX4's mixer.

Rotor thrusts become commands by inverting the motor model's steady state: ω = √(F/b) (eq. 9), then
the voltage u = kr·ω + (ρ/kr)·c·ω² that holds ω in eq. 8 (``command = "voltage"``: control = u/u_max)
or control = ω/ω_max (``command = "speed"``). ``controls[i]`` drives rotor ``motor_order[i]``.
Scalar Python: n is small and this runs every control tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_bridge.control import compiled
from firmware_bridge.control.allocation_kernel import output_array, pack
from firmware_bridge.control.protocol import Vec3
from quav_sitl.contracts.params import Vehicle


@dataclass(frozen=True, slots=True)
class Allocation:
    """The result of one allocation. ``thrusts_n`` is indexed as `Vehicle.rotors`."""

    controls: tuple[float, ...]
    thrusts_n: tuple[float, ...]
    wrench: tuple[float, float, float, float]  # what the thrusts produce: U1, τx, τy, τz
    thrust_saturated: bool
    roll_pitch_saturated: bool
    yaw_saturated: bool

    @property
    def saturated(self) -> bool:
        return self.thrust_saturated or self.roll_pitch_saturated or self.yaw_saturated


def _max_scale(base: list[float], direction: list[float], lo: float, hi: float) -> float:
    """The largest k in [0, 1] with lo ≤ base + k·direction ≤ hi componentwise (base inside)."""
    k = 1.0
    for i in range(len(base)):
        d = direction[i]
        if d > 1e-15:
            k = min(k, (hi - base[i]) / d)
        elif d < -1e-15:
            k = min(k, (lo - base[i]) / d)
    return max(0.0, k)


class Allocator:
    """Inverse mixing with priority saturation for one vehicle."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        a = vehicle.allocation_matrix()
        self.matrix = a
        pinv = vehicle.allocation_inverse()  # not np.linalg.pinv: its last bits depend on the CPU
        self.n = a.shape[1]
        self.m_t = [row[0] for row in pinv]
        self.m_x = [row[1] for row in pinv]
        self.m_y = [row[2] for row in pinv]
        self.m_z = [row[3] for row in pinv]
        self.rows = [[float(v) for v in row] for row in a]
        motor = vehicle.motor
        self.b = motor.thrust_coeff_n_per_rad2_s2
        self.c = motor.drag_coeff_nm_per_rad2_s2
        self.kr = motor.torque_constant_nm_per_a
        self.rho = motor.resistance_ohm
        self.u_max = motor.voltage_max_v
        self.w_min, self.w_max = motor.speed_min_rad_s, motor.speed_max_rad_s
        self.f_min = self.b * self.w_min**2
        self.f_max = self.b * self.w_max**2
        self.by_voltage = vehicle.actuators.command == "voltage"
        self.order = vehicle.actuators.motor_order
        # U1 range for which the thrust-only distribution fits
        t_hi = min(self.f_max / m for m in self.m_t if m > 0)
        t_lo = max((self.f_min / m for m in self.m_t if m > 0), default=0.0)
        self.thrust_range_n = (t_lo, t_hi)
        self._packed = pack(self)  # for the compiled allocation (`allocation_kernel`)
        self._out = output_array(self.n)

    def control_for_thrust(self, thrust_n: float) -> float:
        """Invert the motor steady state: the control in [0, 1] that holds a rotor thrust."""
        w = math.sqrt(max(thrust_n, 0.0) / self.b)  # (eq. 9)
        if self.by_voltage:
            u = self.kr * w + self.rho / self.kr * self.c * w * w  # (eq. 8), ω̇ = 0
            return min(max(u / self.u_max, 0.0), 1.0)
        return min(max(w / self.w_max, 0.0), 1.0)

    def allocate(self, thrust_n: float, torque_flu_nm: Vec3) -> Allocation:
        """`allocate_reference`, compiled (`allocation_kernel`, once `compiled.ensure_compiled` has run),
        else `allocate_python`: bit for bit the same (tests/test_control_allocation.py)."""
        kernel = compiled.allocation
        if kernel is None:
            return self.allocate_python(thrust_n, torque_flu_nm)
        tx, ty, tz = torque_flu_nm
        out, n = self._out, self.n
        thrust_sat, k_rp, k_y = kernel(float(thrust_n), float(tx), float(ty), float(tz), self._packed, out)
        v = out.tolist()
        return Allocation(
            controls=tuple(v[:n]),
            thrusts_n=tuple(v[n : 2 * n]),
            wrench=(v[2 * n], v[2 * n + 1], v[2 * n + 2], v[2 * n + 3]),
            thrust_saturated=thrust_sat,
            roll_pitch_saturated=k_rp < 1.0 - 1e-12,
            yaw_saturated=k_y < 1.0 - 1e-12,
        )

    def allocate_python(self, thrust_n: float, torque_flu_nm: Vec3) -> Allocation:
        """`allocate_reference` with its generators and helper calls unrolled into index loops: the same
        operations in the same order (bit for bit, tests/test_control_allocation.py), twice as fast."""
        lo, hi = self.f_min, self.f_max
        t_lo, t_hi = self.thrust_range_n
        isfinite = math.isfinite
        u1 = thrust_n if isfinite(thrust_n) else 0.0
        thrust_sat = not t_lo <= u1 <= t_hi
        u1 = min(max(u1, t_lo), t_hi)
        tx, ty, tz = torque_flu_nm
        tx = tx if isfinite(tx) else 0.0
        ty = ty if isfinite(ty) else 0.0
        tz = tz if isfinite(tz) else 0.0
        n, m_t, m_x, m_y, m_z = self.n, self.m_t, self.m_x, self.m_y, self.m_z
        idx = range(n)
        forces = [m_t[i] * u1 for i in idx]
        rp = [m_x[i] * tx + m_y[i] * ty for i in idx]
        k_rp = _max_scale(forces, rp, lo, hi)
        forces = [forces[i] + k_rp * rp[i] for i in idx]
        yaw = [m_z[i] * tz for i in idx]
        k_y = _max_scale(forces, yaw, lo, hi)
        for i in idx:
            f = forces[i] + k_y * yaw[i]
            forces[i] = hi if f > hi else (lo if f < lo else f)
        wrench = []
        for r in self.rows:
            acc = 0
            for i in idx:
                acc = acc + r[i] * forces[i]
            wrench.append(acc)
        sqrt, b, order = math.sqrt, self.b, self.order
        controls = []
        if self.by_voltage:
            kr, coef, u_max = self.kr, self.rho / self.kr * self.c, self.u_max
            for i in idx:
                f = forces[order[i]]
                w = sqrt((f if f > 0.0 else 0.0) / b)  # (eq. 9)
                u = (kr * w + coef * w * w) / u_max  # (eq. 8), ω̇ = 0
                controls.append(1.0 if u > 1.0 else (0.0 if u < 0.0 else u))
        else:
            w_max = self.w_max
            for i in idx:
                f = forces[order[i]]
                u = sqrt((f if f > 0.0 else 0.0) / b) / w_max
                controls.append(1.0 if u > 1.0 else (0.0 if u < 0.0 else u))
        return Allocation(
            controls=tuple(controls),
            thrusts_n=tuple(forces),
            wrench=tuple(wrench),  # type: ignore[arg-type]
            thrust_saturated=thrust_sat,
            roll_pitch_saturated=k_rp < 1.0 - 1e-12,
            yaw_saturated=k_y < 1.0 - 1e-12,
        )

    def allocate_reference(self, thrust_n: float, torque_flu_nm: Vec3) -> Allocation:
        """The plain statement of the allocation (the slow reference `allocate` is tested against)."""
        lo, hi = self.f_min, self.f_max
        t_lo, t_hi = self.thrust_range_n
        u1 = thrust_n if math.isfinite(thrust_n) else 0.0
        thrust_sat = not t_lo <= u1 <= t_hi
        u1 = min(max(u1, t_lo), t_hi)
        tx, ty, tz = (v if math.isfinite(v) else 0.0 for v in torque_flu_nm)
        forces = [m * u1 for m in self.m_t]
        rp = [mx * tx + my * ty for mx, my in zip(self.m_x, self.m_y, strict=True)]
        k_rp = _max_scale(forces, rp, lo, hi)
        forces = [f + k_rp * d for f, d in zip(forces, rp, strict=True)]
        yaw = [m * tz for m in self.m_z]
        k_y = _max_scale(forces, yaw, lo, hi)
        forces = [min(max(f + k_y * d, lo), hi) for f, d in zip(forces, yaw, strict=True)]
        rows = self.rows
        wrench = tuple(sum(r[i] * forces[i] for i in range(self.n)) for r in rows)
        controls = tuple(self.control_for_thrust(forces[self.order[i]]) for i in range(self.n))
        return Allocation(
            controls=controls,
            thrusts_n=tuple(forces),
            wrench=wrench,  # type: ignore[arg-type]
            thrust_saturated=thrust_sat,
            roll_pitch_saturated=k_rp < 1.0 - 1e-12,
            yaw_saturated=k_y < 1.0 - 1e-12,
        )
