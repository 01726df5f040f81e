"""The commander's flight modes (PX4's custom-mode names) and the landed state it reports.

Modes are PX4's (docs/design.md §5): AUTO.LOITER (hold where the mode began), AUTO.TAKEOFF (a vertical climb
at MPC_TKO_SPEED to the take-off height, then hold), AUTO.LAND (a descent at MPC_LAND_SPEED to the
ground; the land detector ends it), AUTO.RTL (climb to RTL_RETURN_ALT, fly home at MPC_XY_CRUISE, land),
AUTO.MISSION (the scenario's own trajectory, or an uploaded mission flown on the smooth minimum-jerk
waypoint trajectory), OFFBOARD (external setpoints, followed at bounded speed and acceleration).
"""

from __future__ import annotations

import enum

MODE_LOITER = "AUTO.LOITER"
MODE_TAKEOFF = "AUTO.TAKEOFF"
MODE_LAND = "AUTO.LAND"
MODE_RTL = "AUTO.RTL"
MODE_MISSION = "AUTO.MISSION"
MODE_OFFBOARD = "OFFBOARD"
MODES = (MODE_LOITER, MODE_TAKEOFF, MODE_LAND, MODE_RTL, MODE_MISSION, MODE_OFFBOARD)


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE, as EXTENDED_SYS_STATE reports it."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4
