"""The firmware's control step of one tick: commander, reference, controller, allocation.

`ControlStep.step` takes the tick's state estimate: the commander steps its flight state machine on it,
the reference is sampled, the controller (or, armed on the ground with nothing to climb to, the idle
thrust) makes the command and the allocation turns it into rotor controls (zero when disarmed).
"""

from __future__ import annotations

import math
from typing import Any

from firmware_bridge.commander import Commander
from firmware_bridge.control.allocation import Allocator
from firmware_bridge.control.protocol import ControlCommand, ReferencePoint, VehicleState
from quav_sitl.lockstep import tick_profile


class ControlStep:
    """The commander, the controller and the allocation of one vehicle, stepped once per control tick."""

    def __init__(
        self, commander: Commander, controller: Any, allocator: Allocator, *, n_motors: int, dt_s: float,
        profile: tick_profile.TickProfile | Any = tick_profile.OFF,
    ) -> None:  # fmt: skip
        self.commander = commander
        self.controller = controller
        self.allocator = allocator
        self.n_motors = n_motors
        self.dt_s = dt_s
        self.idle = False  # the controller rests while the motors idle
        self.profile = profile

    def step(
        self, t_s: float, est: Any, last: ControlCommand | None
    ) -> tuple[VehicleState, ReferencePoint, ControlCommand, Any, tuple[float, ...]]:
        """``est``: the tick's state estimate; ``last``: the last tick's command (None: none yet).
        Returns (state, reference, command, allocation, controls)."""
        cmdr = self.commander
        u1, m_hat = (0.0, math.nan) if last is None else (last.u1_n, last.mass_hat_kg)
        cmdr.step(t_s, est.pos_enu_m, est.vel_enu_mps, est.euler_rad[2], u1_n=u1, mass_hat_kg=m_hat)
        armed = cmdr.armed
        state = VehicleState(
            t_s, est.pos_enu_m, est.vel_enu_mps, est.euler_rad, est.euler_rate_rad_s, est.omega_body_rad_s,
            armed=armed, on_ground=cmdr.landed or not armed,
        )  # fmt: skip
        ref = cmdr.reference.sample(t_s)
        cmdr.last_reference = ref
        prof = self.profile
        prof.lap("commander")
        if cmdr.idle:  # armed on the ground, nothing to climb to: motors idle, the controller rests
            if not self.idle:
                self.controller.reset()
                self.idle = True
            cmd = ControlCommand(cmdr.idle_thrust_n(), (0.0, 0.0, 0.0))
        else:
            self.idle = False
            cmd = self.controller.update(state, ref)
        prof.lap("controller")
        allocation = self.allocator.allocate(cmd.u1_n, cmd.torque_flu_nm)
        controls = allocation.controls if armed else (0.0,) * self.n_motors
        prof.lap("allocation")
        cmdr.after_tick(controls, self.dt_s)
        prof.lap("commander")
        return state, ref, cmd, allocation, controls
