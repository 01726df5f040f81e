"""The vehicle's MAVLink mission protocol (firmware_bridge.gcs.mission), driven by a scripted ground station.

Every message crosses a real MAVLink 2 wire both ways: the GCS packs with its own ids (255/190) and the
vehicle parses, the vehicle's replies are packed as system 1/1 and parsed back by the GCS, so the
protocol sees real source ids and every reply is proven to be a valid MAVLink 2 message.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavwp
from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge.gcs import mission_check
from firmware_bridge.gcs.mission import RESULT_NAMES, MissionItem, MissionItemRejected, MissionProtocol
from quav_sitl.contracts import frames

VEHICLE = (1, 1)
QGC = (255, 190)
MAVSDK = (245, 190)
NAN = math.nan

# four waypoints around PX4's SITL home (Zürich), relative altitude
WAYPOINTS = [
    (47.3977419, 8.5455938, 10.0),
    (47.3980, 8.5460, 12.5),
    (47.3982, 8.5450, 15.0),
    (47.3978, 8.5448, 5.0),
]


def wire(msg: Any, sender: mavlink.MAVLink, receiver: mavlink.MAVLink) -> Any:
    """Pack with the sender's ids, parse with the receiver: the message as it arrives."""
    data = msg.pack(sender)
    assert data[0] == mavlink.PROTOCOL_MARKER_V2
    parsed = receiver.parse_buffer(data)
    assert parsed is not None and len(parsed) == 1
    assert parsed[0].get_type() == msg.get_type()
    return parsed[0]


class Gcs:
    """One ground station talking to one vehicle's mission protocol over a packed/parsed link."""

    def __init__(self, vehicle: MissionProtocol, ids: tuple[int, int] = QGC) -> None:
        self.vehicle = vehicle
        self.ids = ids
        self.tx = mavlink.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
        self.rx = mavlink.MAVLink(None)
        self.vehicle_tx = mavlink.MAVLink(None, srcSystem=VEHICLE[0], srcComponent=VEHICLE[1])
        self.vehicle_rx = mavlink.MAVLink(None)
        self.warnings: list[str] = []

    def _receive(self, replies: list[Any], warnings: list[str]) -> list[Any]:
        self.warnings += warnings
        received = [wire(r, self.vehicle_tx, self.rx) for r in replies]
        for r in received:
            assert (r.get_srcSystem(), r.get_srcComponent()) == VEHICLE
            assert (r.target_system, r.target_component) == self.ids  # replies go to the sender
        return received

    def send(self, msg: Any, *, now_s: float = 0.0) -> list[Any]:
        return self._receive(*self.vehicle.handle(wire(msg, self.tx, self.vehicle_rx), now_s=now_s))

    def poll(self, now_s: float) -> list[Any]:
        return self._receive(*self.vehicle.poll(now_s=now_s))

    def upload(
        self, items: Sequence[Any], *, count: int | None = None, mission_type: int = 0
    ) -> tuple[Any, list[int]]:
        """MISSION_COUNT, then answer each MISSION_REQUEST_INT(seq) with ``items[seq]``; → (final ACK, seqs requested)."""
        n = len(items) if count is None else count
        replies = self.send(mavlink.MAVLink_mission_count_message(*VEHICLE, n, mission_type))
        requested: list[int] = []
        for _ in range(10 * n + 10):
            (reply,) = replies
            if reply.get_type() == "MISSION_ACK":
                return reply, requested
            assert reply.get_type() == "MISSION_REQUEST_INT"  # always the _INT request
            assert reply.mission_type == mission_type
            requested.append(reply.seq)
            replies = self.send(items[reply.seq])
        raise AssertionError("the upload did not end")

    def download(self, *, legacy: bool = False) -> list[Any]:
        (count,) = self.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE, 0))
        assert count.get_type() == "MISSION_COUNT" and count.mission_type == 0
        request = (
            mavlink.MAVLink_mission_request_message if legacy else mavlink.MAVLink_mission_request_int_message
        )
        items = []
        for seq in range(count.count):
            (item,) = self.send(request(*VEHICLE, seq, 0))
            assert item.get_type() == ("MISSION_ITEM" if legacy else "MISSION_ITEM_INT")
            assert item.seq == seq and item.mission_type == 0
            items.append(item)
        assert self.send(mavlink.MAVLink_mission_ack_message(*VEHICLE, mavlink.MAV_MISSION_ACCEPTED, 0)) == []
        return items


def item_int(
    seq: int,
    lat: float = WAYPOINTS[0][0],
    lon: float = WAYPOINTS[0][1],
    alt: float = 10.0,
    *,
    command: int = mavlink.MAV_CMD_NAV_WAYPOINT,
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    params: tuple[float, float, float, float] = (0.0, 0.5, 0.0, NAN),
    x: int | None = None,
    y: int | None = None,
    target: tuple[int, int] = VEHICLE,
) -> mavlink.MAVLink_mission_item_int_message:
    xi = round(lat * 1e7) if x is None else x
    yi = round(lon * 1e7) if y is None else y
    return mavlink.MAVLink_mission_item_int_message(
        *target, seq, frame, command, int(seq == 0), 1, *params, xi, yi, alt, 0
    )


def item_float(
    seq: int,
    lat: float,
    lon: float,
    alt: float,
    *,
    command: int = mavlink.MAV_CMD_NAV_WAYPOINT,
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
) -> mavlink.MAVLink_mission_item_message:
    return mavlink.MAVLink_mission_item_message(
        *VEHICLE, seq, frame, command, 0, 1, 0.0, 0.0, 0.0, NAN, lat, lon, alt, 0
    )


