"""Joining a run in flight (docs/design.md §5): the thrust hold, the mass it measures, the take-over.

A controller whose first HIL_SENSOR lacks the reset bit has joined a run in progress (`FlightSoftware`
decides that). Until its estimator has a fix, and for at least JOIN_HOLD_S, it holds the nominal hover
thrust if the barometer says the vehicle is airborne and records the specific force that produces
(`JoinInFlight.hold_tick`); on the ground the motors stay off. Then it takes over (`JoinInFlight.take_over`):
the mass the hold measured seeds the controller's mass estimate, and the commander holds where the
vehicle is (AUTO.LOITER, armed) if it is airborne, or waits on the ground, disarmed. For JOIN_SETTLE_S
after the take-over the hold point follows the estimate (`JoinInFlight.follow`): the vehicle holds still
(zero velocity) while its fresh estimate settles, and the point it then keeps is that settled estimate,
not the first fix's (GPS noise 0.3 m horizontal and 0.6 m vertical per fix, as PX4 waits for EKF2).
"""

from __future__ import annotations

import math
from typing import Any

from firmware_bridge.commander import Hold

AIRBORNE_HEIGHT_M = 0.3  # above this (or moving faster than AIRBORNE_SPEED_MPS) a joining controller holds
AIRBORNE_SPEED_MPS = 0.5
# A controller that joins in flight first holds a known thrust this long (about four motor time
# constants) and measures the vehicle's mass from the specific force it produces: its mass estimate
# must not start from the configured take-off mass after a payload change (a vehicle that dropped
# from 3.5 to 0.9 kg was lost within 2 s when it did).
JOIN_HOLD_S = 0.1
JOIN_MEASURE_S = 0.04  # the hold's last part, once the rotors have settled, is what is averaged
JOIN_SETTLE_S = 2.0  # after the take-over, the hold point follows the estimate this long (20 GPS fixes)


def airborne_by_baro(imu: Any, home: Any) -> bool:
    """Whether the barometer puts the vehicle more than AIRBORNE_HEIGHT_M above ``home``."""
    return bool(imu.pressure_alt - home.alt_m > AIRBORNE_HEIGHT_M)


class JoinInFlight:
    """One connection's thrust hold: (thrust held N, specific force m/s²) per tick, and what it shows."""

    def __init__(self, dt_s: float) -> None:
        self.dt_s = dt_s
        self.hold: list[tuple[float, float]] = []
        self.settling = 0  # ticks left in which the take-over's hold point follows the estimate
        self._hold_ref: Any = None  # the Hold the take-over placed (a ground station's mode ends settling)

    def reset(self) -> None:
        self.hold.clear()
        self.settling = 0
        self._hold_ref = None

    def follow(self, est: Any, commander: Any) -> None:
        """One settling tick: the take-over's hold point is where the estimate now puts the vehicle."""
        self.settling -= 1
        if commander.reference is not self._hold_ref or not commander.armed:
            self.settling = 0  # the mode changed (a ground station, a failsafe): nothing to follow
            return
        self._hold_ref = Hold(est.pos_enu_m, self._hold_ref.yaw_rad)
        commander.reference = self._hold_ref

    def holding(self, imu: Any, home: Any) -> bool:
        """Whether a joining controller is still in its thrust hold (airborne, shorter than JOIN_HOLD_S)."""
        return airborne_by_baro(imu, home) and len(self.hold) < round(JOIN_HOLD_S / self.dt_s)

    def hold_tick(
        self, imu: Any, home: Any, allocator: Any, hover_thrust_n: float, n_motors: int
    ) -> tuple[tuple[float, ...], bool]:
        """A tick before the estimator has its first GPS fix (at most one GPS period) and for at least
        JOIN_HOLD_S: if the barometer says airborne, the controls of the nominal hover thrust, the
        specific force they produce recorded (`measured_mass_kg`); on the ground, motors off.
        Returns (controls, armed)."""
        airborne = airborne_by_baro(imu, home)
        controls = (0.0,) * n_motors
        if airborne:
            allocation = allocator.allocate(hover_thrust_n, (0.0, 0.0, 0.0))
            controls = allocation.controls
            self.hold.append((allocation.wrench[0], -imu.zacc))  # FRD: thrust is along -z
        return controls, airborne

    def measured_mass_kg(self) -> float | None:
        """The mass the thrust hold shows: thrust / specific force over the hold's last JOIN_MEASURE_S
        (Newton along the thrust axis, drag neglected); None without a settled hold."""
        n = max(1, round(JOIN_MEASURE_S / self.dt_s))
        hold = self.hold
        # each tick's IMU answers the thrust commanded one tick earlier: pair force k with thrust k-1
        pairs = [(hold[k - 1][0], hold[k][1]) for k in range(1, len(hold))]
        if len(pairs) < n + 1:
            return None
        thrust = sum(t for t, _ in pairs[-n:]) / n
        force = sum(f for _, f in pairs[-n:]) / n
        if not (math.isfinite(thrust) and math.isfinite(force)) or force < 1.0:  # falling, not held
            return None
        return thrust / force

    def take_over(self, est: Any, controller: Any, commander: Any) -> float | None:
        """docs/design.md §5: a controller started mid-run holds where the vehicle is if it is airborne,
        with its mass estimate (the SMC's m̂) from the thrust hold rather than the configured take-off
        mass. Returns the mass the hold measured (None: nothing measured, the controller's own kept)."""
        controller.reset()
        mass_kg = self.measured_mass_kg()
        self.hold.clear()
        set_mass = getattr(controller, "set_mass_estimate", None)
        if mass_kg is not None and set_mass is not None:
            set_mass(mass_kg)
        v = est.vel_enu_mps
        airborne = est.pos_enu_m[2] > AIRBORNE_HEIGHT_M or math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2) > (
            AIRBORNE_SPEED_MPS
        )
        commander.join(est.pos_enu_m, est.euler_rad[2], airborne=airborne)
        if airborne:
            self._hold_ref = commander.reference
            self.settling = round(JOIN_SETTLE_S / self.dt_s)
        return mass_kg
