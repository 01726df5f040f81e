"""Reference trajectories: eq. 60's spiral and its analytic derivatives, hover, smooth waypoints."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.trajectories import (
    Hover,
    MinimumJerkWaypoints,
    MinimumSnapWaypoints,
    Spiral,
    from_params,
)
from quav_sitl.contracts.params import load_scenario

DERIVS = ("pos_enu_m", "vel_enu_mps", "acc_enu_mps2", "jerk_enu_mps3", "snap_enu_mps4")


def _central(traj, t: float, name: str, h: float = 1e-4) -> np.ndarray:
    return (np.array(getattr(traj.sample(t + h), name)) - np.array(getattr(traj.sample(t - h), name))) / (
        2 * h
    )


def test_spiral_is_eq_60() -> None:
    traj = from_params(load_scenario("paper-time-varying").reference)
    for t in (0.0, 3.0, 17.5, 60.0):
        ref = traj.sample(t)
        np.testing.assert_allclose(ref.pos_enu_m, (0.5 * math.cos(t / 2), 0.5 * math.sin(t / 2), 2 + t / 10))
        assert ref.yaw_rad == pytest.approx(math.pi / 3)


@pytest.mark.parametrize("t", [0.3, 5.0, 41.7])
def test_spiral_derivatives_are_consistent(t: float) -> None:
    traj = Spiral()
    for lower, upper in itertools.pairwise(DERIVS):
        np.testing.assert_allclose(_central(traj, t, lower), getattr(traj.sample(t), upper), atol=1e-6)


def test_hover() -> None:
    ref = Hover(pos_enu_m=(1.0, 2.0, 3.0), yaw_rad=0.5).sample(12.0)
    assert ref.pos_enu_m == (1.0, 2.0, 3.0)
    assert ref.vel_enu_mps == (0.0, 0.0, 0.0)
    assert ref.yaw_rad == 0.5


POINTS = [(0.0, 0.0, 1.0), (2.0, 0.0, 1.5), (2.0, 3.0, 2.0), (-1.0, 1.0, 1.0)]
YAWS = [0.0, 1.0, 3.0, -2.9]  # 3.0 → −2.9 must take the short way round


def test_waypoints_pass_through_points_at_rest() -> None:
    traj = MinimumSnapWaypoints(POINTS, speed_mps=1.0, yaws_rad=YAWS)
    for p, t, yaw in zip(POINTS, traj.times, YAWS, strict=True):
        ref = traj.sample(t)
        np.testing.assert_allclose(ref.pos_enu_m, p, atol=1e-12)
        np.testing.assert_allclose(ref.vel_enu_mps, 0.0, atol=1e-12)
        np.testing.assert_allclose(ref.acc_enu_mps2, 0.0, atol=1e-12)
        assert math.cos(ref.yaw_rad - yaw) == pytest.approx(1.0)


def test_waypoints_continuous_up_to_jerk_and_respect_speed() -> None:
    traj = MinimumSnapWaypoints(POINTS, speed_mps=1.0, yaws_rad=YAWS)
    ts = np.linspace(traj.times[0] - 0.5, traj.times[-1] + 0.5, 20001)
    samples = [traj.sample(float(t)) for t in ts]
    for name in DERIVS[:4]:
        arr = np.array([getattr(s, name) for s in samples])
        assert np.max(np.abs(np.diff(arr, axis=0))) < 0.01, name  # no jumps anywhere
    speed = np.linalg.norm([s.vel_enu_mps for s in samples], axis=1)
    assert speed.max() <= 1.0 + 1e-9
    yaw = np.unwrap([s.yaw_rad for s in samples])
    assert np.max(np.abs(np.diff(yaw))) < 0.01
    assert abs(yaw[-1] - yaw[0] - (1.0 + 2.0 + (2 * math.pi - 5.9))) < 1e-6  # short way: +0.383 rad


@settings(max_examples=50, deadline=None)
@given(t=st.floats(0.01, 15.0))
def test_waypoint_derivatives_are_consistent(t: float) -> None:
    traj = MinimumSnapWaypoints(POINTS, speed_mps=1.0, yaws_rad=YAWS)
    if min(abs(t - k) for k in traj.times) < 1e-3:
        return
    for lower, upper in itertools.pairwise(DERIVS):
        np.testing.assert_allclose(
            _central(traj, t, lower, 1e-5), getattr(traj.sample(t), upper), atol=2e-3, rtol=1e-3
        )
    h = 1e-5
    dyaw = (traj.sample(t + h).yaw_rad - traj.sample(t - h).yaw_rad) / (2 * h)
    assert dyaw == pytest.approx(traj.sample(t).yaw_rate_rad_s, abs=1e-4)


def test_waypoints_reject_bad_input() -> None:
    with pytest.raises(ValueError, match="needs at least 2 points, got 1"):
        MinimumSnapWaypoints([(0.0, 0.0, 0.0)], speed_mps=1.0)
    with pytest.raises(ValueError, match=r"speed_mps must be > 0, got 0\.0"):
        MinimumSnapWaypoints(POINTS, speed_mps=0.0)


def test_minimum_jerk_flies_through_waypoints() -> None:
    traj = MinimumJerkWaypoints(POINTS, speed_mps=1.0, yaws_rad=YAWS)
    for i, (p, t) in enumerate(zip(POINTS, traj.times, strict=True)):
        ref = traj.sample(t)
        np.testing.assert_allclose(ref.pos_enu_m, p, atol=1e-9)
        np.testing.assert_allclose(ref.acc_enu_mps2, 0.0, atol=1e-9)
        speed = float(np.linalg.norm(ref.vel_enu_mps))
        assert (speed > 0.3) if 0 < i < len(POINTS) - 1 else (speed < 1e-9)  # no stop inside
    ts = np.linspace(traj.times[0] - 0.5, traj.times[-1] + 0.5, 20001)
    samples = [traj.sample(float(t)) for t in ts]
    for name in DERIVS[:3]:  # position, velocity, acceleration continuous
        arr = np.array([getattr(s, name) for s in samples])
        assert np.max(np.abs(np.diff(arr, axis=0))) < 0.01, name
    yaw = np.unwrap([s.yaw_rad for s in samples])
    assert np.max(np.abs(np.diff(yaw))) < 0.01
    assert np.max(np.abs(np.diff([s.yaw_rate_rad_s for s in samples]))) < 0.01
    assert max(np.linalg.norm(s.vel_enu_mps) for s in samples) < 1.05  # cruise 1 m/s
    assert traj.duration_s < MinimumSnapWaypoints(POINTS, speed_mps=1.0).duration_s


@settings(max_examples=50, deadline=None)
@given(t=st.floats(0.01, 12.0))
def test_minimum_jerk_derivatives_are_consistent(t: float) -> None:
    traj = MinimumJerkWaypoints(POINTS, speed_mps=1.0, yaws_rad=YAWS)
    if min(abs(t - k) for k in traj.times) < 1e-3 or t > traj.times[-1]:
        return
    for lower, upper in itertools.pairwise(DERIVS):
        np.testing.assert_allclose(
            _central(traj, t, lower, 1e-5), getattr(traj.sample(t), upper), atol=2e-3, rtol=1e-3
        )


def test_scenario_waypoints_use_minimum_jerk() -> None:
    from quav_sitl.contracts.params import WaypointsReference

    ref = WaypointsReference(kind="waypoints", points_enu_m=((0.0, 0.0, 1.0), (1.0, 0.0, 1.0)), speed_mps=0.5)
    assert isinstance(from_params(ref), MinimumJerkWaypoints)
