"""The flight logic's tunable settings: take-off and return altitudes, speeds, failsafe times, battery.

One mutable dataclass, owned by the `firmware_bridge.commander.Commander` and read by it on every tick,
so that a ground station's PARAM_SET (``firmware_bridge.gcs.params``, under PX4's parameter names where
MAVSDK or QGroundControl read them) takes effect on the next control step. The defaults are PX4's where
PX4 has the setting, except where noted (`FlightSettings` field comments).

Times are sim seconds for flight events (land detector, auto-disarm) and wall seconds for what concerns
a wall-clock peer (ground-station link loss, offboard setpoint loss; docs/design.md §2).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

# What a failsafe does. The parameter layer maps PX4's integer enumerations onto these:
# NAV_DLL_ACT 0 disabled, 1 hold, 2 return, 3 land; COM_OBL_ACT 0 land, 1 hold, 2 return.
FailsafeAction = Literal["disabled", "hold", "return", "land"]


@dataclass
class FlightSettings:
    """Settings of the commander (modes, navigation, failsafes) and of the battery model."""

    takeoff_alt_m: float = 2.5  # MIS_TAKEOFF_ALT: take-off height above home
    rtl_return_alt_m: float = 10.0  # RTL_RETURN_ALT: climb to this above home before returning (PX4: 60)
    acceptance_radius_m: float = 0.5  # NAV_ACC_RAD: a mission waypoint is reached within this (PX4: 2)
    cruise_speed_mps: float = 2.0  # MPC_XY_CRUISE: mission, return and reposition legs (PX4: 5)
    max_speed_mps: float = 5.0  # MPC_XY_VEL_MAX: offboard setpoints are followed at most this fast (PX4: 12)
    takeoff_speed_mps: float = 1.0  # MPC_TKO_SPEED: climb rate of a take-off (PX4: 1.5)
    land_speed_mps: float = 0.7  # MPC_LAND_SPEED: descent rate of a landing
    offboard_loss_timeout_s: float = 1.0  # COM_OF_LOSS_T (wall): setpoints older than this are lost
    offboard_loss_action: FailsafeAction = "hold"  # COM_OBL_ACT (PX4: land)
    datalink_loss_timeout_s: float = 10.0  # COM_DL_LOSS_T (wall): no ground-station heartbeat this long
    datalink_loss_action: FailsafeAction = "return"  # NAV_DLL_ACT (PX4: disabled)
    disarm_land_s: float = 2.0  # COM_DISARM_LAND (sim): disarm this long after the land detector fires
    disarm_preflight_s: float = 10.0  # COM_DISARM_PRFLT (sim): disarm if armed on the ground this long
    mission_first_wp_max_m: float = 900.0  # MIS_DIST_1WP: refuse an upload whose first item is farther
    mission_between_wps_max_m: float = 900.0  # MIS_DIST_WPS: … or items farther apart (0: no limit)
    battery_capacity_mah: float = 16000.0  # BAT1_CAPACITY
    battery_cells: int = 4  # BAT1_N_CELLS
    battery_v_charged: float = 4.2  # BAT1_V_CHARGED: per cell, full
    battery_v_empty: float = 3.5  # BAT1_V_EMPTY: per cell, empty
