"""The commander: arming, flight modes, navigation plans, the land detector and the battery model.

Pure flight logic in sim time, no I/O: `FlightSoftware` calls `Commander.step` once per control tick and
samples `Commander.reference`; a ground station (``firmware_bridge.gcs``) or a Python script calls the
request methods (`arm`, `takeoff`, `land`, `return_to_launch`, `hold`, `start_mission`, `offboard`, …)
between ticks. A request is checked at once against the last tick's state (the `Outcome` says whether it
is accepted and, if not, why, for the COMMAND_ACK and a STATUSTEXT) and takes effect on the next tick,
which plans it from that tick's sim time and estimate.

Modes are PX4's (docs/design.md §5): AUTO.LOITER (hold where the mode began), AUTO.TAKEOFF (a vertical climb
at MPC_TKO_SPEED to the take-off height, then hold), AUTO.LAND (a descent at MPC_LAND_SPEED to the
ground; the land detector ends it), AUTO.RTL (climb to RTL_RETURN_ALT, fly home at MPC_XY_CRUISE, land),
AUTO.MISSION (the scenario's own trajectory, or an uploaded mission flown on the smooth minimum-jerk
waypoint trajectory), OFFBOARD (external setpoints, followed at bounded speed and acceleration).

Plans are legs of `firmware_bridge.trajectories` trajectories laid end to end in sim time. The ground is
the plane z = 0 of the ENU world; home is the point on it below the vehicle when it arms (or where a run
starts airborne). A descent aims 0.5 m below the ground so that the vehicle settles on it with the
thrust falling, which is what the land detector looks for.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from firmware_bridge.control.protocol import ReferencePoint, Vec3
from firmware_bridge.settings import FlightSettings
from firmware_bridge.trajectories import MinimumJerkWaypoints, MinimumSnapWaypoints, Trajectory
from quav_sitl.contracts import frames
from quav_sitl.contracts.params import Motor

MODE_LOITER = "AUTO.LOITER"
MODE_TAKEOFF = "AUTO.TAKEOFF"
MODE_LAND = "AUTO.LAND"
MODE_RTL = "AUTO.RTL"
MODE_MISSION = "AUTO.MISSION"
MODE_OFFBOARD = "OFFBOARD"
MODES = (MODE_LOITER, MODE_TAKEOFF, MODE_LAND, MODE_RTL, MODE_MISSION, MODE_OFFBOARD)

GROUND_HEIGHT_M = 0.3  # the land detector's ceiling: below this the vehicle may be on the ground
DESCENT_BELOW_GROUND_M = 0.5
LANDED_HOLD_S = 0.5  # the land detector's conditions must hold this long
LANDED_THRUST_FRACTION = 0.8  # of the hover thrust
IDLE_THRUST_FRACTION = 0.05  # armed on the ground: the motors idle at this fraction of hover thrust
MISSED_ITEM_S = 10.0  # a mission item not reached this long after its time is given up
BATTERY_PERIOD_TICKS = 25
BATTERY_RESISTANCE_OHM = 0.02  # internal resistance of the pack: the voltage sags under load

# MAV_CMD_NAV_* as mission items carry them
NAV_WAYPOINT = 16
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE, as EXTENDED_SYS_STATE reports it."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class Outcome:
    """The answer to a request: accepted, or refused with the reason a person reads."""

    accepted: bool
    reason: str = ""


ACCEPTED = Outcome(True)


@dataclass(frozen=True)
class Waypoint:
    """A mission item in the vehicle's own terms: ENU position (None: where the vehicle is) and yaw."""

    seq: int
    command: int
    pos_enu_m: Vec3 | None
    yaw_rad: float | None = None  # None: keep the heading


@dataclass(frozen=True)
class Setpoint:
    """An offboard setpoint (ENU): a position, a velocity or both, and optionally a yaw."""

    pos_enu_m: Vec3 | None = None
    vel_enu_mps: Vec3 | None = None
    yaw_rad: float | None = None


@dataclass(frozen=True)
class Hold:
    """A hold-position reference (AUTO.LOITER)."""

    pos_enu_m: Vec3
    yaw_rad: float

    def sample(self, t_s: float) -> ReferencePoint:
        return ReferencePoint(self.pos_enu_m, yaw_rad=self.yaw_rad)


