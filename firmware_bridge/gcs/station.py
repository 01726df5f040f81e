"""The ground-station link of one vehicle: what QGroundControl, MAVProxy or MAVSDK see and command.

`GroundStation.service(now)` is called by the controller's loop between control ticks (every few
milliseconds of wall time, and while it waits for the plant). It reads every endpoint, answers the
parameter, command, mission and offboard-setpoint protocols, sends the streams that are due at their
wall-clock rates, turns the commander's events into STATUSTEXT and MISSION_ITEM_REACHED, forwards the
predictor's alerts as STATUSTEXT, and runs the two wall-clock failsafes (docs/design.md §2): ground-station
link loss (COM_DL_LOSS_T → NAV_DLL_ACT, only while flying a mode a ground station asked for) and
offboard setpoint loss (COM_OF_LOSS_T → COM_OBL_ACT).

Identity (docs/design.md §5): HEARTBEAT at 1 Hz as a PX4 quadrotor (autopilot PX4, PX4's custom-mode
encoding, `firmware_bridge.gcs.px4`), sysid v, compid 1. Frames: the commander works in ENU/FLU; every
conversion to MAVLink's NED/FRD is done with `quav_sitl.contracts.frames`. ``time_boot_ms`` is sim time, as in
PX4's lockstep SITL.
"""

from __future__ import annotations

import collections
import logging
import math
import time
from collections.abc import Callable, Iterable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge import commander as cmdr
from firmware_bridge.gcs import px4
from firmware_bridge.gcs.link import GcsLinks, Received
from firmware_bridge.gcs.mission import MissionItem, MissionProtocol
from firmware_bridge.gcs.params import ParameterTable, autostart_for
from quav_sitl.contracts import frames, schema

log = logging.getLogger("quav.controller.gcs")

# Streams per wall-clock second (PX4's "normal" link profile, roughly)
DEFAULT_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 5.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}
MAX_RATE_HZ = 200.0
PARAMS_PER_SERVICE = 20  # a PARAM_REQUEST_LIST is paced: this many PARAM_VALUE per service call
SENSOR_STALE_S = 0.5  # sim seconds: a sensor not updated for this long is unhealthy
PLANT_STALE_S = 1.0  # wall seconds without a HIL_SENSOR: no sensor is healthy
STATUSTEXT_LEN = 50
FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # reported as PX4 v1.15.0 release
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
SEVERITY = {
    "emergency": mavlink.MAV_SEVERITY_EMERGENCY,
    "critical": mavlink.MAV_SEVERITY_CRITICAL,
    "warning": mavlink.MAV_SEVERITY_WARNING,
    "notice": mavlink.MAV_SEVERITY_NOTICE,
    "info": mavlink.MAV_SEVERITY_INFO,
}
S = mavlink  # short alias for the sensor bits below
SENSOR_BITS = {
    "gyro": S.MAV_SYS_STATUS_SENSOR_3D_GYRO,
    "accel": S.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "mag": S.MAV_SYS_STATUS_SENSOR_3D_MAG,
    "baro": S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
    "gps": S.MAV_SYS_STATUS_SENSOR_GPS,
}
CONTROL_BITS = (
    S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
POS_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
VEL_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
GLOBAL_FRAMES_RELATIVE = (
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
)
GLOBAL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, *GLOBAL_FRAMES_RELATIVE)


# What a ground station may send per link and wall second (a token bucket: rate, burst); beyond it the
# messages are dropped and counted, so that a flood cannot stall the lockstep loop.
RATE_LIMITS: dict[str, tuple[float, float]] = {"commands": (50.0, 50.0), "setpoints": (100.0, 50.0)}
_RATE_LIMITED = {
    mavlink.MAVLINK_MSG_ID_COMMAND_LONG: "commands",
    mavlink.MAVLINK_MSG_ID_COMMAND_INT: "commands",
    mavlink.MAVLINK_MSG_ID_PARAM_SET: "commands",
    mavlink.MAVLINK_MSG_ID_MISSION_COUNT: "commands",
    mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: "commands",
    mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT: "commands",
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: "setpoints",
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: "setpoints",
}