def four_waypoints() -> list[Any]:
    return [item_int(i, lat, lon, alt) for i, (lat, lon, alt) in enumerate(WAYPOINTS)]


class Recorder:
    def __init__(self) -> None:
        self.missions: list[tuple[MissionItem, ...]] = []

    def __call__(self, mission: tuple[MissionItem, ...]) -> None:
        self.missions.append(mission)


@pytest.fixture
def recorder() -> Recorder:
    return Recorder()


@pytest.fixture
def vehicle(recorder: Recorder) -> MissionProtocol:
    return MissionProtocol(system_id=1, on_mission=recorder)


@pytest.fixture
def gcs(vehicle: MissionProtocol) -> Gcs:
    return Gcs(vehicle)


@pytest.fixture
def uploaded(gcs: Gcs, recorder: Recorder) -> tuple[MissionItem, ...]:
    """The vehicle holding the four-waypoint mission (the 'old mission' of the failure tests)."""
    ack, _ = gcs.upload(four_waypoints())
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    recorder.missions.clear()
    gcs.warnings.clear()
    return gcs.vehicle.mission


def assert_rejected(
    gcs: Gcs, items: list[Any], result: int, warning: str, old: tuple[MissionItem, ...], recorder: Recorder
) -> None:
    ack, _ = gcs.upload(items)
    assert ack.get_type() == "MISSION_ACK"
    assert (ack.type, ack.mission_type) == (result, 0)
    assert gcs.warnings == [warning]
    assert gcs.vehicle.mission is old  # the old mission, intact
    assert recorder.missions == []
    assert not gcs.vehicle.busy


# --------------------------------------------------------------------------------------------- upload


def test_four_waypoint_upload_is_accepted(gcs: Gcs, recorder: Recorder) -> None:
    ack, requested = gcs.upload(four_waypoints())
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, 0)
    assert requested == [0, 1, 2, 3]
    mission = gcs.vehicle.mission
    assert recorder.missions == [mission]
    assert [m.seq for m in mission] == [0, 1, 2, 3]
    for m, (lat, lon, alt) in zip(mission, WAYPOINTS, strict=True):
        assert m.command == mavlink.MAV_CMD_NAV_WAYPOINT
        assert m.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and m.relative_alt
        assert m.lat_deg == pytest.approx(lat, abs=1e-7) and m.lon_deg == pytest.approx(lon, abs=1e-7)
        assert m.alt_m == alt
        assert (m.param1, m.param2, m.param3) == (0.0, 0.5, 0.0) and math.isnan(m.param4)
        assert m.autocontinue and m.has_position
    assert gcs.warnings == []
    assert gcs.vehicle.counters["upload_ok"] == 1
    assert not gcs.vehicle.busy


def test_download_returns_the_uploaded_items(gcs: Gcs, uploaded: tuple[MissionItem, ...]) -> None:
    sent = four_waypoints()
    got = gcs.download()
    assert len(got) == 4
    for s, g in zip(sent, got, strict=True):
        assert (g.seq, g.frame, g.command, g.autocontinue) == (s.seq, s.frame, s.command, 1)
        assert (g.x, g.y) == (s.x, s.y)  # degE7 exactly: lat/lon to 1e-7 deg
        assert g.z == s.z
        assert (g.param1, g.param2, g.param3) == (s.param1, s.param2, s.param3) and math.isnan(g.param4)
    assert gcs.vehicle.counters["download"] == 1 and gcs.vehicle.counters["download_ok"] == 1
    assert not gcs.vehicle.busy


