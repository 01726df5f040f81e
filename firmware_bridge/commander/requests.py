"""The commander's requests: checked at once against the last tick's state, applied at the next tick.

`CommanderRequests` is the base of `firmware_bridge.commander.core.Commander`: the request methods a ground
station or a Python script calls between ticks (`arm`, `takeoff`, `land`, `land_start`, `return_to_launch`,
`hold`, `start_mission`, `mission_start`, `offboard`, `set_mode`, …). Each answers an `Outcome`
(accepted, or refused with the reason, for the COMMAND_ACK and a STATUSTEXT) and queues what it accepts;
`Commander.step` applies the queue on the next tick, planning it from that tick's sim time and estimate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from firmware_bridge.commander.land_detector import LandDetector
from firmware_bridge.commander.modes import (
    MODE_LAND,
    MODE_LOITER,
    MODE_MISSION,
    MODE_OFFBOARD,
    MODE_RTL,
    MODE_TAKEOFF,
    MODES,
)
from firmware_bridge.commander.plans import NAV_LAND, Plan, Setpoint, SetpointFollower, Waypoint
from firmware_bridge.control.protocol import ReferencePoint, Vec3
from firmware_bridge.settings import FlightSettings


@dataclass(frozen=True)
class Outcome:
    """The answer to a request: accepted, or refused with the reason a person reads."""

    accepted: bool
    reason: str = ""


ACCEPTED = Outcome(True)
ARMING_MODES = (MODE_LOITER, MODE_TAKEOFF, MODE_MISSION, MODE_OFFBOARD)  # the modes the vehicle arms in


class CommanderRequests:
    """The request methods; the state they check is the `Commander`'s (set in its ``__init__``)."""

    settings: FlightSettings
    detector: LandDetector
    armed: bool
    mode: str
    plan: Plan | None
    follower: SetpointFollower | None
    mission: tuple[Waypoint, ...]
    mission_current: int
    events: list[tuple[str, Any]]
    last_reference: ReferencePoint | None
    _pending: list[tuple[str, Any]]
    _pos: Vec3
    _yaw: float

    @property
    def landed(self) -> bool:
        return self.detector.landed

    def arm(self, *, force: bool = False) -> Outcome:
        if self.armed:
            return ACCEPTED
        if not self.landed and not force:
            return Outcome(False, "Arming denied: the vehicle is not on the ground")
        if self.mode not in ARMING_MODES:
            return Outcome(
                False,
                f"Arming denied: the vehicle does not arm in {self.mode} "
                f"(select {', '.join(ARMING_MODES[:-1])} or {ARMING_MODES[-1]} first)",
            )
        if self.mode == MODE_MISSION and not self.mission:
            return Outcome(False, "Arming denied: no mission")
        return self._request("arm", None)

    def disarm(self, *, force: bool = False) -> Outcome:
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            return Outcome(False, "Disarming denied: the vehicle is flying (force it to cut the motors)")
        return self._request("disarm", None)

    def takeoff(self, height_m: float | None = None) -> Outcome:
        if not self.armed:
            return Outcome(False, "Takeoff denied: the vehicle is disarmed (arm it first)")
        if not self.landed:
            return Outcome(False, "Takeoff denied: already flying")
        h = self.settings.takeoff_alt_m if height_m is None or not math.isfinite(height_m) else height_m
        if not 0.5 <= h <= 500.0:
            return Outcome(False, f"Takeoff denied: height {h:g} m outside [0.5, 500] m")
        return self._request("takeoff", h)

    def land(self) -> Outcome:
        if not self.armed:
            return Outcome(False, "Land denied: the vehicle is disarmed")
        return self._request("land", None)

    def return_to_launch(self) -> Outcome:
        if not self.armed:
            return Outcome(False, "Return denied: the vehicle is disarmed")
        return self._request("rtl", None)

    def hold(self) -> Outcome:
        return self._request("hold", None)

    def start_mission(self, first: int | None = None) -> Outcome:
        if not self.mission:
            return Outcome(False, "Mission denied: no mission uploaded")
        if first is not None and not 0 <= first < len(self.mission):
            return Outcome(False, f"Mission denied: item {first} does not exist")
        return self._request("mission", self.mission_current if first is None else first)

    def mission_start(self, first: int | None = None) -> Outcome:
        """MAV_CMD_MISSION_START: fly the mission from item ``first`` (None: the current one). Disarmed on
        the ground, it selects AUTO.MISSION and arms, as PX4's commander does; refused with the reason
        when there is no mission or the vehicle cannot arm."""
        if not self.mission:
            return Outcome(False, "Mission start denied: no mission uploaded")
        if first is not None and not 0 <= first < len(self.mission):
            return Outcome(False, f"Mission start denied: item {first} does not exist")
        if self.armed:
            return self.start_mission(first)
        if not self.landed:
            return Outcome(False, "Mission start denied: the vehicle is not on the ground")
        if first is not None:
            self.mission_current = first
        self._request("select", MODE_MISSION)
        return self._request("arm", None)

    def land_start(self) -> Outcome:
        """MAV_CMD_DO_LAND_START: fly the mission's landing sequence if it has one (from the item that
        starts it, `landing_start`), else land at the current position (AUTO.LAND)."""
        if not self.armed:
            return Outcome(False, "Land denied: the vehicle is disarmed")
        start = landing_start(self.mission)
        if start is None:
            return self.land()
        return self._request("mission", start)

    def offboard(self) -> Outcome:
        if self.follower is None:
            return Outcome(False, "Offboard denied: no setpoints are streaming")
        return self._request("offboard", None)

    def set_mode(self, mode: str) -> Outcome:
        """A mode asked for by name (MAV_CMD_DO_SET_MODE). Disarmed, it is the mode that arming flies."""
        if mode not in MODES:
            return Outcome(False, f"Mode {mode} is not supported")
        if self.armed:
            return {
                MODE_LOITER: self.hold,
                MODE_TAKEOFF: self.takeoff_from_mode,
                MODE_LAND: self.land,
                MODE_RTL: self.return_to_launch,
                MODE_MISSION: self.start_mission,
                MODE_OFFBOARD: self.offboard,
            }[mode]()
        if mode in (MODE_LAND, MODE_RTL):
            return Outcome(False, f"{mode} denied: the vehicle is disarmed")
        if mode == MODE_MISSION and not self.mission:
            return Outcome(False, "Mission denied: no mission uploaded")
        if mode == MODE_OFFBOARD and self.follower is None:
            return Outcome(False, "Offboard denied: no setpoints are streaming")
        return self._request("select", mode)

    def takeoff_from_mode(self) -> Outcome:
        """AUTO.TAKEOFF selected while armed: on the ground, take off; in the air, there is nothing to do."""
        if not self.landed:
            return Outcome(False, "Takeoff denied: already flying")
        return self.takeoff()

    def set_setpoint(self, setpoint: Setpoint) -> None:
        """A fresh offboard setpoint (the ground-station layer checks the stream is alive)."""
        if self.follower is None:
            last = self.last_reference or ReferencePoint(self._pos, yaw_rad=self._yaw)
            self.follower = SetpointFollower(last, self.settings)
        self.follower.set_target(setpoint)

    def setpoints_lost(self) -> None:
        """The offboard stream stopped: forget it; in OFFBOARD, the COM_OBL_ACT failsafe."""
        self.follower = None
        if self.mode == MODE_OFFBOARD:
            self.failsafe(self.settings.offboard_loss_action, "offboard setpoints lost")

    def failsafe(self, action: str, why: str) -> None:
        if action == "disabled" or not self.armed:
            return
        self.events.append(("text", ("critical", f"Failsafe: {why}, {action}")))
        kind = {"hold": "hold", "return": "rtl", "land": "land"}.get(action, "hold")
        self._pending.append((kind, "failsafe"))

    def set_mission(self, waypoints: Sequence[Waypoint]) -> None:
        """A new mission (an upload completed). Flying the old one? Hold until it is started again."""
        self.mission = tuple(waypoints)
        self.mission_current = 0
        if self.mode == MODE_MISSION and self.plan is not None and self.armed:
            self._request("hold", None)

    def set_mission_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.mission):
            return False
        self.mission_current = seq
        if self.mode == MODE_MISSION and self.armed and self.plan is not None:
            self._request("mission", seq)
        return True

    def _request(self, kind: str, arg: Any) -> Outcome:
        self._pending.append((kind, arg))
        return ACCEPTED


def landing_start(mission: Sequence[Waypoint]) -> int | None:
    """The index of a mission's landing sequence (where DO_LAND_START jumps to): its last NAV_LAND item,
    flown as the mission flies it (to the item's position at the current height, then down); None when
    the mission has no landing. PX4 jumps to a DO_LAND_START marker item, or to the landing item when
    there is none; this vehicle takes no marker items, so the landing item marks the sequence."""
    lands = [i for i, w in enumerate(mission) if w.command == NAV_LAND]
    return lands[-1] if lands else None
