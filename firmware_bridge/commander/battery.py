"""The battery model: motor power at the steady state of eq. 8, drawn from a pack that sags under load."""

from __future__ import annotations

import math
from collections.abc import Sequence

from firmware_bridge.settings import FlightSettings
from quav_sitl.contracts.params import Motor

BATTERY_PERIOD_TICKS = 25  # `Commander.after_tick` draws on the battery every this many control ticks
BATTERY_RESISTANCE_OHM = 0.02  # internal resistance of the pack: the voltage sags under load


class Battery:
    """A simple energy model: the electrical power of each motor at the steady state of eq. 8 for its
    command, drawn from a pack whose open-circuit voltage falls linearly with the charge used."""

    def __init__(self, motor: Motor, settings: FlightSettings) -> None:
        self.motor = motor
        self.settings = settings
        self.reset()

    def reset(self) -> None:
        self.used_mah = 0.0
        self.energy_j = 0.0
        self.current_a = 0.0
        self.voltage_v = self.settings.battery_cells * self.settings.battery_v_charged

    @property
    def remaining(self) -> float:
        """State of charge in [0, 1]."""
        return max(0.0, 1.0 - self.used_mah / max(self.settings.battery_capacity_mah, 1e-9))

    def draw(self, controls: Sequence[float], dt_s: float) -> None:
        m = self.motor
        damping = m.torque_constant_nm_per_a**2 / m.resistance_ohm
        gain = m.torque_constant_nm_per_a / m.resistance_ohm
        c = m.drag_coeff_nm_per_rad2_s2
        power = 0.0
        for control in controls:
            u = min(max(control, 0.0), 1.0) * m.voltage_max_v
            # steady state of eq. 8: c·ω² + (kr²/ρ)·ω − (kr/ρ)·u = 0
            omega = (-damping + math.sqrt(damping * damping + 4.0 * c * gain * u)) / (2.0 * c)
            power += u * (u - m.torque_constant_nm_per_a * omega) / m.resistance_ohm
        s = self.settings
        open_circuit = s.battery_cells * (
            s.battery_v_empty + (s.battery_v_charged - s.battery_v_empty) * self.remaining
        )
        self.current_a = power / max(open_circuit, 1e-6)
        self.voltage_v = max(0.0, open_circuit - BATTERY_RESISTANCE_OHM * self.current_a)
        self.used_mah += self.current_a * dt_s / 3.6
        self.energy_j += power * dt_s