def test_legacy_mission_item_upload(gcs: Gcs) -> None:
    items = [item_float(i, lat, lon, alt) for i, (lat, lon, alt) in enumerate(WAYPOINTS)]
    ack, requested = gcs.upload(items)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and requested == [0, 1, 2, 3]
    mission = gcs.vehicle.mission
    for m, (lat, lon, alt) in zip(mission, WAYPOINTS, strict=True):
        assert m.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT and m.relative_alt
        assert m.lat_deg == pytest.approx(lat, abs=1e-5)  # float32 degrees: ~1e-6 deg resolution
        assert m.lon_deg == pytest.approx(lon, abs=1e-5)
        assert m.alt_m == alt
    # downloaded as PX4 writes them: the _INT frame in MISSION_ITEM_INT, the float frame in MISSION_ITEM
    assert {g.frame for g in gcs.download()} == {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
    legacy = gcs.download(legacy=True)
    assert {g.frame for g in legacy} == {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT}
    assert [(g.x, g.y) for g in legacy] == [(m.lat_deg, m.lon_deg) for m in mission]  # float32 both ways


def test_amsl_frame_and_takeoff_land_rtl_items(gcs: Gcs) -> None:
    items = [
        item_int(0, 0.0, 0.0, 5.0, command=mavlink.MAV_CMD_NAV_TAKEOFF, frame=mavlink.MAV_FRAME_GLOBAL_INT),
        item_int(1, 47.39, 8.54, 500.0, frame=mavlink.MAV_FRAME_GLOBAL_INT),
        item_int(
            2, 0.0, 0.0, 0.0, command=mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=mavlink.MAV_FRAME_MISSION
        ),
        item_int(3, 47.391, 8.541, 0.0, command=mavlink.MAV_CMD_NAV_LAND),
        item_float(4, NAN, NAN, 0.0, command=mavlink.MAV_CMD_NAV_LAND),
    ]
    ack, _ = gcs.upload(items)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    takeoff, wp, rtl, land, land_here = gcs.vehicle.mission
    assert not takeoff.has_position and takeoff.alt_m == 5.0 and not takeoff.relative_alt
    assert wp.has_position and wp.alt_m == 500.0 and not wp.relative_alt
    assert rtl.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH and not rtl.has_position
    assert land.has_position and land.lat_deg == pytest.approx(47.391, abs=1e-7)
    assert not land_here.has_position
    got = gcs.download()
    assert [(g.x, g.y) for g in got] == [(0, 0), (473900000, 85400000), (0, 0), (473910000, 85410000), (0, 0)]
    assert [g.frame for g in got] == [5, 5, 2, 6, 6]


def test_out_of_sequence_item_is_invalid_sequence(
    gcs: Gcs, uploaded: tuple[MissionItem, ...], recorder: Recorder
) -> None:
    items = four_waypoints()
    items[2] = item_int(3)  # the GCS answers the request for 2 with item 3
    assert_rejected(
        gcs,
        items,
        mavlink.MAV_MISSION_INVALID_SEQUENCE,
        "Mission upload failed: expected item 2, got item 3",
        uploaded,
        recorder,
    )
    assert gcs.vehicle.counters["upload_failed_invalid_sequence"] == 1


@pytest.mark.parametrize(
    ("bad", "result", "warning", "counter"),
    [
        (
            item_int(2, command=mavlink.MAV_CMD_DO_CHANGE_SPEED),
            mavlink.MAV_MISSION_UNSUPPORTED,
            "Mission upload failed: item 2 has unsupported command 178",
            "upload_failed_unsupported",
        ),
        (
            item_int(2, frame=mavlink.MAV_FRAME_LOCAL_NED),
            mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
            "Mission upload failed: item 2 has unsupported frame 1",
            "upload_failed_unsupported_frame",
        ),
        (
            item_int(2, frame=mavlink.MAV_FRAME_MISSION),
            mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
            "Mission upload failed: item 2 has frame 2 but command 16 needs a position",
            "upload_failed_unsupported_frame",
        ),
        (
            item_int(2, 91.0, 8.5),
            mavlink.MAV_MISSION_INVALID_PARAM5_X,
            "Mission upload failed: item 2 has invalid latitude 91.0",
            "upload_failed_invalid_param5_x",
        ),
        (
            item_int(2, 47.0, -180.5),
            mavlink.MAV_MISSION_INVALID_PARAM6_Y,
            "Mission upload failed: item 2 has invalid longitude -180.5",
            "upload_failed_invalid_param6_y",
        ),
        (
            item_int(2, alt=NAN),
            mavlink.MAV_MISSION_INVALID_PARAM7,
            "Mission upload failed: item 2 has invalid altitude nan",
            "upload_failed_invalid_param7",
        ),
        (
            item_float(2, NAN, 8.5, 10.0),
            mavlink.MAV_MISSION_INVALID_PARAM5_X,
            "Mission upload failed: item 2 has invalid latitude nan",
            "upload_failed_invalid_param5_x",
        ),
        (
            item_float(
                2, NAN, NAN, 10.0
            ),  # "here" is for take-off and land only: a waypoint needs a position
            mavlink.MAV_MISSION_INVALID_PARAM5_X,
            "Mission upload failed: item 2 has invalid latitude nan",
            "upload_failed_invalid_param5_x",
        ),
        (
            item_int(2, 0.0, 0.0, math.inf, command=mavlink.MAV_CMD_NAV_TAKEOFF),
            mavlink.MAV_MISSION_INVALID_PARAM7,
            "Mission upload failed: item 2 has invalid altitude inf",
            "upload_failed_invalid_param7",
        ),
    ],
    ids=[
        "command",
        "frame",
        "rtl-frame-for-waypoint",
        "latitude",
        "longitude",
        "nan-alt",
        "nan-lat",
        "nan-here",
        "inf-takeoff",
    ],
)
def test_invalid_item_is_refused_and_the_old_mission_stays(
    gcs: Gcs,
    uploaded: tuple[MissionItem, ...],
    recorder: Recorder,
    bad: Any,
    result: int,
    warning: str,
    counter: str,
) -> None:
    items = four_waypoints()
    items[2] = bad
    assert_rejected(gcs, items, result, warning, uploaded, recorder)
    assert gcs.vehicle.counters[counter] == 1


def test_too_many_items_is_no_space(gcs: Gcs, uploaded: tuple[MissionItem, ...], recorder: Recorder) -> None:
    (ack,) = gcs.send(mavlink.MAVLink_mission_count_message(*VEHICLE, 501, 0))
    assert (ack.get_type(), ack.type, ack.mission_type) == ("MISSION_ACK", mavlink.MAV_MISSION_NO_SPACE, 0)
    assert gcs.warnings == ["Mission upload failed: 501 items, the vehicle takes at most 500"]
    assert gcs.vehicle.mission is uploaded and recorder.missions == [] and not gcs.vehicle.busy
    assert gcs.vehicle.counters["upload_failed_no_space"] == 1
    # exactly max_items is fine
    small = MissionProtocol(system_id=1, max_items=4)
    ack, _ = Gcs(small).upload(four_waypoints())
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED


def test_duplicate_of_the_previous_item_is_ignored(gcs: Gcs) -> None:
    items = four_waypoints()
    gcs.send(mavlink.MAVLink_mission_count_message(*VEHICLE, 4, 0))
    gcs.send(items[0])
    (req,) = gcs.send(items[1])
    assert (req.get_type(), req.seq) == ("MISSION_REQUEST_INT", 2)
    (req,) = gcs.send(items[1])  # our request for 2 crossed a retransmitted 1
    assert (req.get_type(), req.seq) == ("MISSION_REQUEST_INT", 2)
    gcs.send(items[2])
    (ack,) = gcs.send(items[3])
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert [m.seq for m in gcs.vehicle.mission] == [0, 1, 2, 3]
    assert gcs.vehicle.counters["duplicate_item"] == 1 and gcs.warnings == []


def test_last_item_again_after_the_ack_gets_the_ack_again(
    gcs: Gcs, uploaded: tuple[MissionItem, ...]
) -> None:
    (ack,) = gcs.send(four_waypoints()[3])  # our ACK was lost; the GCS retransmits its last item
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, 0)
    assert gcs.vehicle.mission is uploaded
    assert gcs.send(four_waypoints()[1]) == []  # a stray older item: nothing to answer
    assert gcs.vehicle.counters["upload_ack_resent"] == 1