class SetpointFollower:
    """OFFBOARD: a reference that moves toward the latest setpoint at bounded speed and acceleration.

    A position setpoint is approached with a speed proportional to the distance (1 s⁻¹), capped at
    ``max_speed_mps``; a velocity setpoint (alone) is flown as given, capped the same way; with both,
    the velocity is a feed-forward. The reference's velocity changes by at most ``max_acc_mps2``.
    Stateful in sim time: `sample` is called once per control tick.
    """

    GAIN_PER_S = 1.0

    def __init__(self, start: ReferencePoint, settings: FlightSettings, *, max_acc_mps2: float = 2.0) -> None:
        self.pos = list(start.pos_enu_m)
        self.vel = [0.0, 0.0, 0.0]
        self.yaw = start.yaw_rad
        self.settings = settings
        self.max_acc = max_acc_mps2
        self.target = Setpoint(pos_enu_m=start.pos_enu_m)
        self.t_last: float | None = None

    def set_target(self, setpoint: Setpoint) -> None:
        self.target = setpoint

    def sample(self, t_s: float) -> ReferencePoint:
        dt = 0.0 if self.t_last is None else max(0.0, t_s - self.t_last)
        self.t_last = t_s
        sp, vmax = self.target, self.settings.max_speed_mps
        want = [0.0, 0.0, 0.0] if sp.vel_enu_mps is None else list(sp.vel_enu_mps)
        if sp.pos_enu_m is not None:
            for i in range(3):
                want[i] += self.GAIN_PER_S * (sp.pos_enu_m[i] - self.pos[i])
        _clip_norm(want, vmax)
        dv = [want[i] - self.vel[i] for i in range(3)]
        _clip_norm(dv, self.max_acc * dt)
        acc = [dv[i] / dt if dt > 0 else 0.0 for i in range(3)]
        for i in range(3):
            self.vel[i] += dv[i]
            self.pos[i] += self.vel[i] * dt
        if sp.yaw_rad is not None:
            self.yaw = sp.yaw_rad
        return ReferencePoint(
            (self.pos[0], self.pos[1], self.pos[2]),
            vel_enu_mps=(self.vel[0], self.vel[1], self.vel[2]),
            acc_enu_mps2=(acc[0], acc[1], acc[2]),
            yaw_rad=self.yaw,
        )


def _clip_norm(v: list[float], limit: float) -> None:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n > limit:
        k = limit / n if n > 0 else 0.0
        for i in range(3):
            v[i] *= k


@dataclass
class Leg:
    """One piece of a plan: a trajectory from ``start_s`` to ``end_s`` (a descent ends on landing)."""

    trajectory: Trajectory
    start_s: float
    end_s: float
    descent: bool = False
    items: list[tuple[int, float, Vec3]] = field(default_factory=list)  # (seq, time, point) reached on it


class Plan:
    """Legs laid end to end; after the last one the plan holds its final point (or has landed)."""

    def __init__(self, legs: Sequence[Leg], *, end_yaw_rad: float) -> None:
        self.legs = list(legs)
        self.end_yaw_rad = end_yaw_rad
        self.pending = [item for leg in self.legs for item in leg.items]  # not yet reached, in order
        self.landing_item: int | None = None  # the LAND/RTL item a final descent completes

    @property
    def end_s(self) -> float:
        return self.legs[-1].end_s if self.legs else -math.inf

    @property
    def ends_in_descent(self) -> bool:
        return bool(self.legs) and self.legs[-1].descent

    def sample(self, t_s: float) -> ReferencePoint:
        for leg in reversed(self.legs):
            if t_s >= leg.start_s:
                return leg.trajectory.sample(t_s)
        return self.legs[0].trajectory.sample(t_s)


