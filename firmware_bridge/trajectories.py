"""Reference trajectories as flat outputs: position and its derivatives up to snap, yaw and its rate
and acceleration (`ReferencePoint`).

- `Spiral`: eq. 60, P_d = centre + r·(cos ωt, sin ωt, 0) + (0, 0, v_z·t), with analytic derivatives;
- `Hover`: a fixed setpoint;
- `MinimumSnapWaypoints`: a piecewise 7th-order polynomial through waypoints, each segment a
  rest-to-rest minimum-snap (in the sense of the classic closed form) blend whose velocity,
  acceleration and jerk vanish at each waypoint, so that position, velocity, acceleration and jerk are
  continuous everywhere; yaw follows the same blend between waypoint yaws. Segment durations come
  from the cruise speed with the blend's peak-speed factor (35/16) taken into account. It stops at
  every waypoint.
- `MinimumJerkWaypoints`: flies through the interior waypoints without stopping: one quintic
  (minimum-jerk) per segment, matching position, velocity and acceleration at both ends, so
  position, velocity, acceleration and yaw (with its rate) are continuous (jerk jumps at the
  waypoints). Interior velocities are the cruise speed along the bisector of the two adjacent legs,
  scaled by cos of half the turn (a full stop at a reversal); accelerations there are zero; the ends
  are at rest.

`from_params(reference)` builds one from a scenario's ``[reference]`` table (waypoints:
`MinimumJerkWaypoints`).

- `Setpoints`: a fixed setpoint that jumps to the next at given times (a step response's reference);
- `Shifted`: another trajectory moved by a constant ENU offset: how a scenario's references anchored at
  the start point are put into the firmware's frame (`firmware_bridge.estimation.frame`).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from firmware_bridge.control.protocol import ReferencePoint, Vec3
from quav_sitl.contracts.params import HoverReference, Reference, SpiralReference, WaypointsReference


class Trajectory(Protocol):
    def sample(self, t_s: float) -> ReferencePoint: ...


@dataclass(frozen=True)
class Spiral:
    """Eq. 60: [0.5·cos(t/2), 0.5·sin(t/2), 2 + t/10] with the paper's values, ψ_d constant."""

    radius_m: float = 0.5
    omega_rad_s: float = 0.5
    center_enu_m: Vec3 = (0.0, 0.0, 2.0)
    climb_mps: float = 0.1
    yaw_rad: float = math.pi / 3

    def sample(self, t_s: float) -> ReferencePoint:
        r, w = self.radius_m, self.omega_rad_s
        c, s = math.cos(w * t_s), math.sin(w * t_s)
        cx, cy, cz = self.center_enu_m
        rw, rw2, rw3, rw4 = r * w, r * w * w, r * w**3, r * w**4
        return ReferencePoint(
            pos_enu_m=(cx + r * c, cy + r * s, cz + self.climb_mps * t_s),  # (eq. 60)
            vel_enu_mps=(-rw * s, rw * c, self.climb_mps),  # (eq. 60) differentiated analytically
            acc_enu_mps2=(-rw2 * c, -rw2 * s, 0.0),
            jerk_enu_mps3=(rw3 * s, -rw3 * c, 0.0),
            snap_enu_mps4=(rw4 * c, rw4 * s, 0.0),
            yaw_rad=self.yaw_rad,
        )


@dataclass(frozen=True)
class Hover:
    pos_enu_m: Vec3
    yaw_rad: float = 0.0

    def sample(self, t_s: float) -> ReferencePoint:
        return ReferencePoint(pos_enu_m=self.pos_enu_m, yaw_rad=self.yaw_rad)


@dataclass(frozen=True)
class Setpoints:
    """``points_enu_m[k]`` from ``times_s[k]`` on (``times_s[0]`` = 0), yaw ``yaw_rad``: steps, unsmoothed."""

    times_s: tuple[float, ...]
    points_enu_m: tuple[Vec3, ...]
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if not self.times_s or len(self.times_s) != len(self.points_enu_m) or self.times_s[0] != 0.0:
            raise ValueError("Setpoints: as many times as points, the first time 0")
        if any(b <= a for a, b in zip(self.times_s, self.times_s[1:], strict=False)):
            raise ValueError("Setpoints: times must increase")

    def sample(self, t_s: float) -> ReferencePoint:
        k = max(0, bisect.bisect_right(self.times_s, t_s) - 1)
        return ReferencePoint(pos_enu_m=self.points_enu_m[k], yaw_rad=self.yaw_rad)


