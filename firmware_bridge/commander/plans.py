"""The references the commander hands the controller: hold, offboard following and the planned modes.

`Hold` (AUTO.LOITER), `SetpointFollower` (OFFBOARD, fed `Setpoint`s) and `Plan`, built by `takeoff_plan`,
`land_plan`, `rtl_plan` and `mission_plan` (AUTO.TAKEOFF, AUTO.LAND, AUTO.RTL, AUTO.MISSION from
`Waypoint` mission items). Each has ``sample(t_s) -> ReferencePoint``.

Plans are legs of `firmware_bridge.trajectories` trajectories laid end to end in sim time. The ground is
the plane z = 0 of the ENU world; home is the point on it below the vehicle when it arms (or where a run
starts airborne). A descent aims 0.5 m below the ground so that the vehicle settles on it with the
thrust falling, which is what the land detector looks for.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from firmware_bridge.control.protocol import ReferencePoint, Vec3
from firmware_bridge.settings import FlightSettings
from firmware_bridge.trajectories import MinimumJerkWaypoints, MinimumSnapWaypoints, Trajectory

DESCENT_BELOW_GROUND_M = 0.5

# MAV_CMD_NAV_* as mission items carry them
NAV_WAYPOINT = 16
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22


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


# ------------------------------------------------------------------ the plans of the modes


def takeoff_plan(t0_s: float, pos: Vec3, yaw_rad: float, height_m: float, settings: FlightSettings) -> Plan:
    """AUTO.TAKEOFF: a vertical climb from ``pos`` to the height ``height_m`` (ENU z), then hold."""
    b = _PlanBuilder(t0_s, pos, yaw_rad, settings)
    b.climb(height_m)
    return b.build()


def land_plan(t0_s: float, pos: Vec3, yaw_rad: float, settings: FlightSettings) -> Plan:
    """AUTO.LAND: a descent from ``pos`` to the ground below it."""
    b = _PlanBuilder(t0_s, pos, yaw_rad, settings)
    b.descend()
    return b.build()


def rtl_plan(t0_s: float, pos: Vec3, yaw_rad: float, home_enu_m: Vec3, settings: FlightSettings) -> Plan:
    """AUTO.RTL: climb to RTL_RETURN_ALT, fly home at MPC_XY_CRUISE, land (near home: land at once)."""
    b = _PlanBuilder(t0_s, pos, yaw_rad, settings)
    _rtl_legs(b, home_enu_m, settings)
    return b.build()


def _rtl_legs(b: _PlanBuilder, home_enu_m: Vec3, settings: FlightSettings) -> None:
    hx, hy, hz = home_enu_m
    x, y, z = b.chain[-1][0] if b.chain else b.pos
    if math.hypot(x - hx, y - hy) > settings.acceptance_radius_m:
        alt = max(z, hz + settings.rtl_return_alt_m)
        b.flush()
        b.climb(alt)  # stops at the top: a climb blended into the cruise would overshoot it
        b.cruise_to((hx, hy, alt))
    b.descend()


def mission_plan(
    t0_s: float,
    pos: Vec3,
    yaw_rad: float,
    items: Sequence[Waypoint],
    *,
    landed: bool,
    home_enu_m: Vec3,
    settings: FlightSettings,
) -> Plan:
    """AUTO.MISSION: ``items`` (the mission from the item to fly first) in order, a take-off first if
    ``landed`` and the first is none; a LAND or RTL item ends it and is its ``landing_item``."""
    b = _PlanBuilder(t0_s, pos, yaw_rad, settings)
    landing_item = None
    if landed and (not items or items[0].command != NAV_TAKEOFF):
        target = items[0].pos_enu_m[2] if items and items[0].pos_enu_m is not None else 0.0
        b.climb(max(home_enu_m[2] + settings.takeoff_alt_m, target))
    for item in items:
        here = b.chain[-1][0] if b.chain else b.pos
        if item.command == NAV_TAKEOFF:
            z = item.pos_enu_m[2] if item.pos_enu_m is not None else settings.takeoff_alt_m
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
            _rtl_legs(b, home_enu_m, settings)
            landing_item = item.seq
            break
    plan = b.build()
    plan.landing_item = landing_item
    return plan
