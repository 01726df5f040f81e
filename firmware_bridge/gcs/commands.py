"""The command protocol (COMMAND_LONG / COMMAND_INT → COMMAND_ACK): a table from MAV_CMD to its handler.

`command_params(msg)` reads the seven parameters of either message (COMMAND_INT's x and y in degrees
for a global frame); `Commands.run(command, params, link, now)` runs one through the `Commander` and
returns a `CommandResult`: the ACK's MAV_RESULT, the reason for a refusal (the caller sends it as
STATUSTEXT) and the replies the command asked for (sent after the ACK, on the link it came from);
`ack(msg, result)` is the COMMAND_ACK. A command not in the table is UNSUPPORTED.

No sockets and no clock: ``now`` is the caller's monotonic wall time; what the commands need from the
station (a message built from the firmware's state, whether the plant and the setpoints are live, the
link's streams) is passed in when `Commands` is made.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge import commander as cmdr
from firmware_bridge.gcs import px4, rates
from firmware_bridge.gcs.rates import Stream
from firmware_bridge.gcs.setpoints import GLOBAL_FRAMES
from quav_sitl.contracts import frames

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force


@dataclass(frozen=True)
class CommandResult:
    """What a command came to: the ACK's ``result``, a ``reason`` for a STATUSTEXT ("" for none), and
    the ``replies`` to send after the ACK."""

    result: int
    reason: str = ""
    replies: tuple[Any, ...] = ()


@dataclass(frozen=True)
class Request:
    """One command: its MAV_CMD, its seven parameters, the link it came on and the wall time."""

    command: int
    params: list[float]
    link: int
    now: float


Handler = Callable[[Request], CommandResult]
ACCEPTED = CommandResult(mavlink.MAV_RESULT_ACCEPTED)
DENIED = CommandResult(mavlink.MAV_RESULT_DENIED)


def command_params(msg: Any) -> list[float]:
    """param1..7 of a COMMAND_LONG, or of a COMMAND_INT (x, y as degrees in a global frame)."""
    p = [msg.param1, msg.param2, msg.param3, msg.param4]
    if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_COMMAND_INT:
        geo = msg.frame in GLOBAL_FRAMES
        p += [msg.x / 1e7 if geo else float(msg.x), msg.y / 1e7 if geo else float(msg.y), msg.z]
    else:
        p += [msg.param5, msg.param6, msg.param7]
    return p


def ack(msg: Any, result: int) -> Any:
    """The COMMAND_ACK of ``msg``, addressed to its sender."""
    return mavlink.MAVLink_command_ack_message(
        msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
    )


def outcome(result: cmdr.Outcome) -> CommandResult:
    """The commander's answer as an ACK: accepted, or denied with its reason."""
    if result.accepted:
        return ACCEPTED
    return CommandResult(mavlink.MAV_RESULT_DENIED, result.reason)


