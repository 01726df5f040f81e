"""The ground-station link end to end: `quav plant` and `quav controller` as processes, and a pymavlink
ground station (and MAVProxy) on real UDP sockets, as a user connects QGroundControl or MAVSDK.

Each test waits for readiness (the vehicle's HEARTBEAT at the ground-station socket), never a fixed
sleep; every wait has a deadline, and a deadline passed is a failure.
"""

from __future__ import annotations

import itertools
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import samples
from mavlink_gcs import Gcs
from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge.gcs import px4
from quav_sitl.contracts import frames, schema

pytestmark = [pytest.mark.timeout(180), pytest.mark.slow]
HOME = frames.ZURICH


_free_port = samples.free_port


class Stack:
    """A plant and a controller flying ``interactive`` (on the ground, disarmed), and a ground station."""

    def __init__(self, tmp: Path, *controller_args: str, gcs: Gcs | None = None) -> None:
        self.gcs = gcs or Gcs()
        port = _free_port()
        py = sys.executable
        self.plant_log, self.controller_log = tmp / "plant.log", tmp / "controller.log"
        self.plant = subprocess.Popen(
            [py, "-m", "quav_sitl", "--port", str(port), "--no-truth", "--scenario", "interactive", "--speed", "max"],
            stdout=subprocess.DEVNULL, stderr=self.plant_log.open("w"),
        )  # fmt: skip
        self.controller = subprocess.Popen(
            [py, "-m", "firmware_bridge", "--port", str(port), "--scenario", "interactive",
             "--gcs", self.gcs.url, *controller_args],
            stdout=subprocess.DEVNULL, stderr=self.controller_log.open("w"),
        )  # fmt: skip
        # ready: the vehicle's HEARTBEAT once it flies on the plant's data (MAV_STATE_BOOT before that)
        self.heartbeat = self.gcs.wait(
            "HEARTBEAT",
            lambda m: m.get_srcSystem() == 1 and m.system_status != mavlink.MAV_STATE_BOOT,
            timeout_s=60,
        )

    def stop(self) -> None:
        for proc in (self.controller, self.plant):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in (self.controller, self.plant):
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self.gcs.close()

    def log(self) -> str:
        return self.controller_log.read_text()


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[Stack]:
    s = Stack(tmp_path, "--no-telemetry")
    try:
        yield s
    finally:
        s.stop()


def _mode(hb: object) -> str | None:
    return px4.mode_name(*px4.decode(hb.custom_mode))  # type: ignore[attr-defined]


def _item(seq: int, command: int, east: float, north: float, up: float) -> object:
    geo = frames.enu_to_geodetic(HOME, (east, north, 0.0))
    return mavlink.MAVLink_mission_item_int_message(
        1, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 1, 0.0, 0.0, 0.0, math.nan,
        round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7), up, mavlink.MAV_MISSION_TYPE_MISSION,
    )  # fmt: skip


def _upload(gcs: Gcs, items: list[object]) -> object:
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), mavlink.MAV_MISSION_TYPE_MISSION))
    while True:
        msg = gcs.wait("MISSION_REQUEST_INT", timeout_s=10) if items else None
        if msg is None:
            break
        gcs.send(items[msg.seq])
        if msg.seq == len(items) - 1:
            break
    return gcs.wait("MISSION_ACK", timeout_s=10)