@dataclass(frozen=True)
class Shifted:
    """``inner`` moved by ``offset_enu_m`` (positions only: the derivatives of a constant shift are 0)."""

    inner: Trajectory
    offset_enu_m: Vec3

    def sample(self, t_s: float) -> ReferencePoint:
        r = self.inner.sample(t_s)
        p, o = r.pos_enu_m, self.offset_enu_m
        return dataclasses.replace(r, pos_enu_m=(p[0] + o[0], p[1] + o[1], p[2] + o[2]))


def shifted(trajectory: Trajectory, offset_enu_m: Vec3) -> Trajectory:
    """``trajectory`` moved by ``offset_enu_m``; the very same object when the offset is exactly zero (the
    identity path: not one float changes)."""
    if offset_enu_m == (0.0, 0.0, 0.0):
        return trajectory
    return Shifted(trajectory, (float(offset_enu_m[0]), float(offset_enu_m[1]), float(offset_enu_m[2])))


def _blend(tau: float) -> tuple[float, float, float, float, float]:
    """s(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷ on [0, 1] and its first four derivatives in τ: 0 → 1 with
    zero velocity, acceleration and jerk at both ends."""
    t2 = tau * tau
    t3 = t2 * tau
    t4 = t3 * tau
    s = t4 * (35.0 - 84.0 * tau + 70.0 * t2 - 20.0 * t3)
    d1 = t3 * (140.0 - 420.0 * tau + 420.0 * t2 - 140.0 * t3)
    d2 = t2 * (420.0 - 1680.0 * tau + 2100.0 * t2 - 840.0 * t3)
    d3 = tau * (840.0 - 5040.0 * tau + 8400.0 * t2 - 4200.0 * t3)
    d4 = 840.0 - 10080.0 * tau + 25200.0 * t2 - 16800.0 * t3
    return s, d1, d2, d3, d4


_PEAK_SPEED_FACTOR = 35.0 / 16.0  # max of s'(τ), at τ = 1/2


class MinimumSnapWaypoints:
    """Rest-to-rest smooth segments through waypoints (continuous up to jerk, yaw included)."""

    def __init__(
        self,
        points_enu_m: Sequence[Vec3],
        *,
        speed_mps: float,
        yaws_rad: Sequence[float] | None = None,
        start_s: float = 0.0,
        min_segment_s: float = 1.0,
    ) -> None:
        if len(points_enu_m) < 2:
            raise ValueError(f"needs at least 2 points, got {len(points_enu_m)}")
        if not speed_mps > 0:
            raise ValueError(f"speed_mps must be > 0, got {speed_mps!r}")
        self.points = [tuple(float(c) for c in p) for p in points_enu_m]
        if yaws_rad is None:
            yaws_rad = [0.0] * len(self.points)
        if len(yaws_rad) != len(self.points):
            raise ValueError(f"yaws_rad has {len(yaws_rad)} entries but there are {len(self.points)} points")
        # unwrap so that each yaw segment takes the short way round
        unwrapped = [float(yaws_rad[0])]
        for y in yaws_rad[1:]:
            prev = unwrapped[-1]
            unwrapped.append(prev + (float(y) - prev + math.pi) % (2 * math.pi) - math.pi)
        self.yaws = unwrapped
        self.times = [start_s]
        for a, b in zip(self.points[:-1], self.points[1:], strict=True):
            length = math.dist(a, b)
            self.times.append(self.times[-1] + max(min_segment_s, _PEAK_SPEED_FACTOR * length / speed_mps))

    @property
    def duration_s(self) -> float:
        return self.times[-1] - self.times[0]

    def sample(self, t_s: float) -> ReferencePoint:
        if t_s <= self.times[0]:
            return ReferencePoint(pos_enu_m=self.points[0], yaw_rad=self.yaws[0])  # type: ignore[arg-type]
        if t_s >= self.times[-1]:
            return ReferencePoint(pos_enu_m=self.points[-1], yaw_rad=self.yaws[-1])  # type: ignore[arg-type]
        k = bisect.bisect_right(self.times, t_s) - 1
        t0, t1 = self.times[k], self.times[k + 1]
        big_t = t1 - t0
        s, d1, d2, d3, d4 = _blend((t_s - t0) / big_t)
        a, b = self.points[k], self.points[k + 1]
        delta = [b[i] - a[i] for i in range(3)]
        k1, k2, k3, k4 = 1 / big_t, 1 / big_t**2, 1 / big_t**3, 1 / big_t**4
        dy = self.yaws[k + 1] - self.yaws[k]
        yaw = self.yaws[k] + s * dy
        return ReferencePoint(
            pos_enu_m=(a[0] + s * delta[0], a[1] + s * delta[1], a[2] + s * delta[2]),
            vel_enu_mps=(d1 * k1 * delta[0], d1 * k1 * delta[1], d1 * k1 * delta[2]),
            acc_enu_mps2=(d2 * k2 * delta[0], d2 * k2 * delta[1], d2 * k2 * delta[2]),
            jerk_enu_mps3=(d3 * k3 * delta[0], d3 * k3 * delta[1], d3 * k3 * delta[2]),
            snap_enu_mps4=(d4 * k4 * delta[0], d4 * k4 * delta[1], d4 * k4 * delta[2]),
            yaw_rad=(yaw + math.pi) % (2 * math.pi) - math.pi,
            yaw_rate_rad_s=d1 * k1 * dy,
            yaw_acc_rad_s2=d2 * k2 * dy,
        )


