"""Where the firmware's inputs come from (docs/design.md §5, "The firmware's frame"; issue 18).

`SensorSources` is one connection's view of what the simulator sends: each tick's HIL_GPS and
HIL_STATE_QUATERNION offer the frame its origin (`LocalFrame`: the first valid fix, else the first
ground truth) and keep the last ground truth; while a run waits for its origin, ticks are counted
(``ticks_awaiting_origin``). What HIL_SENSOR's ``fields_updated`` lacks (mag, baro) and, while no HIL_GPS
has come, the GPS are synthesised from that truth (`firmware_bridge.estimation.synthetic`), and where each
quantity comes from is logged once (again only when that changes). In estimate mode it also says when
HIL_STATE_QUATERNION may be turned off: once a tick has shown HIL_GPS and every sensor group.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from typing import Any

from firmware_bridge.estimation import GpsInput, ImuInput, gps_input_from_message
from firmware_bridge.estimation.frame import LocalFrame
from firmware_bridge.estimation.synthetic import GroundTruth, SensorSynthesiser
from firmware_bridge.trajectories import Trajectory, from_params, shifted
from quav_sitl.contracts.params import Scenario
from quav_sitl.lockstep import codec

log = logging.getLogger("quav.controller.firmware")

FIELDS_SENSED = codec.FIELDS_ACCEL | codec.FIELDS_GYRO | codec.FIELDS_MAG | codec.FIELDS_BARO


class SensorSources:
    """The origin offers, the ground truth, the synthesised sensors and the source log of a connection."""

    def __init__(
        self,
        synthesiser: SensorSynthesiser,
        *,
        state_source: str,
        estimator: Any,
        frame: LocalFrame,
        sensor_us: dict[str, int],
        counters: Counter[str],
    ) -> None:
        """``estimator`` is fed the tick's GPS and truth (`apply`); ``sensor_us``: when each sensor group
        last updated (sim µs), kept up to date here."""
        self.synthesiser = synthesiser
        self.state_source = state_source
        self.estimator = estimator
        self.frame = frame
        self.sensor_us = sensor_us
        self.counters = counters
        self.sources: dict[str, str] = {}  # where each quantity comes from (logged once per change)
        self.key: Any = None  # what `sources` was last worked out from
        self.truth: GroundTruth | None = None  # the last HIL_STATE_QUATERNION (for synthesised sensors)
        self.real_gps = False  # a HIL_GPS came on this connection: no GPS is synthesised
        self.truth_off_sent = False
        self.odometry_start: tuple[float, float, float] | None = None  # anchored at the start: its origin

    def on_connect(self) -> None:
        """A new connection: nothing of the last one's simulator is known of this one's."""
        self.truth = None
        self.real_gps = False
        self.truth_off_sent = False
        self.key = None

    def offer(self, tick_messages: list[Any]) -> bool:
        """This tick's fix and truth (the messages before its HIL_SENSOR): the origin, while the frame has
        none, and the ground truth. Whether a HIL_GPS came with the tick."""
        frame = self.frame
        gps_now = False
        for earlier in tick_messages:
            kind = earlier.get_msgId()
            if kind == codec.MSG_HIL_GPS:
                gps_now = self.real_gps = True
                if not frame.ready:
                    frame.offer_gps(earlier.fix_type, earlier.lat, earlier.lon, earlier.alt)
            elif kind == codec.MSG_HIL_STATE_QUATERNION:
                self.truth = GroundTruth(earlier)
                if not frame.ready:
                    frame.offer_state(earlier.lat, earlier.lon, earlier.alt)
        return gps_now

    def await_origin(self) -> None:
        """A run's tick before any fix or ground truth (answered motors off, disarmed, nothing flown)."""
        if not self.counters["ticks_awaiting_origin"]:
            log.info("waiting for the first GPS fix or HIL_STATE_QUATERNION to set the local origin")
        self.counters["ticks_awaiting_origin"] += 1

    def take(
        self, imu: ImuInput, gps_now: bool, have_odometry: bool, home: Any
    ) -> tuple[ImuInput, GpsInput | None, bool]:
        """A flown tick's IMU (flight time) with what the simulator does not send synthesised from its
        truth, the synthesised GPS fix due (None: none, or a HIL_GPS has come), and whether
        HIL_STATE_QUATERNION is to be turned off now. Notes which sensors updated; logs the sources
        when they change."""
        t_us = imu.time_usec
        sent_fields = fields = imu.fields_updated  # what the simulator itself filled in
        if (fields & FIELDS_SENSED) != FIELDS_SENSED:
            imu = self.synthesiser.fill(imu, self.truth)
            fields = imu.fields_updated
        truth = self.truth
        synthetic_gps = None if self.real_gps or truth is None else self.synthesiser.gps(t_us, truth)
        seen = self.sensor_us
        if fields & codec.FIELDS_ACCEL:
            seen["accel"] = t_us
        if fields & codec.FIELDS_GYRO:
            seen["gyro"] = t_us
        if fields & codec.FIELDS_MAG:
            seen["mag"] = t_us
        if fields & codec.FIELDS_BARO:
            seen["baro"] = t_us
        sent = sent_fields & FIELDS_SENSED
        key = (sent, self.real_gps, have_odometry, truth is not None)
        if key != self.key:
            self.key = key
            self.note(sent, have_odometry, home)
        truth_off = False
        if not self.truth_off_sent and self.state_source == "estimate" and gps_now and sent == FIELDS_SENSED:
            self.truth_off_sent = truth_off = True  # the simulator sends every sensor: no truth needed
        return imu, synthetic_gps, truth_off

    def apply(self, msg: Any, t0_us: int, have_odometry: bool, home: Any) -> None:
        """One of the tick's messages before its HIL_SENSOR, to the estimator (after the tick's IMU):
        HIL_GPS in flight time (``t0_us``: the flight's epoch on the wire); in truth mode ODOMETRY, or
        HIL_STATE_QUATERNION (decoded about ``home``) while no ODOMETRY comes."""
        msg_id = msg.get_msgId()
        if msg_id == codec.MSG_HIL_GPS:
            gps = gps_input_from_message(msg)
            if t0_us:
                gps = gps._replace(time_usec=gps.time_usec - t0_us)
            self.estimator.update_gps(gps)
            if msg.fix_type >= 3:
                self.sensor_us["gps"] = gps.time_usec
            return
        if self.state_source != "truth":
            return
        if msg_id == codec.MSG_ODOMETRY:
            # ODOMETRY is local NED about the simulator's own home: ours is the scenario's home. Anchored at
            # the start, it is taken relative to where the first ODOMETRY put the vehicle (the start point).
            truth = codec.decode_odometry(msg)
            pos = truth.pos_enu_m
            if self.frame.anchor == "start" or self.frame.refusal is not None:
                if self.odometry_start is None:
                    self.odometry_start = pos
                o = self.odometry_start
                pos = (pos[0] - o[0], pos[1] - o[1], pos[2] - o[2])
            self.estimator.update_truth(pos, truth.vel_enu_mps, truth.q_wxyz, truth.omega_body_rad_s)
        elif not have_odometry:  # HIL_STATE_QUATERNION: only while no ODOMETRY comes
            truth = codec.decode_state_quaternion(msg, home)
            # never its rates (a simulator may send them in FLU): the HIL_SENSOR gyro's
            self.estimator.update_truth(truth.pos_enu_m, truth.vel_enu_mps, truth.q_wxyz, None)

    def note(self, sent: int, have_odometry: bool, home: Any) -> None:
        """Log once where each quantity comes from (again only when that changes). ``sent``: the
        HIL_SENSOR groups the simulator itself filled in."""
        truth_mode = self.state_source == "truth"
        truth_msg = "ODOMETRY" if have_odometry else "HIL_STATE_QUATERNION"
        have_truth = self.truth is not None
        nowhere = "nowhere (no HIL_STATE_QUATERNION to synthesise it from)"

        def source(group: int, module: str) -> str:
            if (sent & group) == group:
                return "HIL_SENSOR"
            return f"synthesised from HIL_STATE_QUATERNION (as PX4's {module})" if have_truth else nowhere

        synthesised_gps = "synthesised from HIL_STATE_QUATERNION (as PX4's sensor_gps_sim)"
        gps = "HIL_GPS" if self.real_gps else synthesised_gps if have_truth else nowhere
        quantities = {
            "position and velocity": truth_msg if truth_mode else "the estimator on the GPS and the IMU",
            "attitude": truth_msg if truth_mode else "the estimator on the IMU and the magnetometer",
            "body rates": "ODOMETRY" if truth_mode and have_odometry else "the HIL_SENSOR gyro",
            "GPS": gps,
            "magnetometer": source(codec.FIELDS_MAG, "sensor_mag_sim"),
            "barometer": source(codec.FIELDS_BARO, "sensor_baro_sim"),
        }
        declination = getattr(getattr(self.estimator, "attitude", None), "declination_rad", None)
        if declination is not None:
            d = home
            quantities["declination"] = (
                f"the world magnetic model at {d.lat_deg:.5f}, {d.lon_deg:.5f}: "
                f"{math.degrees(declination):.2f}°"
            )
        for name, where in quantities.items():
            if self.sources.get(name) != where:
                self.sources[name] = where
                log.info("%s from %s", name, where)


def anchored_start(
    frame: LocalFrame, scenario: Scenario, trajectory: Trajectory | None, counters: Counter[str]
) -> tuple[bool, Trajectory, tuple[float, float, float]]:
    """Where a run that has its origin starts, in the frame: (autostart, the reference trajectory moved to
    the frame's anchor, the initial position). ``trajectory``: flown instead of the scenario's
    ``[reference]`` (None: that). A refused origin (too far from home) never takes off: on the ground,
    disarmed, where the vehicle is."""
    log.info("%s", frame.summary())
    p = scenario.initial.pos_enu_m
    offset = frame.reference_offset_enu_m
    trajectory = trajectory if trajectory is not None else from_params(scenario.reference)
    initial = (p[0] + offset[0], p[1] + offset[1], p[2] + offset[2])
    autostart = scenario.autostart
    if frame.refusal is not None:  # never a fly-away
        log.error("%s", frame.refusal)
        counters["takeoff_refused"] += 1
        autostart, initial = False, frame.origin_enu_m()
    return autostart, shifted(trajectory, offset), initial