def test_timeout_retransmits_then_cancels(
    gcs: Gcs, uploaded: tuple[MissionItem, ...], recorder: Recorder
) -> None:
    vehicle = gcs.vehicle
    gcs.send(mavlink.MAVLink_mission_count_message(*VEHICLE, 4, 0), now_s=100.0)
    (req,) = gcs.send(four_waypoints()[0], now_s=100.25)
    assert req.seq == 1
    assert gcs.poll(101.0) == []  # 0.75 s since the request went out
    for k in range(1, 6):
        (again,) = gcs.poll(100.25 + k)
        assert (again.get_type(), again.seq, again.mission_type) == ("MISSION_REQUEST_INT", 1, 0)
        assert gcs.poll(100.25 + k + 0.5) == []
    assert vehicle.counters["retransmit"] == 5 and vehicle.busy
    (ack,) = gcs.poll(106.25)
    assert (ack.get_type(), ack.type, ack.mission_type) == (
        "MISSION_ACK",
        mavlink.MAV_MISSION_OPERATION_CANCELLED,
        0,
    )
    assert gcs.warnings == ["Mission upload failed: no answer for item 1 after 5 retries"]
    assert vehicle.mission is uploaded and recorder.missions == [] and not vehicle.busy
    assert vehicle.counters["upload_failed_timeout"] == 1
    assert gcs.poll(200.0) == []
    assert gcs.send(four_waypoints()[1], now_s=200.0) == []  # too late: no transfer any more


def test_an_answer_resets_the_retries(gcs: Gcs) -> None:
    items = four_waypoints()
    gcs.send(mavlink.MAVLink_mission_count_message(*VEHICLE, 4, 0), now_s=0.0)
    for seq in range(4):  # the request for each item goes out at 10 * seq and is retransmitted 4 times
        for k in range(1, 5):
            (again,) = gcs.poll(seq * 10.0 + k)
            assert again.seq == seq
        (reply,) = gcs.send(items[seq], now_s=seq * 10.0 + 10.0)
    assert (reply.get_type(), reply.type) == ("MISSION_ACK", mavlink.MAV_MISSION_ACCEPTED)
    assert gcs.vehicle.counters["retransmit"] == 16 and gcs.vehicle.counters["upload_failed_timeout"] == 0


def test_new_count_from_the_same_partner_restarts(gcs: Gcs, uploaded: tuple[MissionItem, ...]) -> None:
    gcs.send(mavlink.MAVLink_mission_count_message(*VEHICLE, 4, 0))
    gcs.send(item_int(0))
    ack, requested = gcs.upload([item_int(0, 1.0, 2.0), item_int(1, 3.0, 4.0)])
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and requested == [0, 1]
    assert [(m.lat_deg, m.lon_deg) for m in gcs.vehicle.mission] == [(1.0, 2.0), (3.0, 4.0)]
    assert gcs.vehicle.counters["upload_restarted"] == 1


def test_gcs_cancel_ends_the_upload(gcs: Gcs, uploaded: tuple[MissionItem, ...]) -> None:
    gcs.send(mavlink.MAVLink_mission_count_message(*VEHICLE, 4, 0))
    gcs.send(item_int(0))
    ack = mavlink.MAVLink_mission_ack_message(*VEHICLE, mavlink.MAV_MISSION_OPERATION_CANCELLED, 0)
    assert gcs.send(ack) == []
    assert gcs.warnings == ["Mission upload cancelled by the ground station (operation_cancelled)"]
    assert gcs.vehicle.mission is uploaded and not gcs.vehicle.busy


def test_upload_of_zero_items_clears(gcs: Gcs, uploaded: tuple[MissionItem, ...], recorder: Recorder) -> None:
    ack, requested = gcs.upload([])
    assert (ack.type, ack.mission_type, requested) == (mavlink.MAV_MISSION_ACCEPTED, 0, [])
    assert gcs.vehicle.mission == () and recorder.missions == [()]


# ------------------------------------------------------------------------------------------- download


def test_download_of_an_empty_mission(gcs: Gcs) -> None:
    assert gcs.download() == []
    assert not gcs.vehicle.busy


def test_download_request_out_of_range_is_invalid_sequence(
    gcs: Gcs, uploaded: tuple[MissionItem, ...]
) -> None:
    (count,) = gcs.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE, 0))
    assert count.count == 4
    (ack,) = gcs.send(mavlink.MAVLink_mission_request_int_message(*VEHICLE, 4, 0))
    assert (ack.get_type(), ack.type, ack.mission_type) == (
        "MISSION_ACK",
        mavlink.MAV_MISSION_INVALID_SEQUENCE,
        0,
    )
    assert gcs.warnings == ["Mission download failed: item 4 requested, the mission has 4"]
    assert not gcs.vehicle.busy and gcs.vehicle.counters["download_failed_invalid_sequence"] == 1


