"""What a ground station asks the vehicle to fly, in the commander's terms: offboard setpoints
(SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT → `commander.Setpoint`) and mission items
(`mission.MissionItem` → `commander.Waypoint`).

Pure functions: no sockets, no clocks, no commander calls; the caller applies the result (the setpoint's
time stamp and its loss timeout are `firmware_bridge.gcs.failsafe`'s). Frames: MAVLink's NED/FRD and
geodetic positions become the commander's ENU/FLU through `quav_sitl.contracts.frames`, about ``home``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge import commander as cmdr
from firmware_bridge.gcs.messages import euler_rad
from firmware_bridge.gcs.mission import MissionItem
from quav_sitl.contracts import frames

POS_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
VEL_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
GLOBAL_FRAMES_RELATIVE = (
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
)
GLOBAL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, *GLOBAL_FRAMES_RELATIVE)


@dataclass(frozen=True)
class Refused:
    """A setpoint the vehicle does not fly: ``kind`` ("mask", "frame", "not_finite") counts it and warns
    once, ``text`` is the warning."""

    kind: str
    text: str


def decode_setpoint(msg: Any, *, home: frames.GeoPoint, state: Any) -> cmdr.Setpoint | Refused:
    """A SET_POSITION_TARGET_LOCAL_NED or _GLOBAL_INT as the commander's setpoint. Supported: all of
    x, y, z and/or all of vx, vy, vz, with or without yaw; LOCAL_NED (BODY_NED for a velocity, about
    the heading of ``state``, the firmware's latest) or the global frames; finite values only."""
    mask = msg.type_mask
    yaw_ned = None if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE else msg.yaw
    has_pos = not mask & POS_IGNORE
    has_vel = not mask & VEL_IGNORE
    if (
        (mask & POS_IGNORE not in (0, POS_IGNORE))
        or (mask & VEL_IGNORE not in (0, VEL_IGNORE))
        or not (has_pos or has_vel)
    ):
        return Refused("mask", f"setpoint type_mask {mask:#x} not supported (all of x,y,z or vx,vy,vz)")
    frame = msg.coordinate_frame
    pos = vel = None
    if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
        if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
            return Refused("frame", f"setpoint frame {frame} not supported (LOCAL_NED, BODY_NED)")
        if has_pos:
            if frame != mavlink.MAV_FRAME_LOCAL_NED:
                return Refused("frame", "a position setpoint must be in LOCAL_NED")
            pos = frames.ned_to_enu((msg.x, msg.y, msg.z))
        if has_vel:
            v = (msg.vx, msg.vy, msg.vz)
            if frame == mavlink.MAV_FRAME_BODY_NED:  # forward/right/down about the current heading
                yaw = frames.euler_enu_flu_to_ned_frd(euler_rad(state))[2]
                c, s = math.cos(yaw), math.sin(yaw)
                v = (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])
            vel = frames.ned_to_enu(v)
    else:
        if frame not in GLOBAL_FRAMES:
            return Refused("frame", f"setpoint frame {frame} not supported (global frames)")
        if has_pos:
            point = frames.GeoPoint(msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt)
            east, north, up = frames.geodetic_to_enu(home, point)
            pos = (east, north, msg.alt if frame in GLOBAL_FRAMES_RELATIVE else up)
        if has_vel:
            vel = frames.ned_to_enu((msg.vx, msg.vy, msg.vz))
    values = [*(pos or ()), *(vel or ()), *(() if yaw_ned is None else (yaw_ned,))]
    if not all(math.isfinite(x) for x in values):
        return Refused("not_finite", "setpoint with NaN or infinite values refused")
    yaw_enu = None if yaw_ned is None else frames.wrap_pi(math.pi / 2 - yaw_ned)
    return cmdr.Setpoint(pos_enu_m=pos, vel_enu_mps=vel, yaw_rad=yaw_enu)


def waypoints(items: tuple[MissionItem, ...], *, home: frames.GeoPoint) -> list[cmdr.Waypoint]:
    """An uploaded mission as the commander's waypoints (ENU about ``home``; a take-off without a
    position keeps NaN east/north and its height above home)."""
    result = []
    for item in items:
        pos = None
        if math.isfinite(item.lat_deg) and math.isfinite(item.lon_deg):
            east, north, up = frames.geodetic_to_enu(
                home, frames.GeoPoint(item.lat_deg, item.lon_deg, item.alt_m)
            )
            pos = (east, north, item.alt_m if item.relative_alt else up)
        elif item.command == cmdr.NAV_TAKEOFF and math.isfinite(item.alt_m):
            pos = (math.nan, math.nan, item.alt_m if item.relative_alt else item.alt_m - home.alt_m)
        yaw = (
            None
            if not math.isfinite(item.param4)
            else frames.wrap_pi(math.pi / 2 - math.radians(item.param4))
        )
        result.append(cmdr.Waypoint(item.seq, item.command, pos, yaw))
    return result
