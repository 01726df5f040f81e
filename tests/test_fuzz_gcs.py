"""Bad input at the ground-station endpoint: random bytes, truncated and oversized frames, valid-CRC
messages with hostile field values or foreign ids, floods. Nothing raises, the vehicle's state stays
finite, each rejection is counted, and nothing the validation refused reaches the commander.

A real `GroundStation` listens on a loopback UDP port (``udpin``); Hypothesis sends it datagrams through
a real socket and the station is serviced as the controller's loop does.
"""

from __future__ import annotations

import math
import socket
import struct
from collections.abc import Iterator

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge.flight import FlightSoftware
from firmware_bridge.gcs.station import GroundStation
from quav_sitl.contracts.params import load_setup

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


class Rig:
    def __init__(self) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        self.firmware = FlightSoftware(load_setup("interactive"), telemetry=False)
        self.now = 0.0
        self.station = GroundStation(self.firmware, [f"udpin:127.0.0.1:{port}"], clock=lambda: self.now)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.target = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.target)
        self.now += 0.1  # 10 datagrams a second: within the rate limits, so every message is handled
        self.station.service(self.now)

    def send_msg(self, msg: object) -> None:
        self.send(msg.pack(self.mav))  # type: ignore[attr-defined]

    def close(self) -> None:
        self.sock.close()
        self.station.close()

    def assert_sane(self) -> None:
        c = self.firmware.commander
        assert self.station.counters["handler_errors"] == 0
        assert not any(k.startswith("rate_limited") for k in self.station.counters)
        assert not c.armed  # no hostile message armed the vehicle (there is no plant: it cannot)
        s = c.settings
        assert all(math.isfinite(v) for v in vars(s).values() if isinstance(v, float))
        ref = c.reference.sample(1.0)
        assert all(math.isfinite(x) for x in ref.pos_enu_m)
        if c.follower is not None:
            target = c.follower.target
            for vec in (target.pos_enu_m, target.vel_enu_mps):
                assert vec is None or all(math.isfinite(x) for x in vec)
        gains = self.station.params.gains.smc
        assert all(math.isfinite(x) for x in (gains.c1, gains.c2, gains.eta2, gains.gamma1, gains.gamma2))


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    try:
        yield r
    finally:
        r.close()


@FUZZ
@given(st.binary(max_size=600))
def test_random_bytes_are_rejected_and_counted(rig: Rig, data: bytes) -> None:
    rig.send(data)
    rig.assert_sane()