def test_download_repeats_are_answered(gcs: Gcs, uploaded: tuple[MissionItem, ...]) -> None:
    gcs.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE, 0))
    (a,) = gcs.send(mavlink.MAVLink_mission_request_int_message(*VEHICLE, 0, 0))
    (b,) = gcs.send(mavlink.MAVLink_mission_request_int_message(*VEHICLE, 0, 0))
    assert a.seq == b.seq == 0 and (a.x, a.y, a.z) == (b.x, b.y, b.z)


def test_silent_download_partner_is_dropped(gcs: Gcs, uploaded: tuple[MissionItem, ...]) -> None:
    gcs.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE, 0), now_s=10.0)
    gcs.send(mavlink.MAVLink_mission_request_int_message(*VEHICLE, 0, 0), now_s=10.5)
    assert gcs.poll(16.4) == [] and gcs.vehicle.busy  # 5.9 s < timeout_s * (max_retries + 1)
    assert gcs.poll(16.5) == [] and not gcs.vehicle.busy
    assert gcs.warnings == ["Mission download abandoned: 255/190 stopped at item 1"]


# ------------------------------------------------------------------------------------------ partners


def test_busy_with_another_partner_is_denied(gcs: Gcs, uploaded: tuple[MissionItem, ...]) -> None:
    other = Gcs(gcs.vehicle, MAVSDK)
    gcs.send(mavlink.MAVLink_mission_count_message(*VEHICLE, 4, 0))
    for msg, what in [
        (mavlink.MAVLink_mission_count_message(*VEHICLE, 2, 0), "upload"),
        (mavlink.MAVLink_mission_request_list_message(*VEHICLE, 0), "download"),
        (mavlink.MAVLink_mission_clear_all_message(*VEHICLE, 0), "clear"),
    ]:
        (ack,) = other.send(msg)
        assert (ack.get_type(), ack.type, ack.mission_type) == ("MISSION_ACK", mavlink.MAV_MISSION_DENIED, 0)
        assert other.warnings[-1] == f"Mission {what} refused: busy with an upload from 255/190"
    assert other.send(item_int(0)) == []  # the other partner's items are not ours to take
    # fence and rally need no state: answered even now
    (count,) = other.send(
        mavlink.MAVLink_mission_request_list_message(*VEHICLE, mavlink.MAV_MISSION_TYPE_FENCE)
    )
    assert (count.count, count.mission_type) == (0, mavlink.MAV_MISSION_TYPE_FENCE)
    # the first partner is undisturbed
    items = four_waypoints()
    for seq in range(3):
        (req,) = gcs.send(items[seq])
        assert req.seq == seq + 1
    (ack,) = gcs.send(items[3])
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    # and now the other one may
    ack, _ = other.upload([item_int(0, 1.0, 1.0)])
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and len(gcs.vehicle.mission) == 1


def test_a_download_blocks_others_until_its_items_are_all_sent(
    gcs: Gcs, uploaded: tuple[MissionItem, ...]
) -> None:
    other = Gcs(gcs.vehicle, MAVSDK)
    gcs.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE, 0))
    (ack,) = other.send(mavlink.MAVLink_mission_count_message(*VEHICLE, 1, 0))
    assert ack.type == mavlink.MAV_MISSION_DENIED
    assert other.warnings == ["Mission upload refused: busy with a download to 255/190"]
    for seq in range(4):
        gcs.send(mavlink.MAVLink_mission_request_int_message(*VEHICLE, seq, 0))
    # every item sent, the final ACK lost: the download no longer blocks (as PX4)
    ack, _ = other.upload([item_int(0)])
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED


# -------------------------------------------------------------------------------------- fence, rally


@pytest.mark.parametrize("mission_type", [mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_RALLY])
def test_fence_and_rally_are_empty(gcs: Gcs, uploaded: tuple[MissionItem, ...], mission_type: int) -> None:
    (count,) = gcs.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE, mission_type))
    assert (count.get_type(), count.count, count.mission_type) == ("MISSION_COUNT", 0, mission_type)
    assert gcs.send(mavlink.MAVLink_mission_ack_message(*VEHICLE, 0, mission_type)) == []
    ack, _ = gcs.upload([], mission_type=mission_type)
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, mission_type)
    (ack,) = gcs.send(mavlink.MAVLink_mission_count_message(*VEHICLE, 3, mission_type))
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
    name = {1: "fence", 2: "rally"}[mission_type]
    assert gcs.warnings == [f"Mission upload failed: {name} is not supported"]
    (ack,) = gcs.send(mavlink.MAVLink_mission_clear_all_message(*VEHICLE, mission_type))
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, mission_type)
    assert gcs.vehicle.mission is uploaded  # the mission is another list


def test_unknown_mission_type_is_unsupported(gcs: Gcs) -> None:
    (ack,) = gcs.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE, 7))
    assert (ack.get_type(), ack.type, ack.mission_type) == ("MISSION_ACK", mavlink.MAV_MISSION_UNSUPPORTED, 7)
    assert gcs.warnings == ["Mission download refused: unsupported mission type 7"]


# ----------------------------------------------------------------------------------- clear, set current


@pytest.mark.parametrize("mission_type", [mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_ALL])
def test_clear_all(
    gcs: Gcs, uploaded: tuple[MissionItem, ...], recorder: Recorder, mission_type: int
) -> None:
    (ack,) = gcs.send(mavlink.MAVLink_mission_clear_all_message(*VEHICLE, mission_type))
    assert (ack.get_type(), ack.type, ack.mission_type) == (
        "MISSION_ACK",
        mavlink.MAV_MISSION_ACCEPTED,
        mission_type,
    )
    assert gcs.vehicle.mission == () and recorder.missions == [()]
    assert gcs.download() == []