class _Bucket:
    __slots__ = ("burst", "level", "rate", "t")

    def __init__(self, rate: float, burst: float, now: float) -> None:
        self.rate, self.burst, self.level, self.t = rate, burst, burst, now

    def take(self, now: float) -> bool:
        self.level = min(self.burst, self.level + max(0.0, now - self.t) * self.rate)
        self.t = now
        if self.level >= 1.0:
            self.level -= 1.0
            return True
        return False


class _Stream:
    __slots__ = ("interval_s", "next_s")

    def __init__(self, interval_s: float, now: float) -> None:
        self.interval_s = interval_s
        self.next_s = now


class GroundStation:
    """One vehicle's ground-station side; `service` it from the controller's loop."""

    def __init__(
        self,
        firmware: Any,
        urls: Iterable[str],
        *,
        signing_key: bytes | None = None,
        tlog: str | None = None,
        home: frames.GeoPoint | None = None,
        clock: Callable[[], float] = time.monotonic,
        alert_channel: Any = None,
    ) -> None:
        self.firmware = firmware
        self.commander: cmdr.Commander = firmware.commander
        self.system_id = firmware.vehicle_id
        self.home = firmware.home if home is None else home
        self.clock = clock
        self.links = GcsLinks(urls, system_id=self.system_id, signing_key=signing_key, tlog=tlog)
        self.params = ParameterTable(
            settings=firmware.settings,
            gains=firmware.setup.gains,
            controller=firmware.controller,
            system_id=self.system_id,
            autostart=autostart_for(firmware.setup.vehicle),
        )
        self.mission = MissionProtocol(
            system_id=self.system_id,
            on_mission=self._on_mission,
            on_set_current=self.commander.set_mission_current,
        )
        self.counters: collections.Counter[str] = collections.Counter()
        now = clock()
        self.buckets = [
            {kind: _Bucket(rate, burst, now) for kind, (rate, burst) in RATE_LIMITS.items()}
            for _ in self.links.urls
        ]
        self.streams = [
            {msg_id: _Stream(1.0 / hz, now) for msg_id, hz in DEFAULT_RATES_HZ.items()}
            for _ in self.links.urls
        ]
        self.alerts: collections.deque[schema.Alert] = collections.deque(maxlen=100)
        self.alert_channel = alert_channel  # a zenoh_io.ChannelSubscriber on quav/{v}/alerts, or None
        self._param_queue: list[tuple[int, int]] = []  # (link, index) still to send for a LIST
        self._gcs_heartbeat_s: float | None = None
        self._link_lost = False
        self._setpoint_s: float | None = None
        self._plant_seen_s: float | None = None
        self._last_tick = -1
        self._last_mission_current: tuple[int, int] | None = None
        self._next_flush_s = now + 1.0
        self._statustext_id = 0
        self._warned: set[str] = set()

    # ------------------------------------------------------------------ the loop's entry points

    def service(self, now: float | None = None) -> None:
        now = self.clock() if now is None else now
        fw = self.firmware
        if fw.tick != self._last_tick:
            self._last_tick, self._plant_seen_s = fw.tick, now
        for received in self.links.receive(now):
            kind = _RATE_LIMITED.get(received.msg.get_msgId())
            if kind is not None and not self.buckets[received.link][kind].take(now):
                self.counters[f"rate_limited_{kind}"] += 1
                if f"rate_{kind}" not in self._warned:
                    self._warned.add(f"rate_{kind}")
                    log.warning(
                        "ground station: %s beyond the rate limit dropped; further ones are only counted",
                        kind,
                    )
                continue
            try:
                self._handle(received, now)
            except Exception:  # a message that trips a handler must not stop the vehicle
                self.counters["handler_errors"] += 1
                if "handler_error" not in self._warned:
                    self._warned.add("handler_error")
                    log.exception("ground station: error handling %s (logged once)", received.msg.get_type())
        replies, warnings = self.mission.poll(now_s=now)
        self._send_all(replies, now)
        self._texts(warnings, "warning", now)
        self._failsafes(now)
        self._events(now)
        self._drain_alerts(now)
        self._send_params(now)
        self._send_streams(now)
        if now >= self._next_flush_s:
            self.links.flush()
            self._next_flush_s = now + 1.0

    def on_alert(self, alert: schema.Alert) -> None:
        """A predictor alert for this vehicle (from the zenoh thread: only a deque append)."""
        self.alerts.append(alert)

    def close(self) -> None:
        self.links.close()

    # ------------------------------------------------------------------ dispatch

    def _handle(self, received: Received, now: float) -> None:
        msg, link = received.msg, received.link
        msg_id = msg.get_msgId()
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            if (
                msg.type == mavlink.MAV_TYPE_GCS
                or msg.get_srcComponent() == mavlink.MAV_COMP_ID_MISSIONPLANNER
            ):
                if self._link_lost:
                    self._text("Ground-station link regained", "info", now)
                    self._link_lost = False
                self._gcs_heartbeat_s = now
            return
        if msg_id in (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT):
            self._command(msg, link, now)
        elif msg_id in (
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
            mavlink.MAVLINK_MSG_ID_PARAM_SET,
        ):
            if msg_id == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST and self._for_us(msg):
                self._param_queue = [(link, i) for i in range(len(self.params.names))]
                self.counters["param_list"] += 1
                return
            replies, warnings = self.params.handle(msg)
            if msg_id == mavlink.MAVLINK_MSG_ID_PARAM_SET:
                self._send_all(replies, now)  # every ground station learns of a change
            else:
                self._send_all(replies, now, link=link)
            self._texts(warnings, "warning", now)
        elif msg.get_type().startswith("MISSION_"):
            replies, warnings = self.mission.handle(msg, now_s=now)
            self._send_all(replies, now, link=link)
            self._texts(warnings, "warning", now)
        elif msg_id in (
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
        ):
            self._setpoint(msg, now)
        else:
            self.counters[f"ignored_{msg.get_type()}"] += 1

    def _for_us(self, msg: Any) -> bool:
        return msg.target_system in (0, self.system_id) and msg.target_component in (0, 1)

    # ------------------------------------------------------------------ commands

    def _command(self, msg: Any, link: int, now: float) -> None:
        if not self._for_us(msg):
            self.counters["command_other_target"] += 1
            return
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_COMMAND_INT:
            geo = msg.frame in GLOBAL_FRAMES
            p += [msg.x / 1e7 if geo else float(msg.x), msg.y / 1e7 if geo else float(msg.y), msg.z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        command = msg.command
        self.counters[f"command_{command}"] += 1
        replies: list[Any] = []
        result, reason = self._run_command(command, p, link, now, replies)
        ack = mavlink.MAVLink_command_ack_message(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self.links.send(ack, now, link=link)  # the ACK first, then what the command asked for
        self._send_all(replies, now, link=link)
        if reason:
            self._text(reason, "warning" if result != mavlink.MAV_RESULT_UNSUPPORTED else "info", now)

    def _run_command(
        self, command: int, p: list[float], link: int, now: float, replies: list[Any]
    ) -> tuple[int, str]:
        c = self.commander
        accepted = mavlink.MAV_RESULT_ACCEPTED
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return (
                    mavlink.MAV_RESULT_DENIED,
                    f"Arm/disarm: param1 must be 1 (arm) or 0 (disarm), got {p[0]:g}",
                )
            force = _whole(p[1]) == FORCE_MAGIC
            if p[0] >= 0.5 and not self._plant_live(now):
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Arming denied: no sensor data from the plant"
            outcome = c.arm(force=force) if p[0] >= 0.5 else c.disarm(force=force)
            return self._outcome(outcome)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            # param7 is an AMSL altitude (PX4, QGC, MAVSDK); one below the home altitude cannot be
            # meant as such and is taken as a height above home (MAVProxy's `takeoff 3`)
            height = None
            if math.isfinite(p[6]):
                height = p[6] - self.home.alt_m if p[6] > self.home.alt_m else p[6]
            return self._outcome(c.takeoff(height))
        if command == mavlink.MAV_CMD_NAV_LAND:
            return self._outcome(c.land())
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._outcome(c.return_to_launch())
        if command == mavlink.MAV_CMD_MISSION_START:
            first = _whole(p[0])
            first = first if first is not None and first > 0 else None
            if not c.armed:
                return self._outcome(c.set_mode(cmdr.MODE_MISSION))
            return self._outcome(c.start_mission(first))
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            main, sub = _whole(p[1]), _whole(p[2])
            if main is None or sub is None:
                return mavlink.MAV_RESULT_DENIED, "Set mode: the main and sub mode must be whole numbers"
            name = px4.mode_name(main, sub)
            if name is None:
                return (
                    mavlink.MAV_RESULT_DENIED,
                    f"Mode {px4.describe(main, sub)} is not supported by this vehicle",
                )
            if name == cmdr.MODE_OFFBOARD and not self._setpoints_live(now):
                return mavlink.MAV_RESULT_DENIED, "Offboard denied: stream setpoints first"
            return self._outcome(c.set_mode(name))
        if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = _whole(p[0])
            seq = -1 if seq is None else seq
            if not c.set_mission_current(seq):
                return mavlink.MAV_RESULT_DENIED, f"Mission item {seq} does not exist"
            return accepted, ""
        if command in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = (
                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                if command != mavlink.MAV_CMD_REQUEST_MESSAGE
                else _whole(p[0])
            )
            message = None if msg_id is None else self._build(msg_id, now)
            if message is None:
                return mavlink.MAV_RESULT_DENIED, ""
            replies.append(message)
            return accepted, ""
        if command == mavlink.MAV_CMD_GET_HOME_POSITION:
            replies.append(self._build(mavlink.MAVLINK_MSG_ID_HOME_POSITION, now))
            return accepted, ""
        if command in (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL):
            msg_id = _whole(p[0])
            if msg_id is None or not 0 <= msg_id < 2**24 or not math.isfinite(p[1]):
                return mavlink.MAV_RESULT_DENIED, ""
            if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                return self._set_interval(msg_id, p[1], link, now)
            stream = self.streams[link].get(msg_id)
            interval = -1 if stream is None else int(stream.interval_s * 1e6)
            replies.append(mavlink.MAVLink_message_interval_message(msg_id, interval))
            return accepted, ""
        return mavlink.MAV_RESULT_UNSUPPORTED, ""

    def _outcome(self, outcome: cmdr.Outcome) -> tuple[int, str]:
        if outcome.accepted:
            return mavlink.MAV_RESULT_ACCEPTED, ""
        return mavlink.MAV_RESULT_DENIED, outcome.reason

    def _set_interval(self, msg_id: int, interval_us: float, link: int, now: float) -> tuple[int, str]:
        if self._build(msg_id, now) is None:
            return mavlink.MAV_RESULT_DENIED, ""
        streams = self.streams[link]
        if interval_us < 0:
            streams.pop(msg_id, None)
        else:
            if interval_us == 0:
                hz = DEFAULT_RATES_HZ.get(msg_id)
                if hz is None:
                    streams.pop(msg_id, None)
                    return mavlink.MAV_RESULT_ACCEPTED, ""
                interval_s = 1.0 / hz
            else:
                interval_s = max(interval_us / 1e6, 1.0 / MAX_RATE_HZ)
            streams[msg_id] = _Stream(interval_s, now)
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _plant_live(self, now: float) -> bool:
        return self._plant_seen_s is not None and now - self._plant_seen_s < PLANT_STALE_S

    # ------------------------------------------------------------------ offboard setpoints

    def _setpoint(self, msg: Any, now: float) -> None:
        if not self._for_us(msg):
            return
        mask = msg.type_mask
        yaw_ned = None if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE else msg.yaw
        has_pos = not mask & POS_IGNORE
        has_vel = not mask & VEL_IGNORE
        if (
            (mask & POS_IGNORE not in (0, POS_IGNORE))
            or (mask & VEL_IGNORE not in (0, VEL_IGNORE))
            or not (has_pos or has_vel)
        ):
            self._reject_setpoint(
                "mask", f"setpoint type_mask {mask:#x} not supported (all of x,y,z or vx,vy,vz)", now
            )
            return
        frame = msg.coordinate_frame
        pos = vel = None
        if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
                self._reject_setpoint(
                    "frame", f"setpoint frame {frame} not supported (LOCAL_NED, BODY_NED)", now
                )
                return
            if has_pos:
                if frame != mavlink.MAV_FRAME_LOCAL_NED:
                    self._reject_setpoint("frame", "a position setpoint must be in LOCAL_NED", now)
                    return
                pos = frames.ned_to_enu((msg.x, msg.y, msg.z))
            if has_vel:
                v = (msg.vx, msg.vy, msg.vz)
                if frame == mavlink.MAV_FRAME_BODY_NED:  # forward/right/down about the current heading
                    yaw = frames.euler_enu_flu_to_ned_frd(self._euler())[2]
                    c, s = math.cos(yaw), math.sin(yaw)
                    v = (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])
                vel = frames.ned_to_enu(v)
        else:
            if frame not in GLOBAL_FRAMES:
                self._reject_setpoint("frame", f"setpoint frame {frame} not supported (global frames)", now)
                return
            if has_pos:
                point = frames.GeoPoint(msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt)
                east, north, up = frames.geodetic_to_enu(self.home, point)
                pos = (east, north, msg.alt if frame in GLOBAL_FRAMES_RELATIVE else up)
            if has_vel:
                vel = frames.ned_to_enu((msg.vx, msg.vy, msg.vz))
        values = [*(pos or ()), *(vel or ()), *(() if yaw_ned is None else (yaw_ned,))]
        if not all(math.isfinite(x) for x in values):
            self._reject_setpoint("not_finite", "setpoint with NaN or infinite values refused", now)
            return
        yaw_enu = None if yaw_ned is None else frames.wrap_pi(math.pi / 2 - yaw_ned)
        self.commander.set_setpoint(cmdr.Setpoint(pos_enu_m=pos, vel_enu_mps=vel, yaw_rad=yaw_enu))
        self._setpoint_s = now
        self.counters["setpoints"] += 1

    def _reject_setpoint(self, kind: str, text: str, now: float) -> None:
        self.counters[f"setpoint_rejected_{kind}"] += 1
        if kind not in self._warned:
            self._warned.add(kind)
            self._text(text, "warning", now)

    def _setpoints_live(self, now: float) -> bool:
        timeout = self.commander.settings.offboard_loss_timeout_s
        return self._setpoint_s is not None and now - self._setpoint_s <= timeout

    # ------------------------------------------------------------------ failsafes, events, alerts

    def _failsafes(self, now: float) -> None:
        c = self.commander
        if self._setpoint_s is not None and not self._setpoints_live(now):
            self._setpoint_s = None
            if c.mode == cmdr.MODE_OFFBOARD:
                log.warning("offboard setpoints lost")
            c.setpoints_lost()
        timeout = c.settings.datalink_loss_timeout_s
        if (
            self._gcs_heartbeat_s is not None
            and not self._link_lost
            and now - self._gcs_heartbeat_s > timeout
        ):
            self._link_lost = True
            log.warning("ground-station link lost (no heartbeat for %.1f s)", timeout)
            if c.armed and not c.landed and c.mode_by_gcs:
                c.failsafe(c.settings.datalink_loss_action, "ground-station link lost")

    def _events(self, now: float) -> None:
        c = self.commander
        events, c.events = c.events, []
        for kind, arg in events:
            if kind == "reached":
                self.links.send(mavlink.MAVLink_mission_item_reached_message(arg), now)
            elif kind == "text":
                severity, text = arg
                self._text(text, severity, now)
        current = (c.mission_current, len(c.mission))
        if current != self._last_mission_current:
            self._last_mission_current = current
            self.links.send(self._build(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, now), now)

    def _drain_alerts(self, now: float) -> None:
        if self.alert_channel is not None:
            for sample in self.alert_channel.drain(max_items=50):
                try:
                    alert = schema.decode(sample.payload.to_bytes(), schema.Alert)
                except schema.SchemaError as exc:
                    self.counters["alerts_malformed"] += 1
                    if "alerts_malformed" not in self._warned:
                        self._warned.add("alerts_malformed")
                        log.warning(
                            "malformed alert payload skipped (%s); further ones are only counted", exc
                        )
                    continue
                if alert.vehicle == self.system_id:
                    self.alerts.append(alert)
        while self.alerts:
            alert = self.alerts.popleft()
            severity = {"warning": "warning", "critical": "critical"}.get(alert.level, "info")
            self._text(f"Predictor: {alert.message}", severity, now)
            self.counters["alerts_forwarded"] += 1

    def _texts(self, texts: Iterable[str], severity: str, now: float) -> None:
        for text in texts:
            self._text(text, severity, now)

    def _text(self, text: str, severity: str, now: float) -> None:
        """STATUSTEXT; a text longer than 50 characters goes in chunks (MAVLink 2 id/chunk_seq)."""
        data = text.encode("utf-8", "replace")
        chunks = [data[i : i + STATUSTEXT_LEN] for i in range(0, max(len(data), 1), STATUSTEXT_LEN)]
        text_id = 0
        if len(chunks) > 1:
            self._statustext_id = self._statustext_id % 65535 + 1
            text_id = self._statustext_id
        for k, chunk in enumerate(chunks):
            msg = mavlink.MAVLink_statustext_message(
                SEVERITY.get(severity, mavlink.MAV_SEVERITY_INFO), chunk, text_id, k
            )
            self.links.send(msg, now)
        log.info("statustext (%s): %s", severity, text)

    def _on_mission(self, items: tuple[MissionItem, ...]) -> None:
        waypoints = []
        for item in items:
            pos = None
            if math.isfinite(item.lat_deg) and math.isfinite(item.lon_deg):
                east, north, up = frames.geodetic_to_enu(
                    self.home, frames.GeoPoint(item.lat_deg, item.lon_deg, item.alt_m)
                )
                pos = (east, north, item.alt_m if item.relative_alt else up)
            elif item.command == cmdr.NAV_TAKEOFF and math.isfinite(item.alt_m):
                pos = (math.nan, math.nan, item.alt_m if item.relative_alt else item.alt_m - self.home.alt_m)
            yaw = (
                None
                if not math.isfinite(item.param4)
                else frames.wrap_pi(math.pi / 2 - math.radians(item.param4))
            )
            waypoints.append(cmdr.Waypoint(item.seq, item.command, pos, yaw))
        self.commander.set_mission(waypoints)

    # ------------------------------------------------------------------ streams

    def _send_params(self, now: float) -> None:
        if not self._param_queue:
            return
        batch, self._param_queue = (
            self._param_queue[:PARAMS_PER_SERVICE],
            self._param_queue[PARAMS_PER_SERVICE:],
        )
        for link, index in batch:
            self.links.send(self.params.value_message(index), now, link=link)

    def _send_streams(self, now: float) -> None:
        built: dict[int, Any] = {}
        for link, streams in enumerate(self.streams):
            for msg_id, stream in streams.items():
                if now < stream.next_s:
                    continue
                stream.next_s = max(stream.next_s + stream.interval_s, now - stream.interval_s)
                if msg_id not in built:
                    built[msg_id] = self._build(msg_id, now)
                message = built[msg_id]
                if message is not None:
                    self.links.send(message, now, link=link)

    def _euler(self) -> tuple[float, float, float]:
        state = self.firmware.last_state
        return (0.0, 0.0, 0.0) if state is None else state.euler_rad

    def _build(self, msg_id: int, now: float) -> Any:
        """The message ``msg_id`` from the firmware's latest state, or None if the vehicle has none."""
        fw, c = self.firmware, self.commander
        state = fw.last_state
        t_ms = 0 if state is None else int(state.t_s * 1000) & 0xFFFFFFFF
        pos = (0.0, 0.0, 0.0) if state is None else state.pos_enu_m
        vel = (0.0, 0.0, 0.0) if state is None else state.vel_enu_mps
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            if state is None:
                status = mavlink.MAV_STATE_BOOT
            elif self._link_lost and c.armed:
                status = mavlink.MAV_STATE_CRITICAL
            else:
                status = mavlink.MAV_STATE_ACTIVE if c.armed else mavlink.MAV_STATE_STANDBY
            return mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, px4.base_mode(c.mode, armed=c.armed),
                px4.custom_mode(c.mode), status, 3,
            )  # fmt: skip
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            return self._sys_status(now)
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch, yaw = frames.euler_enu_flu_to_ned_frd(self._euler())
            rates = (0.0, 0.0, 0.0) if state is None else frames.flu_to_frd(state.rates_flu_rad_s)
            return mavlink.MAVLink_attitude_message(t_ms, roll, pitch, yaw, *rates)
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mavlink.MAVLink_local_position_ned_message(
                t_ms, *frames.enu_to_ned(pos), *frames.enu_to_ned(vel)
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            geo = frames.enu_to_geodetic(self.home, pos)
            v_ned = frames.enu_to_ned(vel)
            return mavlink.MAVLink_global_position_int_message(
                t_ms, round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7), round(geo.alt_m * 1000),
                round((pos[2] - c.home_enu_m[2]) * 1000), *(_clamp16(x * 100) for x in v_ned),
                self._heading_cdeg(),
            )  # fmt: skip
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            geo = frames.enu_to_geodetic(self.home, c.home_enu_m)
            return mavlink.MAVLink_home_position_message(
                round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7), round(geo.alt_m * 1000),
                *frames.enu_to_ned(c.home_enu_m), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(t_ms) * 1000,
            )  # fmt: skip
        if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_MC, int(c.landed_state))
        if msg_id == mavlink.MAVLINK_MSG_ID_VFR_HUD:
            cmd = fw.last_command
            thrust_max = fw.setup.vehicle.motor.thrust_max_n * fw.n_motors
            throttle = (
                0 if cmd is None or not c.armed else round(100 * min(max(cmd.u1_n / thrust_max, 0.0), 1.0))
            )
            speed = math.hypot(vel[0], vel[1])
            alt = self.home.alt_m + pos[2]
            return mavlink.MAVLink_vfr_hud_message(
                speed, speed, self._heading_cdeg() // 100, throttle, alt, vel[2]
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
            return self._battery_status()
        if msg_id == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
            total = len(c.mission)
            if not total:
                state_code = mavlink.MISSION_STATE_NO_MISSION
            elif c.mode == cmdr.MODE_MISSION and c.armed:
                state_code = mavlink.MISSION_STATE_ACTIVE
            else:
                state_code = mavlink.MISSION_STATE_NOT_STARTED
            mode_flag = 1 if c.mode == cmdr.MODE_MISSION else 2
            return mavlink.MAVLink_mission_current_message(c.mission_current, total, state_code, mode_flag)
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return mavlink.MAVLink_autopilot_version_message(
                CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                0x5155_4156_0000_0000 | self.system_id, [0] * 18,
            )  # fmt: skip
        return None

    def _heading_cdeg(self) -> int:
        yaw_ned = frames.euler_enu_flu_to_ned_frd(self._euler())[2]
        return round(math.degrees(yaw_ned) % 360.0 * 100) % 36000

    def _sys_status(self, now: float) -> Any:
        fw, c = self.firmware, self.commander
        present = (
            sum(SENSOR_BITS.values()) | CONTROL_BITS | S.MAV_SYS_STATUS_AHRS | S.MAV_SYS_STATUS_PREARM_CHECK
        )
        health = S.MAV_SYS_STATUS_GEOFENCE  # no fence, so never breached (MAVProxy reads this bit)
        state = fw.last_state
        if state is not None and self._plant_live(now):
            t_us = int(state.t_s * 1e6)
            for name, bit in SENSOR_BITS.items():
                seen = fw.sensor_us.get(name, -1)
                stale = SENSOR_STALE_S * (4 if name == "gps" else 1)
                if seen >= 0 and t_us - seen <= stale * 1e6:
                    health |= bit
            est_ok = fw.estimator.initialised and all(
                math.isfinite(x) for x in (*state.pos_enu_m, *state.euler_rad)
            )
            if est_ok:
                health |= S.MAV_SYS_STATUS_AHRS
            health |= CONTROL_BITS
            if health & present == present & ~S.MAV_SYS_STATUS_PREARM_CHECK:
                health |= S.MAV_SYS_STATUS_PREARM_CHECK
        if c.battery is not None:
            present |= S.MAV_SYS_STATUS_SENSOR_BATTERY
            if c.battery.remaining > 0.1:
                health |= S.MAV_SYS_STATUS_SENSOR_BATTERY
        enabled = sum(SENSOR_BITS.values()) | S.MAV_SYS_STATUS_AHRS | S.MAV_SYS_STATUS_PREARM_CHECK
        enabled |= present & S.MAV_SYS_STATUS_SENSOR_BATTERY
        if c.armed:
            enabled |= CONTROL_BITS
        voltage_mv, current_ca, remaining = self._battery_figures()
        return mavlink.MAVLink_sys_status_message(
            present, enabled, health, 0, voltage_mv, current_ca, remaining, 0,
            self.links.counters["rejected_bad_frame"] & 0xFFFF, 0, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def _battery_figures(self) -> tuple[int, int, int]:
        b = self.commander.battery
        if b is None:
            return 65535, -1, -1
        return (
            min(round(b.voltage_v * 1000), 65534),
            min(round(b.current_a * 100), 32767),
            round(100 * b.remaining),
        )

    def _battery_status(self) -> Any:
        b, s = self.commander.battery, self.commander.settings
        if b is None:
            return None
        cells = max(1, min(s.battery_cells, 10))
        cell_mv = min(round(b.voltage_v * 1000 / cells), 65534)
        voltages = [cell_mv] * cells + [65535] * (10 - cells)
        _, current_ca, remaining = self._battery_figures()
        time_left = 0
        if b.current_a > 0.1:
            time_left = round((s.battery_capacity_mah - b.used_mah) / (b.current_a * 1000 / 3.6))
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, voltages, current_ca,
            round(b.used_mah), round(b.energy_j / 100), remaining, max(time_left, 0),
            _charge_state(b.remaining),
            [0, 0, 0, 0], 0, 0,
        )  # fmt: skip

    def _send_all(self, messages: Iterable[Any], now: float, *, link: int | None = None) -> None:
        for message in messages:
            self.links.send(message, now, link=link)


def _whole(x: float) -> int | None:
    """A command parameter as a whole number, or None when it is not finite or not an int32."""
    if not math.isfinite(x) or not -(2**31) <= x < 2**31:
        return None
    return int(x)


def _charge_state(remaining: float) -> int:
    return mavlink.MAV_BATTERY_CHARGE_STATE_OK if remaining > 0.15 else mavlink.MAV_BATTERY_CHARGE_STATE_LOW


def _clamp16(x: float) -> int:
    return max(-32768, min(32767, round(x)))
