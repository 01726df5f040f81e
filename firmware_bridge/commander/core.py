"""The `Commander`: arming, flight modes and the reference the controller tracks, tick by tick.

Pure flight logic in sim time, no I/O: `FlightSoftware` calls `Commander.step` once per control tick and
samples `Commander.reference`; the requests (`firmware_bridge.commander.requests`) queued between ticks
take effect at the next one. The tick applies them (switching modes and building their plans,
`firmware_bridge.commander.plans`), runs the land detector, the auto-disarm timers (COM_DISARM_LAND,
COM_DISARM_PREFLIGHT) and mission progress; `after_tick` drains the battery model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from firmware_bridge.commander.battery import BATTERY_PERIOD_TICKS, Battery
from firmware_bridge.commander.land_detector import GROUND_HEIGHT_M, LANDED_THRUST_FRACTION, LandDetector
from firmware_bridge.commander.modes import (
    MODE_LAND,
    MODE_LOITER,
    MODE_MISSION,
    MODE_OFFBOARD,
    MODE_RTL,
    MODE_TAKEOFF,
    LandedState,
)
from firmware_bridge.commander.plans import (
    Hold,
    Plan,
    SetpointFollower,
    Waypoint,
    land_plan,
    mission_plan,
    rtl_plan,
    takeoff_plan,
)
from firmware_bridge.commander.requests import CommanderRequests
from firmware_bridge.control.protocol import ReferencePoint, Vec3
from firmware_bridge.settings import FlightSettings
from quav_sitl.contracts import frames
from quav_sitl.contracts.params import Motor

IDLE_THRUST_FRACTION = 0.05  # armed on the ground: the motors idle at this fraction of hover thrust
MISSED_ITEM_S = 10.0  # a mission item not reached this long after its time is given up


class Commander(CommanderRequests):
    """Arming, modes and the reference the controller tracks; see the module docstring. The request
    methods (`arm`, `takeoff`, …) are `CommanderRequests`'s."""

    def __init__(
        self, settings: FlightSettings, *, motor: Motor | None = None, hover_thrust_n: float
    ) -> None:
        self.settings = settings
        self.hover_thrust_n = hover_thrust_n
        self.battery = Battery(motor, settings) if motor is not None else None
        self.detector = LandDetector()
        self.armed = False
        self.mode = MODE_LOITER
        self.mode_by_gcs = False  # the current mode was asked for by a ground station
        self.reference: Any = Hold((0.0, 0.0, 0.0), 0.0)
        self.plan: Plan | None = None
        self.follower: SetpointFollower | None = None
        self.home_enu_m: Vec3 = (0.0, 0.0, 0.0)
        self.mission: tuple[Waypoint, ...] = ()
        self.mission_current = 0
        self.events: list[tuple[str, Any]] = []  # ("reached", seq), ("text", (severity, text)), …
        self._pending: list[tuple[str, Any]] = []  # requests to apply at the next tick, in order
        self._landed_since_s: float | None = None
        self._armed_ground_since_s: float | None = None
        self._flown_since_arming = False  # airborne since the last arming: a landing, not a "no take-off"
        self._t_s = 0.0
        self._pos: Vec3 = (0.0, 0.0, 0.0)
        self._yaw = 0.0
        self._ticks = 0
        self.last_reference: ReferencePoint | None = None

    # ------------------------------------------------------------------ state

    @property
    def landed_state(self) -> LandedState:
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode == MODE_TAKEOFF:
            return LandedState.TAKEOFF
        if self.descending:
            return LandedState.LANDING
        return LandedState.IN_AIR

    @property
    def idle(self) -> bool:
        """Armed on the ground with nothing to climb to: the motors idle, the controller rests."""
        if not (self.armed and self.landed):
            return False
        if self.mode in (MODE_LOITER, MODE_LAND, MODE_RTL):
            return True
        return self.mode == MODE_MISSION and self.descending  # the mission's final descent has landed

    def idle_thrust_n(self) -> float:
        return IDLE_THRUST_FRACTION * self.hover_thrust_n

    # ------------------------------------------------------------------ runs

    def start_run(self, *, autostart: bool, trajectory: Any, initial_enu_m: Vec3, yaw_rad: float) -> None:
        """A new run: the scenario's trajectory flown as the current mission, or waiting on the ground."""
        self._reset_common(initial_enu_m, yaw_rad)
        airborne = initial_enu_m[2] > GROUND_HEIGHT_M
        self.detector.reset(landed=not airborne)
        if autostart:
            self.armed, self.mode = True, MODE_MISSION
            self.reference = trajectory
        else:
            self.armed, self.mode = False, MODE_LOITER
            self.reference = Hold(initial_enu_m, yaw_rad)

    def join(self, pos_enu_m: Vec3, yaw_rad: float, *, airborne: bool) -> None:
        """docs/design.md §5: a controller started mid-run holds where the vehicle is, armed if airborne."""
        self._reset_common(pos_enu_m, yaw_rad)
        self.detector.reset(landed=not airborne)
        self.armed, self.mode = airborne, MODE_LOITER
        self.reference = Hold(pos_enu_m, yaw_rad)

    def _reset_common(self, pos: Vec3, yaw: float) -> None:
        self.home_enu_m = (pos[0], pos[1], 0.0)
        self.plan, self.follower = None, None
        self._pending.clear()
        self.mode_by_gcs = False
        self.mission_current = 0
        self._landed_since_s = self._armed_ground_since_s = None
        self._flown_since_arming = False
        self._pos, self._yaw = pos, yaw
        if self.battery is not None:
            self.battery.reset()

    # ------------------------------------------------------------------ the tick

    def step(
        self, t_s: float, pos: Vec3, vel: Vec3, yaw_rad: float, *, u1_n: float, mass_hat_kg: float
    ) -> None:
        """Once per control tick, before the reference is sampled."""
        self._t_s, self._pos, self._yaw = t_s, pos, yaw_rad
        if self._pending:
            requests, self._pending = self._pending, []
            for request in requests:
                self._apply(request)
        if not self.armed:
            low = True
        else:
            hover = (
                mass_hat_kg * 9.81 if math.isfinite(mass_hat_kg) and mass_hat_kg > 0 else self.hover_thrust_n
            )
            low = self.idle or u1_n < LANDED_THRUST_FRACTION * hover
        was_landed = self.detector.landed
        if self.idle:
            landed = True
        else:
            landed = self.detector.update(t_s, pos, vel, low_thrust=low)
        if self.armed and not landed:
            self._flown_since_arming = True
        if landed and not was_landed:
            self._on_touchdown()
        self._disarm_timers(t_s, landed)
        plan = self.plan
        if plan is not None:
            self._mission_progress(t_s, pos)
            if self.mode == MODE_TAKEOFF and t_s >= plan.end_s:
                self._set_hold(
                    plan.legs[-1].trajectory.sample(t_s).pos_enu_m,
                    plan.end_yaw_rad,
                    MODE_LOITER,
                    by_gcs=self.mode_by_gcs,
                )

    def _disarm_timers(self, t_s: float, landed: bool) -> None:
        if not self.armed:
            self._landed_since_s = self._armed_ground_since_s = None
            return
        if not landed:
            self._landed_since_s = self._armed_ground_since_s = None
            return
        if self._landed_since_s is not None:
            if t_s - self._landed_since_s >= self.settings.disarm_land_s:
                self._disarm("landed")
            return
        if self.idle:
            if self._flown_since_arming:  # landed after a flight, not at the end of a planned descent
                self._landed_since_s = t_s  # (a hold brought down to the ground): COM_DISARM_LAND
            elif self._armed_ground_since_s is None:
                self._armed_ground_since_s = t_s
            elif t_s - self._armed_ground_since_s >= self.settings.disarm_preflight_s:
                self._disarm("no take-off")
        else:
            self._armed_ground_since_s = None

    @property
    def mission_finished(self) -> bool:
        """Flying AUTO.MISSION and its plan is done: every item reached or given up, the last leg over
        (MISSION_CURRENT's MISSION_STATE_COMPLETE, which MAVSDK's mission progress waits for)."""
        plan = self.plan
        return self.mode == MODE_MISSION and plan is not None and not plan.pending and self._t_s >= plan.end_s

    @property
    def descending(self) -> bool:
        """Flying the final descent of a plan (AUTO.LAND, the end of AUTO.RTL or of a mission)."""
        plan = self.plan
        return plan is not None and plan.ends_in_descent and self._t_s >= plan.legs[-1].start_s

    def _on_touchdown(self) -> None:
        """Landed after flying: only a touchdown at the end of a descent lands the plan (a hop at
        take-off does not), and it starts COM_DISARM_LAND."""
        if not self.descending:
            return
        if self.armed:
            self._landed_since_s = self._t_s
        plan = self.plan
        if plan is not None and plan.landing_item is not None:
            self._reached(plan.landing_item)
            plan.landing_item = None

    def _mission_progress(self, t_s: float, pos: Vec3) -> None:
        plan = self.plan
        assert plan is not None
        radius = self.settings.acceptance_radius_m
        lead = radius / max(self.settings.cruise_speed_mps, 1e-6)
        while plan.pending:
            seq, t_item, point = plan.pending[0]
            if t_s >= t_item - lead and math.dist(pos, point) <= radius:
                plan.pending.pop(0)
                self._reached(seq)
            elif t_s > t_item + MISSED_ITEM_S:
                plan.pending.pop(0)
                self.events.append(
                    ("text", ("warning", f"Mission item {seq} missed: not within {radius:g} m"))
                )
            else:
                break

    def _reached(self, seq: int) -> None:
        self.events.append(("reached", seq))
        if self.mode == MODE_MISSION and self.mission:
            self.mission_current = min(seq + 1, len(self.mission) - 1)

    def after_tick(self, controls: Sequence[float], dt_s: float) -> None:
        """The battery drains on the commands just sent (every `BATTERY_PERIOD_TICKS` ticks)."""
        self._ticks += 1
        if self.battery is not None and self._ticks % BATTERY_PERIOD_TICKS == 0:
            self.battery.draw(controls, dt_s * BATTERY_PERIOD_TICKS)

    # ------------------------------------------------------------------ applying requests at a tick

    def _apply(self, request: tuple[str, Any]) -> None:
        kind, arg = request
        by_gcs = arg != "failsafe"
        pos, yaw = self._pos, self._yaw
        if kind == "arm":
            self.armed = True
            self.home_enu_m = (pos[0], pos[1], 0.0)
            self._armed_ground_since_s = None
            self._flown_since_arming = False
            if self.mode == MODE_MISSION and self.mission:
                self._fly_mission(self.mission_current)
            elif self.mode == MODE_TAKEOFF:
                self._apply(("takeoff", self.settings.takeoff_alt_m))
            elif self.mode == MODE_OFFBOARD and self.follower is not None:
                self.reference, self.plan, self.mode_by_gcs = self.follower, None, True
            else:
                self._set_hold(
                    pos, yaw, self.mode if self.mode == MODE_OFFBOARD else MODE_LOITER, by_gcs=True
                )
        elif kind == "disarm":
            self._disarm("commanded")
        elif kind == "select":
            self.mode, self.mode_by_gcs = arg, True
        elif kind == "takeoff":
            plan = takeoff_plan(self._t_s, pos, yaw, self.home_enu_m[2] + arg, self.settings)
            self._set_plan(plan, MODE_TAKEOFF, by_gcs)
        elif kind == "land":
            self._set_plan(land_plan(self._t_s, pos, yaw, self.settings), MODE_LAND, by_gcs)
        elif kind == "rtl":
            self._set_plan(rtl_plan(self._t_s, pos, yaw, self.home_enu_m, self.settings), MODE_RTL, by_gcs)
        elif kind == "hold":
            ref = self.last_reference
            self._set_hold(pos if ref is None else ref.pos_enu_m, yaw, MODE_LOITER, by_gcs=by_gcs)
        elif kind == "mission":
            self._fly_mission(arg)
        elif kind == "offboard" and self.follower is not None:
            self.reference, self.plan = self.follower, None
            self.mode, self.mode_by_gcs = MODE_OFFBOARD, True

    def _set_hold(self, pos: Vec3, yaw: float, mode: str, *, by_gcs: bool) -> None:
        self.reference, self.plan = Hold(pos, yaw), None
        self.mode, self.mode_by_gcs = mode, by_gcs

    def _set_plan(self, plan: Plan, mode: str, by_gcs: bool) -> None:
        self.reference = self.plan = plan
        self.mode, self.mode_by_gcs = mode, by_gcs

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._landed_since_s = self._armed_ground_since_s = None
        self.events.append(("text", ("info", f"Disarmed ({why})")))

    def _fly_mission(self, first: int) -> None:
        plan = mission_plan(
            self._t_s,
            self._pos,
            self._yaw,
            self.mission[first:],
            landed=self.landed,
            home_enu_m=self.home_enu_m,
            settings=self.settings,
        )
        self.mission_current = first
        self._set_plan(plan, MODE_MISSION, True)

    def mission_position(
        self, lat_deg: float, lon_deg: float, alt_m: float, *, relative: bool, home: frames.GeoPoint
    ) -> Vec3:
        """An item's ENU position (``home`` is the geodetic point of the ENU origin)."""
        east, north, up = frames.geodetic_to_enu(home, frames.GeoPoint(lat_deg, lon_deg, alt_m))
        z = alt_m + self.home_enu_m[2] if relative else up
        return (east, north, z)