def _download(gcs: Gcs) -> list[object]:
    gcs.send(mavlink.MAVLink_mission_request_list_message(1, 1, mavlink.MAV_MISSION_TYPE_MISSION))
    count = gcs.wait("MISSION_COUNT", timeout_s=10).count
    items = []
    for seq in range(count):
        gcs.send(mavlink.MAVLink_mission_request_int_message(1, 1, seq, mavlink.MAV_MISSION_TYPE_MISSION))
        items.append(gcs.wait("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s, timeout_s=10))
    gcs.send(
        mavlink.MAVLink_mission_ack_message(
            1, 1, mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_MISSION
        )
    )
    return items


def test_vehicle_identity_streams_and_refusals(stack: Stack) -> None:
    gcs, hb = stack.gcs, stack.heartbeat
    assert (hb.type, hb.autopilot, hb.get_srcComponent()) == (
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_PX4,
        1,
    )
    assert _mode(hb) == "AUTO.LOITER" and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    seen = {m.get_type(): m for m in gcs.collect(3.0)}
    for name in ("SYS_STATUS", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE",
                 "VFR_HUD", "BATTERY_STATUS", "HOME_POSITION", "MISSION_CURRENT"):  # fmt: skip
        assert name in seen, f"no {name} in 3 s"
    status = seen["SYS_STATUS"]
    sensors = (
        mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_AHRS
    )  # fmt: skip
    assert status.onboard_control_sensors_present & sensors == sensors
    assert status.onboard_control_sensors_health & sensors == sensors  # the plant is sending them
    gpi = seen["GLOBAL_POSITION_INT"]
    assert abs(gpi.lat / 1e7 - HOME.lat_deg) < 1e-4 and abs(gpi.lon / 1e7 - HOME.lon_deg) < 1e-4
    assert abs(gpi.relative_alt) < 300  # mm: on the ground
    assert seen["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert seen["BATTERY_STATUS"].battery_remaining == 100

    ack = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    version = gcs.wait("AUTOPILOT_VERSION")
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT

    ack = gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    text = gcs.wait("STATUSTEXT", lambda m: "Takeoff denied" in m.text)
    assert "disarmed" in text.text and text.severity == mavlink.MAV_SEVERITY_WARNING
    assert gcs.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1).result == mavlink.MAV_RESULT_UNSUPPORTED
    assert gcs.set_mode(px4.MAIN_POSCTL).result == mavlink.MAV_RESULT_DENIED
    assert gcs.set_mode(px4.MAIN_OFFBOARD).result == mavlink.MAV_RESULT_DENIED  # no setpoints streaming

    # a faster ATTITUDE stream on request (per wall-clock second)
    ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 20_000)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    gcs.collect(0.3)
    window = gcs.collect(2.0)
    rate = sum(m.get_type() == "ATTITUDE" for m in window) / 2.0
    assert 35 < rate < 60


def test_pymavlink_ground_station_tunes_and_flies_a_mission(stack: Stack) -> None:
    gcs = stack.gcs
    gcs.send(mavlink.MAVLink_param_request_list_message(1, 1))
    first = gcs.wait("PARAM_VALUE")
    values = {first.param_index: first}
    deadline = time.monotonic() + 20
    while len(values) < first.param_count and time.monotonic() < deadline:
        for m in gcs.poll():
            if m.get_type() == "PARAM_VALUE":
                values[m.param_index] = m
    assert sorted(values) == list(range(first.param_count))
    gcs.inbox.clear()
    names = {m.param_id: m for m in values.values()}
    for name in (
        "MIS_TAKEOFF_ALT",
        "RTL_RETURN_ALT",
        "COM_DL_LOSS_T",
        "NAV_DLL_ACT",
        "SMC_C1",
        "PID_POS_P_X",
    ):
        assert name in names
    c1 = names["SMC_C1"].param_value

    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"SMC_C1", c1 + 0.5, mavlink.MAV_PARAM_TYPE_REAL32))
    assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "SMC_C1").param_value == pytest.approx(c1 + 0.5)
    gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"SMC_C1", -1))
    assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "SMC_C1").param_value == pytest.approx(c1 + 0.5)
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"SMC_C1", -3.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "SMC_C1").param_value == pytest.approx(c1 + 0.5)
    assert "SMC_C1" in gcs.wait("STATUSTEXT", lambda m: "SMC_C1" in m.text).text

    square = [(0.0, 0.0, 3.0), (4.0, 0.0, 3.0), (4.0, 4.0, 3.0), (0.0, 4.0, 3.0), (0.0, 0.0, 3.0)]
    items = [_item(0, mavlink.MAV_CMD_NAV_TAKEOFF, *square[0])]
    items += [_item(k + 1, mavlink.MAV_CMD_NAV_WAYPOINT, *p) for k, p in enumerate(square[1:])]
    items.append(_item(5, mavlink.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0))
    assert _upload(gcs, items).type == mavlink.MAV_MISSION_ACCEPTED
    # a broken upload (item 2 sent where 1 was asked for) fails and leaves that mission intact
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 3, mavlink.MAV_MISSION_TYPE_MISSION))
    gcs.wait("MISSION_REQUEST_INT", lambda m: m.seq == 0)
    gcs.send(_item(0, mavlink.MAV_CMD_NAV_WAYPOINT, 9.0, 9.0, 9.0))
    gcs.wait("MISSION_REQUEST_INT", lambda m: m.seq == 1)
    gcs.send(_item(2, mavlink.MAV_CMD_NAV_WAYPOINT, 9.0, 9.0, 9.0))
    assert gcs.wait("MISSION_ACK").type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    kept = _download(gcs)
    assert [(m.seq, m.command, m.x, m.y, m.z) for m in kept] == [
        (m.seq, m.command, m.x, m.y, m.z)
        for m in items  # type: ignore[attr-defined]
    ]

    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_MISSION_START, 0, 0).result == mavlink.MAV_RESULT_ACCEPTED
    reached: list[int] = []
    landed_disarmed = False
    deadline = time.monotonic() + 90
    last_state = None
    while time.monotonic() < deadline and not landed_disarmed:
        for m in gcs.poll():
            if m.get_type() == "MISSION_ITEM_REACHED":
                reached.append(m.seq)
            elif m.get_type() == "EXTENDED_SYS_STATE":
                last_state = m.landed_state
            elif m.get_type() == "HEARTBEAT" and reached and last_state == mavlink.MAV_LANDED_STATE_ON_GROUND:
                landed_disarmed = not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert reached == [0, 1, 2, 3, 4, 5], stack.log()[-3000:]
    assert landed_disarmed, stack.log()[-3000:]
    pos = gcs.fresh("LOCAL_POSITION_NED")
    assert math.hypot(pos.x, pos.y) < 0.5 and abs(pos.z) < 0.2


