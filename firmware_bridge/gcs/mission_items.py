"""Mission items: the pure decoding, validation and frame conversion of MISSION_ITEM(_INT) (no state).

The rules are stated in `firmware_bridge.gcs.mission`'s docstring ("Items:"); this module holds the
constants, `MissionItem` (parse with `MissionItem.from_message`, write back with `to_message` /
`to_legacy_message`) and `MissionItemRejected`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY
ALL = mavlink.MAV_MISSION_TYPE_ALL
TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally", ALL: "all"}

CMD_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT  # 16
CMD_RTL = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH  # 20
CMD_LAND = mavlink.MAV_CMD_NAV_LAND  # 21
CMD_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF  # 22
SUPPORTED_COMMANDS = frozenset({CMD_WAYPOINT, CMD_RTL, CMD_LAND, CMD_TAKEOFF})
HERE_COMMANDS = frozenset({CMD_LAND, CMD_TAKEOFF})  # may leave the position to the vehicle

FRAME_MISSION = mavlink.MAV_FRAME_MISSION  # 2: no position (RTL)
GLOBAL_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,  # 0
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,  # 3
        mavlink.MAV_FRAME_GLOBAL_INT,  # 5
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,  # 6
    }
)
SUPPORTED_FRAMES = GLOBAL_FRAMES | {FRAME_MISSION}
RELATIVE_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
)
# how a frame is written in a downloaded MISSION_ITEM_INT / MISSION_ITEM (PX4's format_mavlink_mission_item)
_INT_FRAME = {0: 5, 3: 6, 5: 5, 6: 6, 2: 2}
_FLOAT_FRAME = {0: 0, 3: 3, 5: 0, 6: 3, 2: 2}

INT32_MAX = 2**31 - 1
DEG_E7 = 1e7

# MAV_MISSION_RESULT value -> "unsupported_frame", ... (the counters' suffixes)
RESULT_NAMES = {
    value: entry.name.removeprefix("MAV_MISSION_").lower()
    for value, entry in mavlink.enums["MAV_MISSION_RESULT"].items()
    if entry.name != "MAV_MISSION_RESULT_ENUM_END"
}


def _result_name(result: int) -> str:
    return RESULT_NAMES.get(result, str(result))


def _type_name(mission_type: int) -> str:
    return TYPE_NAMES.get(mission_type, f"type {mission_type}")


class MissionItemRejected(ValueError):
    """A mission item the vehicle cannot fly; ``result`` is the MAV_MISSION_RESULT to answer with."""

    def __init__(self, result: int, reason: str) -> None:
        super().__init__(reason)
        self.result = result
        self.reason = reason


@dataclass(frozen=True)
class MissionItem:
    """One accepted mission item, in degrees and metres (lat/lon NaN: no position, or "here")."""

    seq: int
    command: int  # MAV_CMD_NAV_WAYPOINT (16), NAV_RETURN_TO_LAUNCH (20), NAV_LAND (21), NAV_TAKEOFF (22)
    frame: int  # as received
    lat_deg: float  # NaN: no position (RTL), or "at the current position" (take-off, land)
    lon_deg: float
    alt_m: float  # as sent: above home if relative_alt, else AMSL
    relative_alt: bool  # True for GLOBAL_RELATIVE_ALT(_INT)
    param1: float
    param2: float
    param3: float
    param4: float  # yaw, deg (NaN: keep)
    autocontinue: bool
    current: bool = False  # as received (a QGC WPL file's home line has it; `mission_check`)

    @property
    def has_position(self) -> bool:
        return not (math.isnan(self.lat_deg) or math.isnan(self.lon_deg))

    @classmethod
    def from_message(cls, msg: Any) -> MissionItem:
        """Parse a MISSION_ITEM_INT (x, y in degE7) or a legacy MISSION_ITEM (x, y in degrees).

        Raises `MissionItemRejected` with the MAV_MISSION_RESULT for what PX4 would refuse.
        """
        is_int = msg.get_type() == "MISSION_ITEM_INT"
        seq, frame, command = int(msg.seq), int(msg.frame), int(msg.command)
        if frame not in SUPPORTED_FRAMES:
            raise MissionItemRejected(mavlink.MAV_MISSION_UNSUPPORTED_FRAME, f"has unsupported frame {frame}")
        if command not in SUPPORTED_COMMANDS:
            raise MissionItemRejected(mavlink.MAV_MISSION_UNSUPPORTED, f"has unsupported command {command}")
        alt_m = float(msg.z)
        lat_deg = lon_deg = math.nan
        if command != CMD_RTL:
            if frame == FRAME_MISSION:
                raise MissionItemRejected(
                    mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
                    f"has frame {frame} but command {command} needs a position",
                )
            x, y = msg.x, msg.y
            if is_int:
                here = (x == 0 and y == 0) or (x == INT32_MAX and y == INT32_MAX)
                lat, lon = x / DEG_E7, y / DEG_E7
            else:
                here = (x == 0 and y == 0) or (math.isnan(x) and math.isnan(y))
                lat, lon = float(x), float(y)
            if not (here and command in HERE_COMMANDS):
                if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
                    raise MissionItemRejected(
                        mavlink.MAV_MISSION_INVALID_PARAM5_X, f"has invalid latitude {lat}"
                    )
                if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
                    raise MissionItemRejected(
                        mavlink.MAV_MISSION_INVALID_PARAM6_Y, f"has invalid longitude {lon}"
                    )
                lat_deg, lon_deg = lat, lon
            if not math.isfinite(alt_m):
                raise MissionItemRejected(mavlink.MAV_MISSION_INVALID_PARAM7, f"has invalid altitude {alt_m}")
        return cls(
            seq=seq,
            command=command,
            frame=frame,
            lat_deg=lat_deg,
            lon_deg=lon_deg,
            alt_m=alt_m,
            relative_alt=frame in RELATIVE_FRAMES,
            param1=float(msg.param1),
            param2=float(msg.param2),
            param3=float(msg.param3),
            param4=float(msg.param4),
            autocontinue=bool(msg.autocontinue),
            current=bool(msg.current),
        )

    def to_message(
        self, target_system: int, target_component: int
    ) -> mavlink.MAVLink_mission_item_int_message:
        """This item as a MISSION_ITEM_INT for a download (x, y in degE7; 0, 0 without a position)."""
        x, y = (round(self.lat_deg * DEG_E7), round(self.lon_deg * DEG_E7)) if self.has_position else (0, 0)
        return self._message(
            mavlink.MAVLink_mission_item_int_message, _INT_FRAME, target_system, target_component, x, y
        )

    def to_legacy_message(
        self, target_system: int, target_component: int
    ) -> mavlink.MAVLink_mission_item_message:
        """This item as a legacy MISSION_ITEM (x, y in float degrees), the answer to MISSION_REQUEST."""
        x, y = (self.lat_deg, self.lon_deg) if self.has_position else (0.0, 0.0)
        return self._message(
            mavlink.MAVLink_mission_item_message, _FLOAT_FRAME, target_system, target_component, x, y
        )

    def _message(
        self, cls: Any, frames: Mapping[int, int], target_system: int, target_component: int, x: Any, y: Any
    ) -> Any:
        return cls(
            target_system, target_component, self.seq, frames[self.frame], self.command, 0,
            int(self.autocontinue), self.param1, self.param2, self.param3, self.param4, x, y, self.alt_m,
            MISSION,
        )  # fmt: skip