def test_set_current_in_and_out_of_range(recorder: Recorder) -> None:
    asked: list[int] = []

    def on_set_current(seq: int) -> bool:
        asked.append(seq)
        return seq != 2  # the vehicle refuses item 2

    vehicle = MissionProtocol(system_id=1, on_mission=recorder, on_set_current=on_set_current)
    gcs = Gcs(vehicle)
    gcs.upload(four_waypoints())
    assert gcs.send(mavlink.MAVLink_mission_set_current_message(*VEHICLE, 3)) == []
    assert gcs.send(mavlink.MAVLink_mission_set_current_message(*VEHICLE, 4)) == []
    assert gcs.send(mavlink.MAVLink_mission_set_current_message(*VEHICLE, 2)) == []
    assert asked == [3, 2]
    assert gcs.warnings == [
        "Mission set current refused: item 4 not in the mission of 4",
        "Mission set current refused: item 2 refused by the vehicle",
    ]
    assert vehicle.counters["set_current"] == 1 and vehicle.counters["set_current_refused"] == 2


# --------------------------------------------------------------------------------------- addressing


@pytest.mark.parametrize("target", [(2, 1), (1, 2), (3, 0)])
def test_messages_to_another_system_are_ignored(gcs: Gcs, target: tuple[int, int]) -> None:
    for msg in [
        mavlink.MAVLink_mission_count_message(*target, 2, 0),
        mavlink.MAVLink_mission_request_list_message(*target, 0),
        mavlink.MAVLink_mission_clear_all_message(*target, 0),
        mavlink.MAVLink_mission_set_current_message(*target, 0),
        item_int(0, target=target),
    ]:
        assert gcs.send(msg) == []
    assert not gcs.vehicle.busy and gcs.warnings == []
    assert gcs.vehicle.counters["ignored_other_target"] == 5


@pytest.mark.parametrize("target", [(0, 0), (1, 0), (1, mavlink.MAV_COMP_ID_MISSIONPLANNER)])
def test_broadcast_and_mission_planner_targets_are_ours(gcs: Gcs, target: tuple[int, int]) -> None:
    (count,) = gcs.send(mavlink.MAVLink_mission_request_list_message(*target, 0))
    assert count.get_type() == "MISSION_COUNT"


def test_other_messages_are_ignored(vehicle: MissionProtocol) -> None:
    heartbeat = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    assert vehicle.handle(heartbeat, now_s=0.0) == ([], [])
    assert vehicle.handle(object(), now_s=0.0) == ([], [])


def test_item_parser_directly() -> None:
    with pytest.raises(MissionItemRejected) as e:
        MissionItem.from_message(item_int(0, x=900_000_001, y=0))
    assert e.value.result == mavlink.MAV_MISSION_INVALID_PARAM5_X
    here = MissionItem.from_message(
        item_int(0, x=2**31 - 1, y=2**31 - 1, command=mavlink.MAV_CMD_NAV_TAKEOFF)
    )  # INT32_MAX: MAVLink's "unset"
    assert not here.has_position
    edge = MissionItem.from_message(item_int(0, x=-900_000_000, y=1_800_000_000))
    assert (edge.lat_deg, edge.lon_deg) == (-90.0, 180.0)
    assert edge.to_message(255, 190).x == -900_000_000


# ------------------------------------------------------------------------------------------- property

PARTNERS = [QGC, MAVSDK]
COMMANDS = [16, 20, 21, 22, 178]
FRAMES = [0, 1, 2, 3, 5, 6, 10]
coord = st.one_of(st.integers(-1_900_000_000, 1_900_000_000), st.sampled_from([0, 2**31 - 1, -(2**31)]))
fcoord = st.one_of(st.floats(-200, 200, width=32), st.sampled_from([0.0, NAN, math.inf]))
alt = st.one_of(st.floats(-100, 1000, width=32), st.sampled_from([NAN, math.inf, -math.inf]))
seq = st.integers(0, 6)
mtype = st.sampled_from([0, 0, 0, 1, 2, 255, 7])
target = st.sampled_from([VEHICLE, VEHICLE, VEHICLE, (0, 0), (2, 1)])


def _msg(kind: str, t: tuple[int, int], data: Any) -> Any:
    if kind == "count":
        mission_type = data.draw(st.sampled_from([0, 0, 0, 0, 0, 1, 2, 7]))
        return mavlink.MAVLink_mission_count_message(*t, data.draw(st.integers(0, 6)), mission_type)
    if kind == "item_int":
        return mavlink.MAVLink_mission_item_int_message(
            *t, data.draw(seq), data.draw(st.sampled_from(FRAMES)), data.draw(st.sampled_from(COMMANDS)), 0, 1,
            0.0, 0.0, 0.0, NAN, data.draw(coord), data.draw(coord), data.draw(alt), data.draw(mtype),
        )  # fmt: skip
    if kind == "item":
        return mavlink.MAVLink_mission_item_message(
            *t, data.draw(seq), data.draw(st.sampled_from(FRAMES)), data.draw(st.sampled_from(COMMANDS)), 0, 1,
            0.0, 0.0, 0.0, NAN, data.draw(fcoord), data.draw(fcoord), data.draw(alt), data.draw(mtype),
        )  # fmt: skip
    if kind == "request_list":
        return mavlink.MAVLink_mission_request_list_message(*t, data.draw(mtype))
    if kind == "request_int":
        return mavlink.MAVLink_mission_request_int_message(*t, data.draw(seq), data.draw(mtype))
    if kind == "request":
        return mavlink.MAVLink_mission_request_message(*t, data.draw(seq), data.draw(mtype))
    if kind == "ack":
        return mavlink.MAVLink_mission_ack_message(*t, data.draw(st.integers(0, 15)), data.draw(mtype))
    if kind == "clear":
        return mavlink.MAVLink_mission_clear_all_message(*t, data.draw(mtype))
    return mavlink.MAVLink_mission_set_current_message(*t, data.draw(seq))