class _PlanBuilder:
    """Builds a `Plan` leg by leg from a start time and position."""

    def __init__(self, t0_s: float, pos_enu_m: Vec3, yaw_rad: float, settings: FlightSettings) -> None:
        self.t = t0_s
        self.pos = pos_enu_m
        self.yaw = yaw_rad
        self.settings = settings
        self.legs: list[Leg] = []
        self.chain: list[tuple[Vec3, float, int | None]] = []  # cruise points: (point, yaw, item seq)

    def climb(self, height_m: float, *, seq: int | None = None) -> None:
        self.flush()
        x, y, z = self.pos
        target = (x, y, height_m)
        if abs(height_m - z) > 0.05:
            traj = MinimumSnapWaypoints(
                [self.pos, target], speed_mps=self.settings.takeoff_speed_mps,
                yaws_rad=[self.yaw, self.yaw], start_s=self.t,
            )  # fmt: skip
            self._add(Leg(traj, self.t, self.t + traj.duration_s))
        if seq is not None:
            self._mark(seq, target)
        self.pos = target

    def cruise_to(self, point: Vec3, yaw_rad: float | None = None, *, seq: int | None = None) -> None:
        last, last_yaw = (self.chain[-1][0], self.chain[-1][1]) if self.chain else (self.pos, self.yaw)
        yaw = last_yaw if yaw_rad is None else yaw_rad
        if math.dist(last, point) < 0.05:
            if seq is not None:
                if self.chain:
                    self.chain[-1] = (self.chain[-1][0], self.chain[-1][1], seq)
                else:
                    self._mark(seq, point)
            return
        self.chain.append((point, yaw, seq))

    def descend(self) -> None:
        self.flush()
        target = (self.pos[0], self.pos[1], -DESCENT_BELOW_GROUND_M)
        traj = MinimumSnapWaypoints(
            [self.pos, target], speed_mps=self.settings.land_speed_mps, yaws_rad=[self.yaw, self.yaw],
            start_s=self.t,
        )  # fmt: skip
        self._add(Leg(traj, self.t, math.inf, descent=True))
        self.pos = target

    def flush(self) -> None:
        if not self.chain:
            return
        points = [self.pos] + [p for p, _, _ in self.chain]
        yaws = [self.yaw] + [y for _, y, _ in self.chain]
        traj = MinimumJerkWaypoints(
            points, speed_mps=self.settings.cruise_speed_mps, yaws_rad=yaws, start_s=self.t
        )
        leg = Leg(traj, self.t, self.t + traj.duration_s)
        for k, (point, _, seq) in enumerate(self.chain):
            if seq is not None:
                leg.items.append((seq, traj.times[k + 1], point))
        self._add(leg)
        self.pos, self.yaw = points[-1], yaws[-1]
        self.chain = []

    def _mark(self, seq: int, point: Vec3) -> None:
        if self.legs:
            self.legs[-1].items.append((seq, self.legs[-1].end_s, point))
        else:  # already there: reached at once
            self.legs.append(Leg(Hold(point, self.yaw), self.t, self.t, items=[(seq, self.t, point)]))

    def _add(self, leg: Leg) -> None:
        self.legs.append(leg)
        self.t = leg.end_s

    def build(self) -> Plan:
        self.flush()
        if not self.legs:
            self.legs.append(Leg(Hold(self.pos, self.yaw), self.t, self.t))
        return Plan(self.legs, end_yaw_rad=self.yaw)


class LandDetector:
    """Landed when low, slow and (armed) pushing less than the hover thrust, for `LANDED_HOLD_S`.

    In the air again when higher than `GROUND_HEIGHT_M` or climbing faster than 0.3 m/s. The ground is
    known (z = 0), so a vehicle hovering above `GROUND_HEIGHT_M` is never taken for landed.
    """

    def __init__(self) -> None:
        self.landed = True
        self._since_s: float | None = None

    def reset(self, *, landed: bool) -> None:
        self.landed = landed
        self._since_s = None

    def update(self, t_s: float, pos: Vec3, vel: Vec3, *, low_thrust: bool) -> bool:
        speed_xy = math.hypot(vel[0], vel[1])
        if self.landed:
            if pos[2] > GROUND_HEIGHT_M or vel[2] > 0.3:
                self.landed, self._since_s = False, None
            return self.landed
        if pos[2] < GROUND_HEIGHT_M and abs(vel[2]) < 0.3 and speed_xy < 0.5 and low_thrust:
            if self._since_s is None:
                self._since_s = t_s
            elif t_s - self._since_s >= LANDED_HOLD_S:
                self.landed = True
        else:
            self._since_s = None
        return self.landed


class Battery:
    """A simple energy model: the electrical power of each motor at the steady state of eq. 8 for its
    command, drawn from a pack whose open-circuit voltage falls linearly with the charge used."""

    def __init__(self, motor: Motor, settings: FlightSettings) -> None:
        self.motor = motor
        self.settings = settings
        self.reset()

    def reset(self) -> None:
        self.used_mah = 0.0
        self.energy_j = 0.0
        self.current_a = 0.0
        self.voltage_v = self.settings.battery_cells * self.settings.battery_v_charged

    @property
    def remaining(self) -> float:
        """State of charge in [0, 1]."""
        return max(0.0, 1.0 - self.used_mah / max(self.settings.battery_capacity_mah, 1e-9))

    def draw(self, controls: Sequence[float], dt_s: float) -> None:
        m = self.motor
        damping = m.torque_constant_nm_per_a**2 / m.resistance_ohm
        gain = m.torque_constant_nm_per_a / m.resistance_ohm
        c = m.drag_coeff_nm_per_rad2_s2
        power = 0.0
        for control in controls:
            u = min(max(control, 0.0), 1.0) * m.voltage_max_v
            # steady state of eq. 8: c·ω² + (kr²/ρ)·ω − (kr/ρ)·u = 0
            omega = (-damping + math.sqrt(damping * damping + 4.0 * c * gain * u)) / (2.0 * c)
            power += u * (u - m.torque_constant_nm_per_a * omega) / m.resistance_ohm
        s = self.settings
        open_circuit = s.battery_cells * (
            s.battery_v_empty + (s.battery_v_charged - s.battery_v_empty) * self.remaining
        )
        self.current_a = power / max(open_circuit, 1e-6)
        self.voltage_v = max(0.0, open_circuit - BATTERY_RESISTANCE_OHM * self.current_a)
        self.used_mah += self.current_a * dt_s / 3.6
        self.energy_j += power * dt_s