def _quintic(
    p0: float, v0: float, a0: float, p1: float, v1: float, a1: float, big_t: float
) -> tuple[float, ...]:
    """Coefficients c0..c5 of the quintic with the given position, velocity, acceleration at 0 and T."""
    t = big_t
    t2, t3, t4, t5 = t * t, t**3, t**4, t**5
    c0, c1, c2 = p0, v0, 0.5 * a0
    # remaining conditions at T, solved in closed form
    d0 = p1 - (c0 + c1 * t + c2 * t2)
    d1 = v1 - (c1 + 2 * c2 * t)
    d2 = a1 - 2 * c2
    c3 = (20 * d0 - 8 * d1 * t + d2 * t2) / (2 * t3)
    c4 = (-30 * d0 + 14 * d1 * t - 2 * d2 * t2) / (2 * t4)
    c5 = (12 * d0 - 6 * d1 * t + d2 * t2) / (2 * t5)
    return c0, c1, c2, c3, c4, c5


def _eval_quintic(c: tuple[float, ...], tau: float) -> tuple[float, float, float, float, float]:
    c0, c1, c2, c3, c4, c5 = c
    p = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
    v = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
    a = 2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5))
    j = 6 * c3 + tau * (24 * c4 + tau * 60 * c5)
    s = 24 * c4 + tau * 120 * c5
    return p, v, a, j, s