def _same(a: MissionItem, b: MissionItem) -> bool:
    return all(
        (x == y) or (isinstance(x, float) and math.isnan(x) and math.isnan(y))
        for x, y in zip(vars(a).values(), vars(b).values(), strict=True)
    )


KINDS = ["count", "count", "next", "next", "next", "next", "next", "next", "item_int", "item", "request_list", "request_int", "request",
         "ack", "clear", "set_current", "poll"]  # fmt: skip
TOTALS: collections.Counter[str] = collections.Counter()  # what the property reached (printed with -s)


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_random_message_sequences_never_raise_nor_corrupt_the_mission(data: Any) -> None:
    recorder = Recorder()
    vehicle = MissionProtocol(system_id=1, max_items=5, timeout_s=1.0, max_retries=2, on_mission=recorder)
    links = {p: Gcs(vehicle, p) for p in PARTNERS}
    # per partner: the count it last announced and every item it sent since (seq -> parsed items)
    sent: dict[tuple[int, int], tuple[int, dict[int, list[MissionItem]]]] = {p: (-1, {}) for p in PARTNERS}
    wanted: dict[tuple[int, int], int] = {}
    now = 0.0
    for _ in range(data.draw(st.integers(1, 40))):
        before = vehicle.mission
        kind = data.draw(st.sampled_from(KINDS))
        now += data.draw(st.sampled_from([0.0, 0.1, 0.6, 1.0, 3.0]))
        partner = data.draw(st.sampled_from([QGC, QGC, QGC, MAVSDK]))
        link = links[partner]
        if kind == "poll":  # the replies go to the transfer's partner, whichever it is
            replies = [wire(r, link.vehicle_tx, link.rx) for r in vehicle.poll(now_s=now)[0]]
        else:
            if kind == "next":  # a valid waypoint for the item this partner was last asked for
                lat = data.draw(st.integers(-900_000_000, 900_000_000))
                lon = data.draw(st.integers(-1_800_000_000, 1_800_000_000))
                msg = item_int(
                    wanted.get(partner, 0), x=lat, y=lon, alt=data.draw(st.floats(-100, 1000, width=32))
                )
                kind = "item_int"
            else:
                msg = _msg(kind, data.draw(target), data)
            ours = (msg.target_system, msg.target_component) in (VEHICLE, (0, 0))
            if ours and kind == "count" and msg.mission_type == 0:
                sent[partner] = (msg.count, {})
            if ours and kind.startswith("item"):
                try:
                    parsed = MissionItem.from_message(wire(msg, link.tx, link.vehicle_rx))
                    sent[partner][1].setdefault(msg.seq, []).append(parsed)
                except MissionItemRejected:
                    pass
            replies = link.send(msg, now_s=now)
        for r in replies:
            if r.get_type() == "MISSION_REQUEST_INT":
                wanted[(r.target_system, r.target_component)] = r.seq
        after = vehicle.mission
        if after is before:
            continue
        # the mission changed: only by an ACCEPTED ACK, with the new mission handed to on_mission
        assert any(r.get_type() == "MISSION_ACK" and r.type == 0 for r in replies)
        assert recorder.missions[-1] is after
        if after:  # a complete upload by this partner: its count, every item one it sent for that seq
            count, items = sent[partner]
            assert len(after) == count <= vehicle.max_items
            for i, m in enumerate(after):
                assert m.seq == i and any(_same(m, s) for s in items.get(i, []))
    assert vehicle.mission == (recorder.missions[-1] if recorder.missions else ())
    TOTALS.update(vehicle.counters)
    TOTALS["missions_of_2_or_more"] += sum(len(m) >= 2 for m in recorder.missions)


# ------------------------------------------------------------------ feasibility on upload (issue 23)

HOME = frames.ZURICH
SQUARE = Path(__file__).resolve().parents[1] / "examples" / "missions" / "square.waypoints"


def _checked_vehicle(recorder: Recorder, *, first_max_m: float = 900.0, between_max_m: float = 900.0) -> Gcs:
    def check(items: tuple[MissionItem, ...]) -> mission_check.Refusal | None:
        return mission_check.check(
            items, home=HOME, home_enu_m=(0.0, 0.0, 0.0), first_max_m=first_max_m, between_max_m=between_max_m
        ).refusal

    return Gcs(MissionProtocol(system_id=1, on_mission=recorder, check=check))


def _as_mavproxy_sends(path: Path) -> list[Any]:
    """A QGC WPL 110 file as MAVProxy's `wp load` uploads it: read by pymavlink's loader (MAVProxy's), each
    item sent as MISSION_ITEM_INT with x, y = int(degrees·1e7) (MAVProxy's wp_to_mission_item_int)."""
    loader = mavwp.MAVWPLoader(target_system=VEHICLE[0], target_component=VEHICLE[1])
    loader.load(str(path))
    out = []
    for i in range(loader.count()):
        w = loader.wp(i)
        located = w.command != mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
        x, y = (int(w.x * 1e7), int(w.y * 1e7)) if located else (int(w.x), int(w.y))
        out.append(mavlink.MAVLink_mission_item_int_message(
            *VEHICLE, w.seq, w.frame, w.command, w.current, w.autocontinue, w.param1, w.param2, w.param3,
            w.param4, x, y, w.z, 0,
        ))  # fmt: skip
    return out


def _at(seq: int, east: float, north: float, up: float, **kw: Any) -> Any:
    p = frames.enu_to_geodetic(HOME, (east, north, 0.0))
    return item_int(seq, p.lat_deg, p.lon_deg, up, **kw)


