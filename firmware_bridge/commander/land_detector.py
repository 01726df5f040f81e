"""The land detector: landed when low, slow and pushing less than the hover thrust, for a while.

The ground is the plane z = 0 of the ENU world. "Low thrust" is the commander's to judge: below
`LANDED_THRUST_FRACTION` of the hover thrust (or disarmed).
"""

from __future__ import annotations

import math

from firmware_bridge.control.protocol import Vec3

GROUND_HEIGHT_M = 0.3  # the land detector's ceiling: below this the vehicle may be on the ground
LANDED_HOLD_S = 0.5  # the land detector's conditions must hold this long
LANDED_THRUST_FRACTION = 0.8  # of the hover thrust


class LandDetector:
    """Landed when low, slow and (armed) pushing less than the hover thrust, for `LANDED_HOLD_S`.

    In the air again when higher than `GROUND_HEIGHT_M` or climbing faster than 0.3 m/s. The ground is
    known (z = 0), so a vehicle hovering above `GROUND_HEIGHT_M` is never taken for landed.
    """

    def __init__(self) -> None:
        self.landed = True
        self._since_s: float | None = None

    def reset(self, *, landed: bool) -> None:
        self.landed = landed
        self._since_s = None

    def update(self, t_s: float, pos: Vec3, vel: Vec3, *, low_thrust: bool) -> bool:
        speed_xy = math.hypot(vel[0], vel[1])
        if self.landed:
            if pos[2] > GROUND_HEIGHT_M or vel[2] > 0.3:
                self.landed, self._since_s = False, None
            return self.landed
        if pos[2] < GROUND_HEIGHT_M and abs(vel[2]) < 0.3 and speed_xy < 0.5 and low_thrust:
            if self._since_s is None:
                self._since_s = t_s
            elif t_s - self._since_s >= LANDED_HOLD_S:
                self.landed = True
        else:
            self._since_s = None
        return self.landed
