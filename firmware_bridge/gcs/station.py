"""The ground-station link of one vehicle: what QGroundControl, MAVProxy or MAVSDK see and command.

`GroundStation.service(now)` is called by the controller's loop between control ticks (every few
milliseconds of wall time, and while it waits for the plant). It reads every endpoint, answers the
parameter, command, mission and offboard-setpoint protocols, sends the streams that are due at their
wall-clock rates, turns the commander's events into STATUSTEXT and MISSION_ITEM_REACHED, forwards the
predictor's alerts as STATUSTEXT, and runs the two wall-clock failsafes (docs/design.md §2): ground-station
link loss (COM_DL_LOSS_T → NAV_DLL_ACT, only while flying a mode a ground station asked for) and
offboard setpoint loss (COM_OF_LOSS_T → COM_OBL_ACT).

This module is the glue: `GroundStation` wires the links (`link`) to the protocols and holds the
per-vehicle state. Each job is in its own module, pure but for the state it is handed:

- `rates`: the streams' wall-clock rates and the per-link rate limits on what comes in;
- `commands`: COMMAND_LONG / COMMAND_INT, a table from MAV_CMD to handler, → COMMAND_ACK;
- `setpoints`: offboard setpoints and mission items in the commander's terms;
- `failsafe`: offboard setpoint loss and ground-station link loss;
- `alerts`: STATUSTEXT (chunked) and the predictor's alerts;
- `messages`: every outgoing message built from the firmware's state;
- `params`, `mission`: the parameter and mission protocols.

Identity (docs/design.md §5): HEARTBEAT at 1 Hz as a PX4 quadrotor (autopilot PX4, PX4's custom-mode
encoding, `firmware_bridge.gcs.px4`), sysid v, compid 1. Frames: the commander works in ENU/FLU; every
conversion to MAVLink's NED/FRD is done with `quav_sitl.contracts.frames`. ``time_boot_ms`` is sim time, as in
PX4's lockstep SITL, never going back for the life of the process (`messages.BootTime`).
"""

from __future__ import annotations

import collections
import logging
import time
from collections.abc import Callable, Iterable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge import commander as cmdr
from firmware_bridge.gcs import alerts, commands, messages, mission_check, rates, setpoints
from firmware_bridge.gcs.alerts import SEVERITY, STATUSTEXT_LEN
from firmware_bridge.gcs.commands import FORCE_MAGIC, Commands
from firmware_bridge.gcs.failsafe import Failsafes
from firmware_bridge.gcs.link import GcsLinks, Received
from firmware_bridge.gcs.messages import (
    CAPABILITIES,
    CONTROL_BITS,
    FLIGHT_SW_VERSION,
    SENSOR_BITS,
    SENSOR_STALE_S,
    S,
)
from firmware_bridge.gcs.mission import MissionItem, MissionProtocol
from firmware_bridge.gcs.params import ParameterTable, autostart_for
from firmware_bridge.gcs.rates import DEFAULT_RATES_HZ, MAX_RATE_HZ, RATE_LIMITS
from firmware_bridge.gcs.setpoints import GLOBAL_FRAMES, GLOBAL_FRAMES_RELATIVE, POS_IGNORE, VEL_IGNORE
from quav_sitl.contracts import frames, schema

__all__ = [  # GroundStation, and the constants this module held before the split, from where they are now
    "CAPABILITIES",
    "CONTROL_BITS",
    "DEFAULT_RATES_HZ",
    "FLIGHT_SW_VERSION",
    "FORCE_MAGIC",
    "GLOBAL_FRAMES",
    "GLOBAL_FRAMES_RELATIVE",
    "MAX_RATE_HZ",
    "PARAMS_PER_SERVICE",
    "PLANT_STALE_S",
    "POS_IGNORE",
    "RATE_LIMITS",
    "SENSOR_BITS",
    "SENSOR_STALE_S",
    "SEVERITY",
    "STATUSTEXT_LEN",
    "VEL_IGNORE",
    "GroundStation",
    "S",
]