def test_mavproxys_waypoint_file_is_accepted_and_its_home_line_is_not_flown(recorder: Recorder) -> None:
    """examples/missions/square.waypoints, as `wp save` writes it: item 0 is the home line (current 1,
    frame 0, AMSL 488 m). It is kept (a download gives it back, sequence numbers stay the file's) and
    marked not to fly, with a note."""
    gcs = _checked_vehicle(recorder)
    items = _as_mavproxy_sends(SQUARE)
    assert (items[0].seq, items[0].current, items[0].frame, items[0].z) == (0, 1, 0, 488.0)
    ack, requested = gcs.upload(items)
    assert (ack.type, requested, gcs.warnings) == (mavlink.MAV_MISSION_ACCEPTED, list(range(7)), [])
    (mission,) = recorder.missions
    verdict = mission_check.check(mission, home=HOME, home_enu_m=(0.0, 0.0, 0.0), first_max_m=900.0,
                                  between_max_m=900.0)  # fmt: skip
    assert verdict == mission_check.Feasibility(
        None,
        frozenset({0}),
        ("Mission item 0 is a home placeholder (a QGC WPL file's home line): it is not flown",),
    )
    assert [i.seq for i in gcs.download()] == list(range(7))


def test_a_home_line_at_altitude_0_is_a_placeholder_but_a_real_item_there_is_below_home(
    recorder: Recorder,
) -> None:
    """MAVProxy's usual file shape with home at altitude 0 in the global frame (the issue's mission, which
    PX4 would fly to the ground): skipped as the placeholder it is. The same item without the home line's
    current flag is a waypoint 488 m below home: refused."""
    gcs = _checked_vehicle(recorder)
    home_line = item_int(0, HOME.lat_deg, HOME.lon_deg, 0.0, frame=mavlink.MAV_FRAME_GLOBAL_INT)
    assert home_line.current == 1
    ack, _ = gcs.upload([home_line, _at(1, 0.0, 10.0, 3.0)])
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and gcs.warnings == []
    old = gcs.vehicle.mission
    recorder.missions.clear()
    real = mavlink.MAVLink_mission_item_int_message(
        *VEHICLE, 0, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.5, 0.0, NAN,
        home_line.x, home_line.y, 0.0, 0,
    )  # fmt: skip
    assert_rejected(gcs, [real, _at(1, 0.0, 10.0, 3.0)], mavlink.MAV_MISSION_INVALID_PARAM7,
                    "Mission upload failed: item 0 is below home: 0 m AMSL, home is at 488.0 m AMSL", old,
                    recorder)  # fmt: skip


def test_qgroundcontrols_plan_is_accepted_as_it_is(recorder: Recorder) -> None:
    """QGroundControl uploads a plan to PX4 without a home item: a take-off, waypoints in the relative
    frame (MISSION_ITEM_INT frame 6), a return in MAV_FRAME_MISSION. MAVSDK's first item carries
    current = 1 in frame 6: a real waypoint, never a placeholder."""
    gcs = _checked_vehicle(recorder)
    takeoff = item_int(0, 0.0, 0.0, 3.0, command=mavlink.MAV_CMD_NAV_TAKEOFF, x=0, y=0)
    rtl = mavlink.MAVLink_mission_item_int_message(
        *VEHICLE, 5, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1, 0.0, 0.0, 0.0, 0.0,
        0, 0, 0.0, 0,
    )  # fmt: skip
    corners = [_at(i + 1, e, n, 3.0) for i, (e, n) in enumerate([(0, 10), (10, 10), (10, 0), (0, 0)])]
    ack, _ = gcs.upload([takeoff, *corners, rtl])
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and gcs.warnings == []
    first = _at(0, 0.0, 10.0, 3.0)
    assert first.current == 1 and not mission_check.is_home_placeholder(MissionItem.from_message(first))


@pytest.mark.parametrize(
    ("items", "result", "warning"),
    [
        ([(0, 10, 3.0), (10, 10, -5.0)], mavlink.MAV_MISSION_INVALID_PARAM7,
         "item 1 is below home: -5 m above home, home is at 488.0 m AMSL"),
        ([(0, 1000, 3.0)], mavlink.MAV_MISSION_INVALID_PARAM5_X,
         "item 0 is 1000 m from home, more than MIS_DIST_1WP (900 m)"),
        ([(0, 480, 3.0), (0, -470, 3.0)], mavlink.MAV_MISSION_INVALID_PARAM5_X,
         "item 1 is 950 m from item 0, more than MIS_DIST_WPS (900 m)"),
    ],
)  # fmt: skip
def test_an_infeasible_mission_is_refused_with_the_item_and_why_and_the_old_one_stays(
    recorder: Recorder, items: list[tuple[float, float, float]], result: int, warning: str
) -> None:
    gcs = _checked_vehicle(recorder)
    ack, _ = gcs.upload(four_waypoints())
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    old = gcs.vehicle.mission
    recorder.missions.clear()
    upload = [_at(i, e, n, up) for i, (e, n, up) in enumerate(items)]
    assert_rejected(gcs, upload, result, f"Mission upload failed: {warning}", old, recorder)
    assert gcs.vehicle.counters[f"upload_failed_{RESULT_NAMES[result]}"] == 1


def test_distance_limits_of_zero_are_off(recorder: Recorder) -> None:
    gcs = _checked_vehicle(recorder, first_max_m=0.0, between_max_m=0.0)
    ack, _ = gcs.upload([_at(0, 0.0, 1000.0, 3.0), _at(1, 0.0, -1000.0, 3.0)])
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and gcs.warnings == []
