"""The commander: take-off, landing, return, missions and offboard flown on the real plant in process.

Each flight drives the plant's `SimulatorCore` and the firmware's `FlightSoftware` through the loopback
MAVLink link (as `quav controller` is driven over TCP) and calls the commander's requests at given sim
times, as a ground station would between ticks; what is asserted is the plant's truth.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pytest

from firmware_bridge import commander as cm
from firmware_bridge.flight import FlightSoftware
from firmware_bridge.lockstep.loopback import drive
from firmware_bridge.settings import FlightSettings
from quav_sitl.contracts.params import load_setup
from quav_sitl.lockstep.core import SimulatorCore


@dataclass
class Flight:
    firmware: FlightSoftware
    samples: list[tuple[float, tuple[float, float, float], str, bool, int]] = field(default_factory=list)
    events: list[tuple[str, Any]] = field(default_factory=list)

    def at(self, t_s: float) -> tuple[float, tuple[float, float, float], str, bool, int]:
        return min(self.samples, key=lambda s: abs(s[0] - t_s))


def fly(
    script: list[tuple[float, Callable[[cm.Commander], Any]]],
    *,
    until_s: float,
    scenario: str = "interactive",
    stop: Callable[[Flight], bool] | None = None,
) -> Flight:
    setup = load_setup(scenario)
    core = SimulatorCore(setup, seed=1)
    firmware = FlightSoftware(setup, telemetry=False)
    flight = Flight(firmware)
    pending = sorted(script, key=lambda x: x[0])

    def on_tick(truth: Any) -> bool:
        c = firmware.commander
        t = core.plant.tick / setup.scenario.rates.control_hz
        while pending and t >= pending[0][0]:
            outcome = pending.pop(0)[1](c)
            assert outcome is None or outcome.accepted, outcome.reason
        flight.events.extend(c.events)
        c.events.clear()
        if truth is None:
            return t >= until_s
        flight.samples.append((t, truth.pos_enu_m, c.mode, c.armed, int(c.landed_state)))
        return t >= until_s or (stop is not None and stop(flight))

    drive(core, firmware, on_tick, truth_every=25)
    return flight


def _texts(flight: Flight) -> list[str]:
    return [text for kind, (sev, text) in ((k, a) for k, a in flight.events if k == "text")]


def test_take_off_hover_then_land_and_disarm() -> None:
    flight = fly(
        [(0.2, lambda c: c.arm()), (0.5, lambda c: c.takeoff()), (10.0, lambda c: c.land())],
        until_s=30.0,
        stop=lambda f: not f.firmware.commander.armed and f.samples[-1][0] > 10,
    )
    _, pos, mode, armed, landed = flight.at(9.5)
    assert mode == cm.MODE_LOITER and armed and landed == cm.LandedState.IN_AIR
    assert abs(pos[2] - FlightSettings().takeoff_alt_m) < 0.15
    assert math.hypot(pos[0], pos[1]) < 0.2
    t_end, pos_end, mode_end, armed_end, landed_end = flight.samples[-1]
    assert not armed_end and landed_end == cm.LandedState.ON_GROUND and mode_end == cm.MODE_LAND
    assert pos_end[2] < 0.1 and math.hypot(pos_end[0], pos_end[1]) < 0.3
    assert "Disarmed (landed)" in _texts(flight)
    assert t_end < 25.0  # 2.5 m at 0.7 m/s (blended), the land detector, COM_DISARM_LAND = 2 s


def test_mission_items_are_reached_in_order_then_it_lands() -> None:
    wps = [
        cm.Waypoint(0, cm.NAV_TAKEOFF, (math.nan, math.nan, 3.0)),
        cm.Waypoint(1, cm.NAV_WAYPOINT, (4.0, 0.0, 3.0)),
        cm.Waypoint(2, cm.NAV_WAYPOINT, (4.0, 4.0, 3.5)),
        cm.Waypoint(3, cm.NAV_WAYPOINT, (0.0, 4.0, 3.0)),
        cm.Waypoint(4, cm.NAV_LAND, None),
    ]

    def start(c: cm.Commander) -> cm.Outcome:
        c.set_mission(wps)
        outcome = c.set_mode(cm.MODE_MISSION)
        assert outcome.accepted, outcome.reason
        return c.arm()

    flight = fly(
        [(0.2, start)], until_s=80.0, stop=lambda f: not f.firmware.commander.armed and f.samples[-1][0] > 5
    )
    reached = [arg for kind, arg in flight.events if kind == "reached"]
    assert reached == [0, 1, 2, 3, 4]
    t_end, pos, _, armed, landed = flight.samples[-1]
    assert not armed and landed == cm.LandedState.ON_GROUND
    assert math.hypot(pos[0] - 0.0, pos[1] - 4.0) < 0.3  # landed where the last waypoint was
    peak = max(s[1][2] for s in flight.samples)
    assert 3.3 < peak < 3.8  # waypoint 2 at 3.5 m, not overshot
    assert t_end < 75.0


def test_return_to_launch_climbs_flies_home_and_lands() -> None:
    settings = FlightSettings()
    flight = fly(
        [
            (0.2, lambda c: c.arm()),
            (0.4, lambda c: c.set_setpoint(cm.Setpoint(pos_enu_m=(6.0, -3.0, 2.0)))),
            (0.5, lambda c: c.takeoff(2.0)),
            (6.0, lambda c: c.offboard()),
            (16.0, lambda c: c.return_to_launch()),
        ],
        until_s=70.0,
        stop=lambda f: not f.firmware.commander.armed and f.samples[-1][0] > 16,
    )
    _, away, mode, *_ = flight.at(15.9)
    assert mode == cm.MODE_OFFBOARD and math.dist(away, (6.0, -3.0, 2.0)) < 0.3
    climbed = max(s[1][2] for s in flight.samples if s[0] > 16)
    assert abs(climbed - settings.rtl_return_alt_m) < 0.3
    _, end, mode, armed, landed = flight.samples[-1]
    assert mode == cm.MODE_RTL and not armed and landed == cm.LandedState.ON_GROUND
    # RTL flies to the home taken at arming: the estimate at 0.2 s, one GPS fix (σ 0.3 m an axis) from
    # the true origin (0.30 m for seed 1). It lands within the estimator's accuracy in flight (≈ 0.1 m)
    # and the touchdown's drift of that home: 0.02-0.4 m over seeds 1-20, 0.08 m for seed 1.
    hx, hy, _ = flight.firmware.commander.home_enu_m
    assert math.hypot(hx, hy) < 0.5
    assert math.hypot(end[0] - hx, end[1] - hy) < 0.5


def test_offboard_follows_setpoints_within_the_speed_limit_and_holds_when_they_stop() -> None:
    target = (3.0, 2.0, 3.0)
    flight = fly(
        [
            (0.2, lambda c: c.arm()),
            (0.5, lambda c: c.takeoff(2.0)),
            (6.0, lambda c: c.set_setpoint(cm.Setpoint(pos_enu_m=target, yaw_rad=0.5))),
            (6.0, lambda c: c.offboard()),
            (14.0, lambda c: c.setpoints_lost()),
        ],
        until_s=18.0,
    )
    _, pos, mode, *_ = flight.at(13.9)
    assert mode == cm.MODE_OFFBOARD and math.dist(pos, target) < 0.2
    leg = [s for s in flight.samples if 6.0 <= s[0] <= 14.0]
    speeds = [math.dist(a[1], b[1]) / (b[0] - a[0]) for a, b in itertools.pairwise(leg)]
    assert max(speeds) < FlightSettings().max_speed_mps * 1.1
    _, held, mode, *_ = flight.samples[-1]
    assert mode == cm.MODE_LOITER and math.dist(held, target) < 0.2
    assert any("offboard setpoints lost" in t for t in _texts(flight))


def test_armed_on_the_ground_without_take_off_disarms_after_com_disarm_prflt() -> None:
    flight = fly(
        [(0.2, lambda c: c.arm())],
        until_s=15.0,
        stop=lambda f: not f.firmware.commander.armed and f.samples[-1][0] > 1,
    )
    t_end, pos, *_ = flight.samples[-1]
    assert (
        0.2 + FlightSettings().disarm_preflight_s - 0.2
        < t_end
        < 0.2 + FlightSettings().disarm_preflight_s + 0.5
    )
    assert pos[2] < 0.05  # idle thrust never lifts it
    assert "Disarmed (no take-off)" in _texts(flight)


# ------------------------------------------------------------------ pure rules


def _commander() -> cm.Commander:
    setup = load_setup("interactive")
    return cm.Commander(FlightSettings(), motor=setup.vehicle.motor, hover_thrust_n=1.8 * 9.81)


def test_requests_that_cannot_run_now_are_refused_with_a_reason() -> None:
    c = _commander()
    assert c.takeoff() == cm.Outcome(False, "Takeoff denied: the vehicle is disarmed (arm it first)")
    assert not c.land().accepted and not c.return_to_launch().accepted
    assert c.start_mission() == cm.Outcome(False, "Mission denied: no mission uploaded")
    assert c.offboard() == cm.Outcome(False, "Offboard denied: no setpoints are streaming")
    assert c.set_mode(cm.MODE_RTL) == cm.Outcome(False, "AUTO.RTL denied: the vehicle is disarmed")
    assert c.set_mode("POSCTL") == cm.Outcome(False, "Mode POSCTL is not supported")
    assert c.takeoff(0.1).accepted is False


def test_land_detector_needs_low_height_low_speed_and_low_thrust_for_half_a_second() -> None:
    d = cm.LandDetector()
    d.reset(landed=False)
    for k in range(200):  # hovering at 0.2 m with hover thrust: never landed
        assert not d.update(k * 0.004, (0.0, 0.0, 0.2), (0.0, 0.0, 0.0), low_thrust=False)
    for k in range(200):  # at 1 m with low thrust (descending): not landed
        assert not d.update(1 + k * 0.004, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), low_thrust=True)
    times = [2 + k * 0.004 for k in range(200)]
    landed_at = next(t for t in times if d.update(t, (0.0, 0.0, 0.02), (0.0, 0.0, 0.0), low_thrust=True))
    assert landed_at == pytest.approx(2.5, abs=0.01)
    assert not d.update(3.0, (0.0, 0.0, 0.5), (0.0, 0.0, 0.0), low_thrust=True)  # lifted off


def test_battery_drains_at_the_motor_model_power_and_its_voltage_sags() -> None:
    setup = load_setup("interactive")
    settings = FlightSettings()
    battery = cm.Battery(setup.vehicle.motor, settings)
    full = battery.voltage_v
    for _ in range(600):  # one minute at half command on four motors
        battery.draw([0.5] * 4, 0.1)
    m = setup.vehicle.motor
    u = 0.5 * m.voltage_max_v
    damping = m.torque_constant_nm_per_a**2 / m.resistance_ohm
    c = m.drag_coeff_nm_per_rad2_s2
    omega = (-damping + math.sqrt(damping**2 + 4 * c * m.torque_constant_nm_per_a / m.resistance_ohm * u)) / (
        2 * c
    )
    power = 4 * u * (u - m.torque_constant_nm_per_a * omega) / m.resistance_ohm
    assert battery.energy_j == pytest.approx(power * 60.0, rel=1e-9)
    assert 0.0 < battery.remaining < 1.0 and battery.voltage_v < full
    full_oc, empty_oc = (
        settings.battery_cells * settings.battery_v_charged,
        settings.battery_cells * settings.battery_v_empty,
    )
    assert power * 60 / full_oc / 3.6 <= battery.used_mah <= power * 60 / empty_oc / 3.6  # mAh = ∫ P/V dt


# ------------------------------------------------------------------ honest statuses (issue 23)


def test_a_flight_that_landed_without_a_planned_descent_disarms_as_landed() -> None:
    """Issue 23: a flight whose mission brought it down to the ground (a waypoint at the ground's height),
    then held there in AUTO.LOITER, used to disarm after COM_DISARM_PRFLT saying "no take-off". It took
    off: it disarms COM_DISARM_LAND after the land detector fires, saying "landed"."""
    ground = [cm.Waypoint(0, cm.NAV_WAYPOINT, (0.0, 0.0, 0.0))]
    flight = fly(
        [(0.2, lambda c: c.arm()), (0.5, lambda c: c.takeoff()), (8.0, lambda c: c.set_mission(ground)),
         (8.1, lambda c: c.start_mission()), (16.0, lambda c: c.hold())],
        until_s=40.0,
        stop=lambda f: not f.firmware.commander.armed and f.samples[-1][0] > 16.0,
    )  # fmt: skip
    assert max(s[1][2] for s in flight.samples) > 2.0  # it flew
    t_end, pos, mode, armed, _ = flight.samples[-1]
    assert not armed and mode == cm.MODE_LOITER and pos[2] < 0.1
    assert "Disarmed (landed)" in _texts(flight)
    assert "Disarmed (no take-off)" not in _texts(flight)
    t_landed = next(t for t, *_, landed in flight.samples if t > 16.0 and landed == cm.LandedState.ON_GROUND)
    assert t_end - t_landed < FlightSettings().disarm_land_s + 0.5  # COM_DISARM_LAND, not COM_DISARM_PRFLT


def test_arming_refused_in_a_mode_that_does_not_arm_says_so_the_right_way_round() -> None:
    """Issue 23: "Arming denied: not in AUTO.RTL" was printed while in AUTO.RTL."""
    c = _commander()
    c.mode = cm.MODE_RTL  # after a return that landed and disarmed
    assert c.arm() == cm.Outcome(
        False,
        "Arming denied: the vehicle does not arm in AUTO.RTL "
        "(select AUTO.LOITER, AUTO.TAKEOFF, AUTO.MISSION or OFFBOARD first)",
    )
    c.mode = cm.MODE_LOITER
    assert c.arm().accepted


def test_mission_start_while_disarmed_arms_and_flies_as_px4_does() -> None:
    """Issue 23: MISSION_START on the ground, disarmed, was accepted and then nothing happened. PX4's
    commander selects AUTO.MISSION and arms; so does this one, and a refusal says why."""
    c = _commander()
    assert c.mission_start() == cm.Outcome(False, "Mission start denied: no mission uploaded")
    mission = [cm.Waypoint(0, cm.NAV_TAKEOFF, (math.nan, math.nan, 3.0)),
               cm.Waypoint(1, cm.NAV_WAYPOINT, (5.0, 0.0, 3.0)), cm.Waypoint(2, cm.NAV_LAND, None)]  # fmt: skip
    flight = fly(
        [(0.2, lambda c: c.set_mission(mission)), (0.3, lambda c: c.mission_start())],
        until_s=12.0,
    )
    _, pos, mode, armed, _ = flight.samples[-1]
    assert armed and mode == cm.MODE_MISSION
    assert pos[2] > 2.0 and pos[0] > 1.0  # took off and is on its way to item 1
    c.mission = tuple(mission)
    assert c.mission_start(5) == cm.Outcome(False, "Mission start denied: item 5 does not exist")


def test_land_start_flies_the_missions_landing_or_lands_here() -> None:
    """MAV_CMD_DO_LAND_START (MAVProxy's `land`): the mission's landing item when it has one, else
    AUTO.LAND where the vehicle is."""
    w = cm.Waypoint
    assert cm.landing_start([w(0, cm.NAV_TAKEOFF, None), w(1, cm.NAV_WAYPOINT, (1.0, 0.0, 3.0))]) is None
    assert cm.landing_start([w(0, cm.NAV_WAYPOINT, (1.0, 0.0, 3.0)), w(1, cm.NAV_LAND, None)]) == 1
    square = [w(0, cm.NAV_TAKEOFF, (math.nan, math.nan, 3.0)), w(1, cm.NAV_WAYPOINT, (8.0, 0.0, 3.0)),
              w(2, cm.NAV_WAYPOINT, (8.0, 8.0, 3.0)), w(3, cm.NAV_LAND, (8.0, 8.0, 0.0))]  # fmt: skip
    here = fly(
        [(0.2, lambda c: c.arm()), (0.5, lambda c: c.takeoff()), (8.0, lambda c: c.land_start())],
        until_s=20.0,
    )
    assert here.at(14.0)[2] == cm.MODE_LAND
    jump = fly(
        [(0.2, lambda c: c.set_mission(square)), (0.2, lambda c: c.arm()), (0.5, lambda c: c.takeoff()),
         (8.0, lambda c: c.land_start())],
        until_s=30.0,
    )  # fmt: skip
    _, pos, mode, _, _ = jump.samples[-1]
    assert mode == cm.MODE_MISSION and math.hypot(pos[0] - 8.0, pos[1] - 8.0) < 0.5 and pos[2] < 0.3
    assert ("reached", 3) in jump.events and ("reached", 1) not in jump.events
