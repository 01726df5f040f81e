"""PX4's custom-mode encoding, as HEARTBEAT and MAV_CMD_DO_SET_MODE carry it.

``custom_mode`` is a little-endian union of (uint16 reserved, uint8 main_mode, uint8 sub_mode), so
custom_mode = main_mode << 16 | sub_mode << 24 (PX4's px4_custom_mode.h). The vehicle flies the modes
of docs/design.md §5; the others are known by name so that a refusal can say which mode was asked for.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge import commander

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = (
    1,
    2,
    3,
    4,
    5,
    6,
    7,
)
AUTO_READY, AUTO_TAKEOFF, AUTO_LOITER, AUTO_MISSION, AUTO_RTL, AUTO_LAND = 1, 2, 3, 4, 5, 6

SUPPORTED: dict[str, tuple[int, int]] = {
    commander.MODE_LOITER: (MAIN_AUTO, AUTO_LOITER),
    commander.MODE_TAKEOFF: (MAIN_AUTO, AUTO_TAKEOFF),
    commander.MODE_LAND: (MAIN_AUTO, AUTO_LAND),
    commander.MODE_RTL: (MAIN_AUTO, AUTO_RTL),
    commander.MODE_MISSION: (MAIN_AUTO, AUTO_MISSION),
    commander.MODE_OFFBOARD: (MAIN_OFFBOARD, 0),
}
_NAMES: dict[tuple[int, int], str] = {v: k for k, v in SUPPORTED.items()}
_MAIN_NAMES = {
    MAIN_MANUAL: "MANUAL",
    MAIN_ALTCTL: "ALTCTL",
    MAIN_POSCTL: "POSCTL",
    MAIN_AUTO: "AUTO",
    MAIN_ACRO: "ACRO",
    MAIN_OFFBOARD: "OFFBOARD",
    MAIN_STABILIZED: "STABILIZED",
}


def custom_mode(mode: str) -> int:
    """The HEARTBEAT ``custom_mode`` of one of the vehicle's modes."""
    main, sub = SUPPORTED[mode]
    return main << 16 | sub << 24


def decode(custom: int) -> tuple[int, int]:
    return (custom >> 16) & 0xFF, (custom >> 24) & 0xFF


def mode_name(main: int, sub: int) -> str | None:
    """The vehicle's name for (main, sub), or None when the vehicle does not fly that mode."""
    if main == MAIN_OFFBOARD:
        return commander.MODE_OFFBOARD
    return _NAMES.get((main, sub))


def describe(main: int, sub: int) -> str:
    """A name for any PX4 mode, for messages ("POSCTL", "AUTO.7", "main 9")."""
    known = mode_name(main, sub)
    if known is not None:
        return known
    name = _MAIN_NAMES.get(main)
    if name is None:
        return f"main mode {main}"
    return f"{name}.{sub}" if main == MAIN_AUTO else name


def base_mode(mode: str, *, armed: bool) -> int:
    """HEARTBEAT ``base_mode``: custom mode on, armed flag, and the flags PX4 sets for its auto modes."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if mode != commander.MODE_OFFBOARD:
        flags |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    if armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return flags