log = logging.getLogger("quav.controller.gcs")

PARAMS_PER_SERVICE = 20  # a PARAM_REQUEST_LIST is paced: this many PARAM_VALUE per service call
PLANT_STALE_S = 1.0  # wall seconds without a HIL_SENSOR: no sensor is healthy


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
        self._home = home  # None: the firmware's datum, which its first fix may move (docs/design.md §5)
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
            check=self._check_mission,
        )
        self._mission_notes: list[str] = []  # what the last accepted upload's check noted (INFO texts)
        self.boot_time = messages.BootTime()  # time_boot_ms of every stream, monotonic
        self.counters: collections.Counter[str] = collections.Counter()
        now = clock()
        self.buckets = [rates.buckets(now) for _ in self.links.urls]
        self.streams = [rates.default_streams(now) for _ in self.links.urls]
        self.alerts: collections.deque[schema.Alert] = collections.deque(maxlen=100)
        self.alert_channel = alert_channel  # a zenoh_io.ChannelSubscriber on quav/{v}/alerts, or None
        self.failsafes = Failsafes(self.commander)
        self.commands = Commands(
            self.commander,
            home=lambda: self.home,
            streams=self.streams,
            build=self._build,
            plant_live=self._plant_live,
            setpoints_live=self.failsafes.setpoints_live,
        )
        self.texts = alerts.StatusTexts()
        self._param_queue: list[tuple[int, int]] = []  # (link, index) still to send for a LIST
        self._plant_seen_s: float | None = None
        self._last_tick = -1
        self._last_mission_current: tuple[int, int, bool] | None = None
        self._next_flush_s = now + 1.0
        self._warned: set[str] = set()

    # ------------------------------------------------------------------ the loop's entry points

    @property
    def home(self) -> frames.GeoPoint:
        """The geodetic point local positions are about: the firmware's, unless one was given."""
        return self.firmware.home if self._home is None else self._home

    def service(self, now: float | None = None) -> None:
        now = self.clock() if now is None else now
        fw = self.firmware
        if fw.tick != self._last_tick:
            self._last_tick, self._plant_seen_s = fw.tick, now
        for received in self.links.receive(now):
            kind = rates.over_limit(self.buckets[received.link], received.msg.get_msgId(), now)
            if kind is not None:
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
        self.failsafes.check(now)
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
                if self.failsafes.gcs_heartbeat(now):
                    self._text("Ground-station link regained", "info", now)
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
            notes, self._mission_notes = self._mission_notes, []
            self._texts(notes, "info", now)
        elif msg_id in (
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
        ):
            self._setpoint(msg, now)
        else:
            self.counters[f"ignored_{msg.get_type()}"] += 1

    def _for_us(self, msg: Any) -> bool:
        return msg.target_system in (0, self.system_id) and msg.target_component in (0, 1)

    def _command(self, msg: Any, link: int, now: float) -> None:
        if not self._for_us(msg):
            self.counters["command_other_target"] += 1
            return
        p = commands.command_params(msg)
        self.counters[f"command_{msg.command}"] += 1
        done = self.commands.run(msg.command, p, link, now)
        self.links.send(commands.ack(msg, done.result), now, link=link)  # the ACK first, then the replies
        self._send_all(done.replies, now, link=link)
        if done.reason:
            severity = "warning" if done.result != mavlink.MAV_RESULT_UNSUPPORTED else "info"
            self._text(done.reason, severity, now)

    def _setpoint(self, msg: Any, now: float) -> None:
        if not self._for_us(msg):
            return
        decoded = setpoints.decode_setpoint(msg, home=self.home, state=self.firmware.last_state)
        if isinstance(decoded, setpoints.Refused):
            self.counters[f"setpoint_rejected_{decoded.kind}"] += 1
            if decoded.kind not in self._warned:
                self._warned.add(decoded.kind)
                self._text(decoded.text, "warning", now)
            return
        self.failsafes.setpoint(decoded, now)
        self.counters["setpoints"] += 1

    def _feasibility(self, items: tuple[MissionItem, ...]) -> mission_check.Feasibility:
        s = self.commander.settings
        return mission_check.check(
            items, home=self.home, home_enu_m=self.commander.home_enu_m,
            first_max_m=s.mission_first_wp_max_m, between_max_m=s.mission_between_wps_max_m,
        )  # fmt: skip

    def _check_mission(self, items: tuple[MissionItem, ...]) -> mission_check.Refusal | None:
        verdict = self._feasibility(items)
        if verdict.refusal is None:
            self._mission_notes.extend(verdict.notes)
        else:
            self.counters["mission_infeasible"] += 1
        return verdict.refusal

    def _on_mission(self, items: tuple[MissionItem, ...]) -> None:
        skipped = self._feasibility(items).skipped  # a home placeholder stays, not flown
        waypoints = setpoints.waypoints(items, home=self.home)
        self.commander.set_mission(
            [cmdr.Waypoint(w.seq, w.command, None) if w.seq in skipped else w for w in waypoints]
        )
        if 0 in skipped and len(waypoints) > 1:
            self.commander.mission_current = 1  # as ArduPilot: the first item after home is current

    def _plant_live(self, now: float) -> bool:
        return self._plant_seen_s is not None and now - self._plant_seen_s < PLANT_STALE_S

    # ------------------------------------------------------------------ events, alerts, texts

    def _events(self, now: float) -> None:
        c = self.commander
        events, c.events = c.events, []
        for kind, arg in events:
            if kind == "reached":
                self.links.send(mavlink.MAVLink_mission_item_reached_message(arg), now)
            elif kind == "text":
                severity, text = arg
                self._text(text, severity, now)
        current = (c.mission_current, len(c.mission), c.mission_finished)
        if current != self._last_mission_current:
            self._last_mission_current = current
            self.links.send(self._build(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, now), now)

    def _drain_alerts(self, now: float) -> None:
        if self.alert_channel is not None:
            samples = self.alert_channel.drain(max_items=50)
            self.alerts.extend(
                alerts.decode(samples, vehicle=self.system_id, counters=self.counters, warned=self._warned)
            )
        while self.alerts:
            text, severity = alerts.as_text(self.alerts.popleft())
            self._text(text, severity, now)
            self.counters["alerts_forwarded"] += 1

    def _texts(self, texts: Iterable[str], severity: str, now: float) -> None:
        for text in texts:
            self._text(text, severity, now)

    def _text(self, text: str, severity: str, now: float) -> None:
        """STATUSTEXT; a text longer than 50 characters goes in chunks (MAVLink 2 id/chunk_seq)."""
        self._send_all(self.texts.messages(text, severity), now)
        log.info("statustext (%s): %s", severity, text)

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
            for msg_id in rates.due(streams, now):
                if msg_id not in built:
                    built[msg_id] = self._build(msg_id, now)
                message = built[msg_id]
                if message is not None:
                    self.links.send(message, now, link=link)

    def _build(self, msg_id: int, now: float) -> Any:
        """The message ``msg_id`` from the firmware's latest state, or None if the vehicle has none."""
        state = self.firmware.last_state
        return messages.build(
            msg_id,
            self.firmware,
            home=self.home,
            system_id=self.system_id,
            link_lost=self.failsafes.link_lost,
            plant_live=self._plant_live(now),
            bad_frames=self.links.counters["rejected_bad_frame"],
            time_boot_ms=self.boot_time.update(None if state is None else state.t_s),
        )

    def _send_all(self, outgoing: Iterable[Any], now: float, *, link: int | None = None) -> None:
        for message in outgoing:
            self.links.send(message, now, link=link)