def test_offboard_setpoints_fly_the_vehicle_and_it_holds_when_they_stop(stack: Stack) -> None:
    gcs = stack.gcs
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    takeoff_amsl = HOME.alt_m + 2.0
    ack = gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, takeoff_amsl)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < -1.9, timeout_s=30)
    target_ned = (2.0, 3.0, -3.0)  # 2 m north, 3 m east, 3 m up
    mask = 0b0000_1101_1111_1000  # position and yaw only

    def setpoint() -> None:
        gcs.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, *target_ned, 0, 0, 0, 0, 0, 0, 0.0, 0.0,
        ))  # fmt: skip

    for _ in range(5):  # PX4's rule: setpoints stream before the switch
        setpoint()
        gcs.collect(0.05)
    assert gcs.set_mode(px4.MAIN_OFFBOARD).result == mavlink.MAV_RESULT_ACCEPTED
    arrived = None
    deadline = time.monotonic() + 30
    while arrived is None and time.monotonic() < deadline:
        setpoint()
        for m in gcs.collect(0.05):
            if m.get_type() == "LOCAL_POSITION_NED" and math.dist((m.x, m.y, m.z), target_ned) < 0.3:
                arrived = m
    assert arrived is not None, stack.log()[-3000:]
    hb = None  # the next heartbeat (1 Hz), streaming on meanwhile: a second without setpoints is a loss
    deadline = time.monotonic() + 5
    while hb is None and time.monotonic() < deadline:
        setpoint()
        hb = next((m for m in gcs.collect(0.05) if m.get_type() == "HEARTBEAT"), None)
    assert hb is not None and _mode(hb) == "OFFBOARD"
    # stop streaming: after COM_OF_LOSS_T (1 s wall) the vehicle holds where it is
    assert gcs.wait("STATUSTEXT", lambda m: "offboard setpoints lost" in m.text.lower(), timeout_s=5)
    hold = gcs.wait("HEARTBEAT", lambda m: _mode(m) == "AUTO.LOITER", timeout_s=5)
    assert hold.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    gcs.collect(1.0)
    pos = gcs.fresh("LOCAL_POSITION_NED")
    assert math.dist((pos.x, pos.y, pos.z), target_ned) < 0.3


def test_ground_station_link_loss_while_flying_returns_to_launch_and_lands(stack: Stack) -> None:
    gcs = stack.gcs
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"COM_DL_LOSS_T", 5.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "COM_DL_LOSS_T").param_value == 5.0
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"RTL_RETURN_ALT", 3.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "RTL_RETURN_ALT").param_value == 3.0
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    ack = gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, HOME.alt_m + 2.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < -1.9, timeout_s=30)
    gcs.send_heartbeats = False
    text = gcs.wait("STATUSTEXT", lambda m: "link lost" in m.text, timeout_s=15)
    assert gcs.last_heartbeat_s is not None
    assert time.monotonic() - gcs.last_heartbeat_s >= 4.9  # COM_DL_LOSS_T after the last heartbeat
    assert text.severity == mavlink.MAV_SEVERITY_CRITICAL
    gcs.wait("HEARTBEAT", lambda m: _mode(m) == "AUTO.RTL", timeout_s=5)
    down = gcs.wait("HEARTBEAT", lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=60)
    assert _mode(down) == "AUTO.RTL"
    pos = gcs.fresh("LOCAL_POSITION_NED")
    assert math.hypot(pos.x, pos.y) < 0.5 and abs(pos.z) < 0.2


