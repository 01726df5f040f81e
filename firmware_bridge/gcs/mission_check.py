"""Mission feasibility on upload, as PX4's navigator checks it (MissionFeasibilityChecker): pure, no state.

`check(items, home=, home_enu_m=, first_max_m=, between_max_m=)` looks at a complete upload before it
replaces the mission and answers a `Feasibility`: a refusal (the item, the MAV_MISSION_RESULT for the
MISSION_ACK, the reason for the STATUSTEXT), or acceptance with the items not to fly and a note for each.

- **A home placeholder** is not flown. Item 0 of a QGC WPL 110 file (what MAVProxy's `wp save` and
  QGroundControl's `.waypoints` export write, and `wp load` uploads as it is) is the home position: a
  NAV_WAYPOINT with current = 1 in the absolute global frame (0, or 5 as MISSION_ITEM_INT), often at
  altitude 0. ArduPilot overwrites item 0 with its home and never flies it; PX4 would fly it (to the
  ground, or 488 m below it). Here it stays in the mission (a download gives back what was uploaded, and
  the sequence numbers of MISSION_CURRENT and MISSION_ITEM_REACHED stay the ground station's) and is
  skipped when the mission is flown, with an INFO note. MAVSDK also sends its first item with
  current = 1, but in the relative frame (6): that is a real waypoint.
- **Below home**: a waypoint or take-off whose altitude is below the home altitude (relative below 0,
  or AMSL below home's) is refused, MAV_MISSION_INVALID_PARAM7. A landing's altitude is not flown (the
  vehicle lands on the ground below the point), so it is not checked.
- **Distances** (horizontal, PX4's MIS_DIST_1WP and MIS_DIST_WPS, 900 m by default; 0 turns one off):
  the first item with a position farther than ``first_max_m`` from home, or an item farther than
  ``between_max_m`` from the one before, is refused, MAV_MISSION_INVALID_PARAM5_X (its position).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge.gcs.mission_items import CMD_TAKEOFF, CMD_WAYPOINT, MissionItem
from quav_sitl.contracts import frames

ABSOLUTE_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})  # 0, 5


@dataclass(frozen=True)
class Refusal:
    """Why an upload is refused: the item, the MISSION_ACK's MAV_MISSION_RESULT and the reason."""

    seq: int
    result: int
    reason: str


@dataclass(frozen=True)
class Feasibility:
    """The verdict on an upload: ``refusal`` (None: accepted), the items not to fly, a note on each."""

    refusal: Refusal | None = None
    skipped: frozenset[int] = frozenset()
    notes: tuple[str, ...] = ()


def is_home_placeholder(item: MissionItem) -> bool:
    """Item 0 as a QGC WPL 110 file holds home: a waypoint, current = 1, in the absolute global frame."""
    return item.seq == 0 and item.command == CMD_WAYPOINT and item.current and item.frame in ABSOLUTE_FRAMES


def check(
    items: tuple[MissionItem, ...],
    *,
    home: frames.GeoPoint,
    home_enu_m: tuple[float, float, float],
    first_max_m: float,
    between_max_m: float,
) -> Feasibility:
    """``home``: the geodetic point of the local ENU origin; ``home_enu_m``: the vehicle's home in it."""
    skipped: set[int] = set()
    notes: list[str] = []
    if items and is_home_placeholder(items[0]):
        skipped.add(0)
        notes.append("Mission item 0 is a home placeholder (a QGC WPL file's home line): it is not flown")
    home_alt_m = home.alt_m + home_enu_m[2]
    previous: tuple[int, float, float] | None = None  # seq, east, north
    for item in items:
        if item.seq in skipped:
            continue
        if item.command in (CMD_WAYPOINT, CMD_TAKEOFF) and math.isfinite(item.alt_m):
            alt_amsl = home_alt_m + item.alt_m if item.relative_alt else item.alt_m
            if alt_amsl < home_alt_m - 1e-6:
                where = f"{item.alt_m:g} m above home" if item.relative_alt else f"{item.alt_m:g} m AMSL"
                return Feasibility(
                    Refusal(
                        item.seq,
                        mavlink.MAV_MISSION_INVALID_PARAM7,
                        f"item {item.seq} is below home: {where}, home is at {home_alt_m:.1f} m AMSL",
                    )
                )
        if not item.has_position:
            continue
        east, north, _ = frames.geodetic_to_enu(home, frames.GeoPoint(item.lat_deg, item.lon_deg, home.alt_m))
        if previous is None:
            d = math.hypot(east - home_enu_m[0], north - home_enu_m[1])
            if first_max_m > 0.0 and d > first_max_m:
                return Feasibility(
                    Refusal(
                        item.seq,
                        mavlink.MAV_MISSION_INVALID_PARAM5_X,
                        f"item {item.seq} is {d:.0f} m from home, more than MIS_DIST_1WP ({first_max_m:g} m)",
                    )
                )
        else:
            seq0, e0, n0 = previous
            d = math.hypot(east - e0, north - n0)
            if between_max_m > 0.0 and d > between_max_m:
                return Feasibility(
                    Refusal(
                        item.seq,
                        mavlink.MAV_MISSION_INVALID_PARAM5_X,
                        f"item {item.seq} is {d:.0f} m from item {seq0}, more than MIS_DIST_WPS "
                        f"({between_max_m:g} m)",
                    )
                )
        previous = (item.seq, east, north)
    return Feasibility(None, frozenset(skipped), tuple(notes))
