"""The commander: arming, flight modes, navigation plans, the land detector and the battery model.

Pure flight logic in sim time, no I/O: `FlightSoftware` calls `Commander.step` once per control tick and
samples `Commander.reference`; a ground station (``firmware_bridge.gcs``) or a Python script calls the
request methods (`arm`, `takeoff`, `land`, `return_to_launch`, `hold`, `start_mission`, `offboard`, …)
between ticks. A request is checked at once against the last tick's state (the `Outcome` says whether it
is accepted and, if not, why, for the COMMAND_ACK and a STATUSTEXT) and takes effect on the next tick,
which plans it from that tick's sim time and estimate.

Modes are PX4's (docs/design.md §5); plans are legs of `firmware_bridge.trajectories` trajectories laid
end to end in sim time. One module a job, each importing only those above it in this list:

- `modes`: the mode names (PX4's custom modes), `MODES`, `LandedState`.
- `land_detector`: `LandDetector` and its thresholds.
- `battery`: `Battery`, the energy model (eq. 8).
- `plans`: mission items (`Waypoint`, ``NAV_*``), `Hold`, offboard `Setpoint` / `SetpointFollower`,
  `Plan` and the plans of AUTO.TAKEOFF, AUTO.LAND, AUTO.RTL and AUTO.MISSION.
- `requests`: `Outcome` and `CommanderRequests`, the request methods and their checks.
- `core`: `Commander`, the state machine: the tick applies the requests and wires the above.

Every name is re-exported here: ``from firmware_bridge import commander as cm; cm.Commander``.
"""

from __future__ import annotations

from firmware_bridge.commander.battery import BATTERY_PERIOD_TICKS, BATTERY_RESISTANCE_OHM, Battery
from firmware_bridge.commander.core import IDLE_THRUST_FRACTION, MISSED_ITEM_S, Commander
from firmware_bridge.commander.land_detector import (
    GROUND_HEIGHT_M,
    LANDED_HOLD_S,
    LANDED_THRUST_FRACTION,
    LandDetector,
)
from firmware_bridge.commander.modes import (
    MODE_LAND,
    MODE_LOITER,
    MODE_MISSION,
    MODE_OFFBOARD,
    MODE_RTL,
    MODE_TAKEOFF,
    MODES,
    LandedState,
)
from firmware_bridge.commander.plans import (
    DESCENT_BELOW_GROUND_M,
    NAV_LAND,
    NAV_RETURN_TO_LAUNCH,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    Hold,
    Leg,
    Plan,
    Setpoint,
    SetpointFollower,
    Waypoint,
    land_plan,
    mission_plan,
    rtl_plan,
    takeoff_plan,
)
from firmware_bridge.commander.requests import (
    ACCEPTED,
    ARMING_MODES,
    CommanderRequests,
    Outcome,
    landing_start,
)

__all__ = [
    "ACCEPTED",
    "ARMING_MODES",
    "BATTERY_PERIOD_TICKS",
    "BATTERY_RESISTANCE_OHM",
    "DESCENT_BELOW_GROUND_M",
    "GROUND_HEIGHT_M",
    "IDLE_THRUST_FRACTION",
    "LANDED_HOLD_S",
    "LANDED_THRUST_FRACTION",
    "MISSED_ITEM_S",
    "MODES",
    "MODE_LAND",
    "MODE_LOITER",
    "MODE_MISSION",
    "MODE_OFFBOARD",
    "MODE_RTL",
    "MODE_TAKEOFF",
    "NAV_LAND",
    "NAV_RETURN_TO_LAUNCH",
    "NAV_TAKEOFF",
    "NAV_WAYPOINT",
    "Battery",
    "Commander",
    "CommanderRequests",
    "Hold",
    "LandDetector",
    "LandedState",
    "Leg",
    "Outcome",
    "Plan",
    "Setpoint",
    "SetpointFollower",
    "Waypoint",
    "land_plan",
    "landing_start",
    "mission_plan",
    "rtl_plan",
    "takeoff_plan",
]