class Commands:
    """The MAV_CMD table of one vehicle.

    ``build(msg_id, now)`` is a message from the firmware's state (None for one the vehicle has not),
    ``plant_live(now)`` whether the plant's sensor data arrives, ``setpoints_live(now)`` whether offboard
    setpoints do; ``streams`` is the station's per-link stream table, which MESSAGE_INTERVAL changes.
    """

    def __init__(
        self,
        commander: cmdr.Commander,
        *,
        home: Callable[[], frames.GeoPoint],
        streams: list[dict[int, Stream]],
        build: Callable[[int, float], Any],
        plant_live: Callable[[float], bool],
        setpoints_live: Callable[[float], bool],
    ) -> None:
        self.commander = commander
        self._home = home  # asked each time: the firmware's datum can move at its first fix
        self.streams = streams
        self.build = build
        self.plant_live = plant_live
        self.setpoints_live = setpoints_live
        c = commander
        self.handlers: dict[int, Handler] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            mavlink.MAV_CMD_NAV_LAND: lambda r: outcome(c.land()),
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda r: outcome(c.return_to_launch()),
            mavlink.MAV_CMD_MISSION_START: self._mission_start,
            mavlink.MAV_CMD_DO_LAND_START: self._land_start,
            mavlink.MAV_CMD_DO_SET_MODE: self._set_mode,
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._set_mission_current,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._request_message,
            mavlink.MAV_CMD_GET_HOME_POSITION: self._get_home_position,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._message_interval,
        }

    @property
    def home(self) -> frames.GeoPoint:
        return self._home()

    def run(self, command: int, params: list[float], link: int, now: float) -> CommandResult:
        handler = self.handlers.get(command)
        if handler is None:
            return CommandResult(mavlink.MAV_RESULT_UNSUPPORTED)
        return handler(Request(command, params, link, now))

    # ------------------------------------------------------------------ the handlers

    def _arm_disarm(self, r: Request) -> CommandResult:
        p, c = r.params, self.commander
        if p[0] not in (0.0, 1.0):
            return CommandResult(
                mavlink.MAV_RESULT_DENIED,
                f"Arm/disarm: param1 must be 1 (arm) or 0 (disarm), got {p[0]:g}",
            )
        force = _whole(p[1]) == FORCE_MAGIC
        if p[0] >= 0.5 and not self.plant_live(r.now):
            return CommandResult(
                mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Arming denied: no sensor data from the plant"
            )
        return outcome(c.arm(force=force) if p[0] >= 0.5 else c.disarm(force=force))

    def _takeoff(self, r: Request) -> CommandResult:
        # param7 is an AMSL altitude (PX4, QGC, MAVSDK); one below the home altitude cannot be
        # meant as such and is taken as a height above home (MAVProxy's `takeoff 3`)
        p = r.params
        height = None
        if math.isfinite(p[6]):
            height = p[6] - self.home.alt_m if p[6] > self.home.alt_m else p[6]
        return outcome(self.commander.takeoff(height))

    def _mission_start(self, r: Request) -> CommandResult:
        """MISSION_START (param1: the first item, -1 or 0 for the current one): disarmed on the ground,
        the vehicle arms and flies, as PX4's commander does; no mission: DENIED; cannot arm or fly now:
        TEMPORARILY_REJECTED, each with the reason."""
        c = self.commander
        first = _whole(r.params[0])
        first = first if first is not None and first > 0 else None
        if not c.armed and not self.plant_live(r.now):
            return CommandResult(
                mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Mission start denied: no sensor data from the plant"
            )
        done = c.mission_start(first)
        if done.accepted:
            return ACCEPTED
        no_mission = not c.mission or (first is not None and first >= len(c.mission))
        result = mavlink.MAV_RESULT_DENIED if no_mission else mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        return CommandResult(result, done.reason)

    def _land_start(self, r: Request) -> CommandResult:
        """DO_LAND_START: the mission's landing sequence if it has one, else land here (PX4's navigator
        jumps to the mission's landing; MAVProxy's `land` sends this command)."""
        return outcome(self.commander.land_start())

    def _set_mode(self, r: Request) -> CommandResult:
        main, sub = _whole(r.params[1]), _whole(r.params[2])
        if main is None or sub is None:
            return CommandResult(
                mavlink.MAV_RESULT_DENIED, "Set mode: the main and sub mode must be whole numbers"
            )
        name = px4.mode_name(main, sub)
        if name is None:
            return CommandResult(
                mavlink.MAV_RESULT_DENIED, f"Mode {px4.describe(main, sub)} is not supported by this vehicle"
            )
        if name == cmdr.MODE_OFFBOARD and not self.setpoints_live(r.now):
            return CommandResult(mavlink.MAV_RESULT_DENIED, "Offboard denied: stream setpoints first")
        return outcome(self.commander.set_mode(name))

    def _set_mission_current(self, r: Request) -> CommandResult:
        seq = _whole(r.params[0])
        seq = -1 if seq is None else seq
        if not self.commander.set_mission_current(seq):
            return CommandResult(mavlink.MAV_RESULT_DENIED, f"Mission item {seq} does not exist")
        return ACCEPTED

    def _request_message(self, r: Request) -> CommandResult:
        msg_id = (
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            if r.command != mavlink.MAV_CMD_REQUEST_MESSAGE
            else _whole(r.params[0])
        )
        message = None if msg_id is None else self.build(msg_id, r.now)
        if message is None:
            return DENIED
        return CommandResult(mavlink.MAV_RESULT_ACCEPTED, "", (message,))

    def _get_home_position(self, r: Request) -> CommandResult:
        return CommandResult(
            mavlink.MAV_RESULT_ACCEPTED, "", (self.build(mavlink.MAVLINK_MSG_ID_HOME_POSITION, r.now),)
        )

    def _message_interval(self, r: Request) -> CommandResult:
        p = r.params
        msg_id = _whole(p[0])
        if msg_id is None or not 0 <= msg_id < 2**24 or not math.isfinite(p[1]):
            return DENIED
        if r.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if self.build(msg_id, r.now) is None:
                return DENIED
            rates.set_interval(self.streams[r.link], msg_id, p[1], r.now)
            return ACCEPTED
        stream = self.streams[r.link].get(msg_id)
        interval = -1 if stream is None else int(stream.interval_s * 1e6)
        return CommandResult(
            mavlink.MAV_RESULT_ACCEPTED, "", (mavlink.MAVLink_message_interval_message(msg_id, interval),)
        )


def _whole(x: float) -> int | None:
    """A command parameter as a whole number, or None when it is not finite or not an int32."""
    if not math.isfinite(x) or not -(2**31) <= x < 2**31:
        return None
    return int(x)