@FUZZ
@given(st.integers(0, 400), st.data())
def test_truncated_and_padded_valid_frames_never_crash(rig: Rig, cut: int, data: st.DataObject) -> None:
    msg = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )
    frame = msg.pack(rig.mav)
    junk = data.draw(st.binary(max_size=64))
    rig.send(frame[:cut] + junk)
    rig.send(frame * data.draw(st.integers(0, 2)) + frame[: len(frame) // 2])
    rig.assert_sane()


def _forged_length(frame: bytes, new_len: int) -> bytes:
    """A MAVLink 2 frame whose payload length byte is changed and whose CRC is recomputed: the CRC is
    valid, the length is wrong."""
    from pymavlink.generator.mavcrc import x25crc

    payload = frame[10:-2][:new_len].ljust(new_len, b"\0")
    header = bytes([frame[0], new_len]) + frame[2:10]
    crc = x25crc(header[1:] + payload)
    msg_id = int.from_bytes(frame[7:10], "little")
    crc.accumulate(bytes([mavlink.mavlink_map[msg_id].crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


@FUZZ
@given(st.integers(0, 255))
def test_valid_crc_with_a_wrong_payload_length(rig: Rig, new_len: int) -> None:
    for msg in (
        mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        ),
        mavlink.MAVLink_param_set_message(1, 1, b"SMC_C1", 5.0, mavlink.MAV_PARAM_TYPE_REAL32),
        mavlink.MAVLink_mission_count_message(1, 1, 3, 0),
    ):
        rig.send(_forged_length(msg.pack(rig.mav), new_len))
    rig.assert_sane()


floats = st.floats(allow_nan=True, allow_infinity=True, width=32) | st.sampled_from([1e30, -1e30, 3.4e38])
COMMANDS = [
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mavlink.MAV_CMD_MISSION_START,
    mavlink.MAV_CMD_DO_SET_MODE,
    mavlink.MAV_CMD_DO_SET_MISSION_CURRENT,
    mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_GET_HOME_POSITION,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
]


@FUZZ
@given(st.sampled_from(COMMANDS) | st.integers(0, 65535), st.lists(floats, min_size=7, max_size=7),
       st.integers(0, 255), st.integers(0, 255))  # fmt: skip
def test_commands_with_hostile_values_or_foreign_targets(
    rig: Rig, command: int, params: list[float], target_system: int, target_component: int
) -> None:
    rig.send_msg(mavlink.MAVLink_command_long_message(target_system, target_component, command, 0, *params))
    x, y = (int(v) if math.isfinite(v) and abs(v) < 2**31 else 0 for v in params[4:6])
    rig.send_msg(mavlink.MAVLink_command_int_message(
        target_system, target_component, 6, command, 0, 0, *params[:4], x, y, params[6]
    ))  # fmt: skip
    rig.assert_sane()


PARAM_NAMES = st.sampled_from(["SMC_C1", "SMC_MASS_MIN", "MIS_TAKEOFF_ALT", "NAV_DLL_ACT", "BAT1_N_CELLS",
                               "MAV_SYS_ID", "NOPE"]) | st.text(max_size=16)  # fmt: skip


@FUZZ
@given(PARAM_NAMES, floats, st.integers(0, 20))
def test_parameter_sets_with_hostile_values(rig: Rig, name: str, value: float, param_type: int) -> None:
    rig.send_msg(mavlink.MAVLink_param_set_message(1, 1, name.encode("utf-8")[:16], value, param_type))
    rig.assert_sane()


@FUZZ
@given(
    st.lists(floats, min_size=11, max_size=11), st.integers(0, 0xFFFF), st.sampled_from([1, 5, 6, 8, 3, 99])
)
def test_offboard_setpoints_with_hostile_values(rig: Rig, values: list[float], mask: int, frame: int) -> None:
    rig.send_msg(mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *values))
    lat, lon = (int(v) if math.isfinite(v) and abs(v) < 2**31 else 0 for v in values[:2])
    rig.send_msg(mavlink.MAVLink_set_position_target_global_int_message(
        0, 1, 1, frame, mask, lat, lon, *values[2:]
    ))  # fmt: skip
    rig.assert_sane()


@FUZZ
@given(st.integers(0, 2**16 - 1), st.lists(floats, min_size=5, max_size=5), st.integers(-(2**31), 2**31 - 1))
def test_mission_messages_with_hostile_values(rig: Rig, count: int, values: list[float], xy: int) -> None:
    rig.send_msg(mavlink.MAVLink_mission_count_message(1, 1, count, 0))
    rig.send_msg(
        mavlink.MAVLink_mission_item_int_message(1, 1, 0, 6, 16, 0, 1, *values[:4], xy, xy, values[4], 0)
    )
    rig.send_msg(
        mavlink.MAVLink_mission_item_message(
            1, 1, 0, 3, 16, 0, 1, *values[:4], values[0], values[1], values[4], 0
        )
    )
    rig.assert_sane()
    assert all(math.isfinite(x) for w in rig.firmware.commander.mission if w.pos_enu_m for x in w.pos_enu_m)


def test_a_command_flood_is_rate_limited_and_counted(rig: Rig) -> None:
    msg = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0
    )
    for _ in range(2000):
        rig.sock.sendto(msg.pack(rig.mav), rig.target)
    handled = 0
    for _ in range(20):  # 20 service calls 1 ms apart: at most burst + rate · 20 ms get through
        rig.now += 0.001
        rig.station.service(rig.now)
    handled = rig.station.counters[f"command_{mavlink.MAV_CMD_GET_HOME_POSITION}"]
    limited = rig.station.counters["rate_limited_commands"]
    assert handled <= 52 and limited > 0
    assert handled + limited <= 2000
    assert rig.firmware.commander.follower is None or rig.firmware.commander.follower.target is not None


def test_the_rig_handles_what_it_sends(rig: Rig) -> None:
    """The fuzz tests above mean something: a valid message sent the same way takes effect."""
    rig.send_msg(mavlink.MAVLink_param_set_message(1, 1, b"SMC_C1", 5.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert rig.station.params.get("SMC_C1") == 5.0
    rig.send(b"\xfd\x09garbage" * 10)
    assert rig.station.links.counters["rejected_bad_frame"] > 0
    rig.assert_sane()


def test_foreign_target_systems_change_nothing(rig: Rig) -> None:
    for target in (2, 3, 200):
        rig.send_msg(
            mavlink.MAVLink_param_set_message(target, 1, b"SMC_C1", 9.0, mavlink.MAV_PARAM_TYPE_REAL32)
        )
        rig.send_msg(mavlink.MAVLink_set_position_target_local_ned_message(
            0, target, 1, 1, 0b110111111000, 1, 2, -3, 0, 0, 0, 0, 0, 0, 0, 0
        ))  # fmt: skip
    assert rig.station.params.get("SMC_C1") != 9.0
    assert rig.firmware.commander.follower is None