class MinimumJerkWaypoints:
    """Quintic segments through waypoints, not stopping at interior ones (continuous up to acceleration)."""

    def __init__(
        self,
        points_enu_m: Sequence[Vec3],
        *,
        speed_mps: float,
        yaws_rad: Sequence[float] | None = None,
        start_s: float = 0.0,
        min_segment_s: float = 1.0,
    ) -> None:
        rest = MinimumSnapWaypoints(points_enu_m, speed_mps=speed_mps, yaws_rad=yaws_rad, start_s=start_s)
        pts, yaws = rest.points, rest.yaws
        n = len(pts)
        vels: list[Vec3] = [(0.0, 0.0, 0.0)] * n
        for i in range(1, n - 1):
            a = [pts[i][k] - pts[i - 1][k] for k in range(3)]
            b = [pts[i + 1][k] - pts[i][k] for k in range(3)]
            la, lb = math.sqrt(sum(x * x for x in a)), math.sqrt(sum(x * x for x in b))
            if la < 1e-9 or lb < 1e-9:
                continue
            ua, ub = [x / la for x in a], [x / lb for x in b]
            bis = [ua[k] + ub[k] for k in range(3)]
            lbis = math.sqrt(sum(x * x for x in bis))
            if lbis < 1e-9:  # a reversal: stop there
                continue
            cos_half = lbis / 2.0  # |ua + ub| / 2 = cos(turn / 2)
            vels[i] = tuple(speed_mps * cos_half * x / lbis for x in bis)  # type: ignore[assignment]
        # durations: the chord at the cruise speed, with the quintic's peak-speed factor (15/8) for
        # rest-to-rest legs; then each leg is stretched until its sampled peak speed is within 2 % of
        # the cruise speed (a turning leg flown at speed bulges and would overshoot it)
        self.times = [start_s]
        for i in range(n - 1):
            length = math.dist(pts[i], pts[i + 1])
            at_rest = (vels[i] == (0.0, 0.0, 0.0)) + (vels[i + 1] == (0.0, 0.0, 0.0))
            big_t = max(min_segment_s, (1.0 + 0.4375 * at_rest) * length / speed_mps)
            for _ in range(8):
                coeffs = [
                    _quintic(pts[i][k], vels[i][k], 0.0, pts[i + 1][k], vels[i + 1][k], 0.0, big_t)
                    for k in range(3)
                ]
                peak = max(
                    math.sqrt(sum(_eval_quintic(c, big_t * j / 32)[1] ** 2 for c in coeffs))
                    for j in range(33)
                )
                if peak <= 1.02 * speed_mps:
                    break
                big_t *= peak / speed_mps
            self.times.append(self.times[-1] + big_t)
        yaw_rates = [0.0] * n
        for i in range(1, n - 1):
            t_prev = self.times[i] - self.times[i - 1]
            t_next = self.times[i + 1] - self.times[i]
            yaw_rates[i] = 0.5 * ((yaws[i] - yaws[i - 1]) / t_prev + (yaws[i + 1] - yaws[i]) / t_next)
        self.points, self.yaws = pts, yaws
        self.segments = []
        for i in range(n - 1):
            big_t = self.times[i + 1] - self.times[i]
            axes = tuple(
                _quintic(pts[i][k], vels[i][k], 0.0, pts[i + 1][k], vels[i + 1][k], 0.0, big_t)
                for k in range(3)
            )
            yaw = _quintic(yaws[i], yaw_rates[i], 0.0, yaws[i + 1], yaw_rates[i + 1], 0.0, big_t)
            self.segments.append((axes, yaw))

    @property
    def duration_s(self) -> float:
        return self.times[-1] - self.times[0]

    def sample(self, t_s: float) -> ReferencePoint:
        if t_s <= self.times[0]:
            return ReferencePoint(pos_enu_m=self.points[0], yaw_rad=self.yaws[0])  # type: ignore[arg-type]
        if t_s >= self.times[-1]:
            return ReferencePoint(pos_enu_m=self.points[-1], yaw_rad=self.yaws[-1])  # type: ignore[arg-type]
        k = bisect.bisect_right(self.times, t_s) - 1
        tau = t_s - self.times[k]
        axes, yaw_c = self.segments[k]
        x = _eval_quintic(axes[0], tau)
        y = _eval_quintic(axes[1], tau)
        z = _eval_quintic(axes[2], tau)
        yw = _eval_quintic(yaw_c, tau)
        return ReferencePoint(
            pos_enu_m=(x[0], y[0], z[0]),
            vel_enu_mps=(x[1], y[1], z[1]),
            acc_enu_mps2=(x[2], y[2], z[2]),
            jerk_enu_mps3=(x[3], y[3], z[3]),
            snap_enu_mps4=(x[4], y[4], z[4]),
            yaw_rad=(yw[0] + math.pi) % (2 * math.pi) - math.pi,
            yaw_rate_rad_s=yw[1],
            yaw_acc_rad_s2=yw[2],
        )


def from_params(reference: Reference) -> Trajectory:
    """The trajectory a scenario's ``[reference]`` table describes."""
    if isinstance(reference, SpiralReference):
        return Spiral(
            radius_m=reference.radius_m,
            omega_rad_s=reference.omega_rad_s,
            center_enu_m=reference.center_enu_m,
            climb_mps=reference.climb_mps,
            yaw_rad=reference.yaw_rad,
        )
    if isinstance(reference, HoverReference):
        return Hover(pos_enu_m=reference.pos_enu_m, yaw_rad=reference.yaw_rad)
    if isinstance(reference, WaypointsReference):
        return MinimumJerkWaypoints(
            reference.points_enu_m,
            speed_mps=reference.speed_mps,
            yaws_rad=[reference.yaw_rad] * len(reference.points_enu_m),
        )
    raise TypeError(f"unknown reference {reference!r}")