class Commander:
    """Arming, modes and the reference the controller tracks; see the module docstring."""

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
        self._t_s = 0.0
        self._pos: Vec3 = (0.0, 0.0, 0.0)
        self._yaw = 0.0
        self._ticks = 0
        self.last_reference: ReferencePoint | None = None

    # ------------------------------------------------------------------ state

    @property
    def landed(self) -> bool:
        return self.detector.landed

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
            if self._armed_ground_since_s is None:
                self._armed_ground_since_s = t_s
            elif t_s - self._armed_ground_since_s >= self.settings.disarm_preflight_s:
                self._disarm("no take-off")
        else:
            self._armed_ground_since_s = None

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

    # ------------------------------------------------------------------ requests (checked now, run next tick)

    def arm(self, *, force: bool = False) -> Outcome:
        if self.armed:
            return ACCEPTED
        if not self.landed and not force:
            return Outcome(False, "Arming denied: the vehicle is not on the ground")
        if self.mode not in (MODE_LOITER, MODE_MISSION, MODE_TAKEOFF, MODE_OFFBOARD):
            return Outcome(False, f"Arming denied: not in {self.mode}")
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

    # ------------------------------------------------------------------ applying requests at a tick

    def _apply(self, request: tuple[str, Any]) -> None:
        kind, arg = request
        by_gcs = arg != "failsafe"
        pos, yaw = self._pos, self._yaw
        if kind == "arm":
            self.armed = True
            self.home_enu_m = (pos[0], pos[1], 0.0)
            self._armed_ground_since_s = None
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
            b = _PlanBuilder(self._t_s, pos, yaw, self.settings)
            b.climb(self.home_enu_m[2] + arg)
            self._set_plan(b.build(), MODE_TAKEOFF, by_gcs)
        elif kind == "land":
            b = _PlanBuilder(self._t_s, pos, yaw, self.settings)
            b.descend()
            self._set_plan(b.build(), MODE_LAND, by_gcs)
        elif kind == "rtl":
            self._set_plan(self._rtl_plan(pos, yaw), MODE_RTL, by_gcs)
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

    def _rtl_plan(self, pos: Vec3, yaw: float) -> Plan:
        b = _PlanBuilder(self._t_s, pos, yaw, self.settings)
        self._rtl_legs(b)
        return b.build()

    def _rtl_legs(self, b: _PlanBuilder, seq: int | None = None) -> None:
        hx, hy, hz = self.home_enu_m
        x, y, z = b.chain[-1][0] if b.chain else b.pos
        if math.hypot(x - hx, y - hy) > self.settings.acceptance_radius_m:
            alt = max(z, hz + self.settings.rtl_return_alt_m)
            b.flush()
            b.climb(alt)  # stops at the top: a climb blended into the cruise would overshoot it
            b.cruise_to((hx, hy, alt))
        b.descend()

    def _fly_mission(self, first: int) -> None:
        b = _PlanBuilder(self._t_s, self._pos, self._yaw, self.settings)
        landing_item = None
        items = self.mission[first:]
        if self.landed and (not items or items[0].command != NAV_TAKEOFF):
            target = items[0].pos_enu_m[2] if items and items[0].pos_enu_m is not None else 0.0
            b.climb(max(self.home_enu_m[2] + self.settings.takeoff_alt_m, target))
        for item in items:
            here = b.chain[-1][0] if b.chain else b.pos
            if item.command == NAV_TAKEOFF:
                z = item.pos_enu_m[2] if item.pos_enu_m is not None else self.settings.takeoff_alt_m
                b.climb(z, seq=item.seq)
            elif item.command == NAV_WAYPOINT and item.pos_enu_m is not None:
                b.cruise_to(item.pos_enu_m, item.yaw_rad, seq=item.seq)
            elif item.command == NAV_LAND:
                if item.pos_enu_m is not None:
                    b.cruise_to((item.pos_enu_m[0], item.pos_enu_m[1], here[2]), item.yaw_rad)
                b.descend()
                landing_item = item.seq
                break
            elif item.command == NAV_RETURN_TO_LAUNCH:
                self._rtl_legs(b)
                landing_item = item.seq
                break
        plan = b.build()
        plan.landing_item = landing_item
        self.mission_current = first
        self._set_plan(plan, MODE_MISSION, True)

    def mission_position(
        self, lat_deg: float, lon_deg: float, alt_m: float, *, relative: bool, home: frames.GeoPoint
    ) -> Vec3:
        """An item's ENU position (``home`` is the geodetic point of the ENU origin)."""
        east, north, up = frames.geodetic_to_enu(home, frames.GeoPoint(lat_deg, lon_deg, alt_m))
        z = alt_m + self.home_enu_m[2] if relative else up
        return (east, north, z)