def test_with_signing_an_unsigned_arm_is_refused_and_a_signed_one_accepted(tmp_path: Path) -> None:
    key = os.urandom(32)
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(key)
    gcs = Gcs()
    s = Stack(tmp_path, "--no-telemetry", "--signing-key", str(key_file), gcs=gcs)
    try:
        assert (
            s.heartbeat.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED
        )  # outgoing traffic is signed
        gcs.send(
            mavlink.MAVLink_command_long_message(
                1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
            )
        )
        window = gcs.collect(2.0)
        assert not [m for m in window if m.get_type() == "COMMAND_ACK"]
        assert all(
            not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            for m in window
            if m.get_type() == "HEARTBEAT"
        )
        signer = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        signer.signing.secret_key = key
        signer.signing.sign_outgoing = True
        signer.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        wrong = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        wrong.signing.secret_key = os.urandom(32)
        wrong.signing.sign_outgoing = True
        wrong.signing.timestamp = signer.signing.timestamp
        arm = mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        gcs.send(arm, mav=wrong)
        assert not [m for m in gcs.collect(1.0) if m.get_type() == "COMMAND_ACK"]
        # heartbeats at 20 Hz (a signed request): at --speed max the vehicle, armed on the ground and
        # idle, disarms after COM_DISARM_PRFLT (10 s of sim time, about a second of wall time)
        fast = mavlink.MAVLink_command_long_message(
            1,
            1,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            mavlink.MAVLINK_MSG_ID_HEARTBEAT,
            50_000,
            0,
            0,
            0,
            0,
            0,
        )
        gcs.send(fast, mav=signer)
        assert gcs.wait("COMMAND_ACK", timeout_s=5).result == mavlink.MAV_RESULT_ACCEPTED
        gcs.send(arm, mav=signer)
        ack = gcs.wait("COMMAND_ACK", timeout_s=5)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.wait("HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=5)
    finally:
        s.stop()
    log = s.log()
    assert "rejected unsigned" in log and "rejected bad_signature" in log
    counts = samples.logged_counts(log, "; links")  # the links' counters at exit
    assert counts["rejected_unsigned"] == 1 and counts["rejected_bad_signature"] == 1


def test_tlog_reads_back_with_pymavlink(tmp_path: Path) -> None:
    from pymavlink import mavutil

    tlog = tmp_path / "flight.tlog"
    s = Stack(tmp_path, "--no-telemetry", "--tlog", str(tlog))
    try:
        s.gcs.collect(3.0)
    finally:
        s.stop()
    log = mavutil.mavlink_connection(str(tlog), dialect="common")
    kinds: dict[str, int] = {}
    stamps = []
    while (m := log.recv_match()) is not None:
        kinds[m.get_type()] = kinds.get(m.get_type(), 0) + 1
        stamps.append(m._timestamp)
    assert kinds.get("HEARTBEAT", 0) >= 3 and kinds.get("GLOBAL_POSITION_INT", 0) >= 10
    assert kinds.get("BAD_DATA", 0) == 0
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 60


def test_a_predictor_alert_on_zenoh_reaches_the_ground_station_as_statustext(tmp_path: Path) -> None:
    from quav_sitl.tools import zenoh_io

    zport = _free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    router = subprocess.Popen(
        [sys.executable, "-m", "quav_sitl.tools.cli", "router", "--zenoh-listen", endpoint],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    s = None
    try:
        s = Stack(tmp_path, "--zenoh-connect", endpoint)
        with zenoh_io.open_session(zenoh_io.ZenohOptions(connect=(endpoint,))) as session:
            assert session.wait_open(timeout_s=20)
            pub = zenoh_io.declare_publisher(session, zenoh_io.alerts_key(1))
            alert = schema.Alert(
                vehicle=1, run_id=1, t_s=12.0, t_us=12_000_000, level="critical", peak_pred_m=1.4,
                threshold_m=1.0, horizon_s=1.0, message="predicted error 1.40 m > 1.00 m",
            )  # fmt: skip
            text = None
            deadline = time.monotonic() + 30
            while text is None and time.monotonic() < deadline:  # until the subscription has joined
                pub.put(schema.encode(alert))
                for m in s.gcs.collect(0.3):
                    if m.get_type() == "STATUSTEXT" and m.text.startswith("Predictor:"):
                        text = m
            assert text is not None, s.log()[-3000:]
            assert text.severity == mavlink.MAV_SEVERITY_CRITICAL and "1.40 m" in text.text
            pub.put(b"{not json")  # a malformed alert is counted and skipped
            s.gcs.collect(0.5)
    finally:
        if s is not None:
            s.stop()
        router.send_signal(signal.SIGINT)
        router.wait(timeout=10)
    assert "malformed alert payload skipped" in s.log()


@pytest.mark.skipif(shutil.which("mavproxy.py") is None and not (Path(sys.executable).parent / "mavproxy.py").exists(),
                    reason="MAVProxy is not installed (it is in the dev extra)")  # fmt: skip
def test_mavproxy_sees_the_vehicle_its_mode_and_its_position(tmp_path: Path) -> None:
    from pymavlink import mavutil

    mavproxy = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
    port = _free_port(socket.SOCK_DGRAM)
    proc = subprocess.Popen(
        [mavproxy, f"--master=udpin:127.0.0.1:{port}", "--non-interactive", "--state-basedir", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, cwd=tmp_path,
    )  # fmt: skip
    plant_port = _free_port()
    py = sys.executable
    plant = subprocess.Popen([py, "-m", "quav_sitl", "--port", str(plant_port), "--no-truth", "--scenario",
                              "interactive", "--speed", "max"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    controller = subprocess.Popen([py, "-m", "firmware_bridge", "--port", str(plant_port), "--no-telemetry",
                                   "--scenario", "interactive", "--gcs", f"udpout:127.0.0.1:{port}"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    lines: list[str] = []
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line.strip())
            if any("Received" in x and "parameters" in x for x in lines) and any(
                "Mode LOITER" in x for x in lines
            ):
                break
    finally:
        for p in (proc, controller, plant):
            p.send_signal(signal.SIGINT)
        for p in (proc, controller, plant):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
    assert "Detected vehicle 1:1 on link 0" in lines, lines
    assert any(x.endswith("Mode LOITER") for x in lines), lines  # MAVProxy may print its prompt first
    seen = mavutil.mavlink_connection(str(tmp_path / "mav.tlog"), dialect="common")
    position = seen.recv_match(type="GLOBAL_POSITION_INT")
    assert position is not None
    assert abs(position.lat / 1e7 - HOME.lat_deg) < 1e-4 and abs(position.lon / 1e7 - HOME.lon_deg) < 1e-4


def test_time_boot_ms_never_goes_back_across_an_auto_disarm_and_a_new_run(tmp_path: Path) -> None:
    """Issue 23: after an auto-disarm ATTITUDE and LOCAL_POSITION_NED restarted time_boot_ms at 0 while
    the other streams kept counting (MAVProxy: "Time has wrapped"). Flown: arm without taking off (the
    COM_DISARM_PRFLT auto-disarm at 10 s), then the plant's run ends at 15 s and a new one starts (sim
    time from 0 again). Every stream's time_boot_ms keeps counting, and they agree with each other."""
    gcs = Gcs()
    port = _free_port()
    py = sys.executable
    plant = subprocess.Popen(
        [py, "-m", "quav_sitl", "--port", str(port), "--no-truth", "--scenario", "interactive", "--speed", "4",
         "--duration", "15", "--repeat", "2"],
        stdout=subprocess.DEVNULL, stderr=(tmp_path / "plant.log").open("w"),
    )  # fmt: skip
    controller = subprocess.Popen(
        [py, "-m", "firmware_bridge", "--port", str(port), "--scenario", "interactive", "--no-telemetry",
         "--gcs", gcs.url],
        stdout=subprocess.DEVNULL, stderr=(tmp_path / "controller.log").open("w"),
    )  # fmt: skip
    try:
        gcs.wait("HEARTBEAT", lambda m: m.system_status != mavlink.MAV_STATE_BOOT, timeout_s=60)
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
        stamped: list[tuple[str, int]] = []
        texts: list[str] = []
        deadline = time.monotonic() + 60
        while plant.poll() is None and time.monotonic() < deadline:  # the plant ends after its 2nd run
            for m in gcs.poll():
                if m.get_type() == "STATUSTEXT":
                    texts.append(m.text)
                elif hasattr(m, "time_boot_ms"):
                    stamped.append((m.get_type(), m.time_boot_ms))
        assert plant.poll() == 0, (tmp_path / "plant.log").read_text()
    finally:
        for proc in (controller, plant):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in (controller, plant):
            proc.wait(timeout=10)
        gcs.close()
    assert "Disarmed (no take-off)" in texts
    runs = samples.logged_counts((tmp_path / "controller.log").read_text(), "counters")["runs"]
    assert runs == 2  # the second run restarted sim time
    assert {"ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"} <= {t for t, _ in stamped}
    assert max(ms for _, ms in stamped) > 25_000  # both runs' sim time, counted on
    for kind in {t for t, _ in stamped}:
        series = [ms for t, ms in stamped if t == kind]
        assert all(b >= a for a, b in itertools.pairwise(series)), (kind, series)
    everything = [ms for _, ms in stamped]  # one clock: in arrival order, never back by more than 0.5 s
    assert all(b >= a - 500 for a, b in itertools.pairwise(everything))
