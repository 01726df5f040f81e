"""The codec's lean MAVLink 2 framing equals pymavlink's own, bit for bit and message for message.

`codec._frame` builds the hot messages' frames and `codec.Parser` decodes well-formed frames without
pymavlink's byte-at-a-time framer (quav_sitl/lockstep/codec.py). Both are held here to pymavlink itself:
the same bytes out, the same messages and rejection counts in, whatever the stream and its chunking.
"""

from __future__ import annotations

import itertools
import math
import struct

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from quav_sitl.lockstep import codec

f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
u8 = st.integers(0, 255)
i32 = st.integers(-(2**31), 2**31 - 1)
u64 = st.integers(0, 2**64 - 1)


def _pymavlink_frame(mav: mavlink.MAVLink, msgtype, *values) -> bytes:
    return msgtype(*values).pack(mav)


sensor_values = st.tuples(u64, *[f32] * 13, st.integers(0, 2**32 - 1), u8)
actuator_values = st.tuples(u64, st.lists(f32, min_size=16, max_size=16), u8, u64)
gps_values = st.tuples(
    u64, u8, i32, i32, i32, st.integers(0, 65535), st.integers(0, 65535), st.integers(0, 65535),
    st.integers(-32768, 32767), st.integers(-32768, 32767), st.integers(-32768, 32767),
    st.integers(0, 65535), u8, u8, st.integers(0, 65535),
)  # fmt: skip
i16 = st.integers(-32768, 32767)
state_values = st.tuples(
    u64, st.lists(f32, min_size=4, max_size=4), f32, f32, f32, i32, i32, i32, i16, i16, i16,
    st.integers(0, 65535), st.integers(0, 65535), i16, i16, i16,
)  # fmt: skip

CASES = {
    mavlink.MAVLink_hil_sensor_message: sensor_values,
    mavlink.MAVLink_hil_actuator_controls_message: actuator_values,
    mavlink.MAVLink_hil_gps_message: gps_values,
    mavlink.MAVLink_hil_state_quaternion_message: state_values,
}


@settings(max_examples=300, deadline=None)
@given(
    data=st.data(),
    msgtype=st.sampled_from(list(CASES)),
    system=u8,
    component=u8,
    seq=u8,
)
def test_frames_are_pymavlinks_bytes(data, msgtype, system, component, seq) -> None:
    values = data.draw(CASES[msgtype])
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.seq = seq
    assert codec._frame(mav, msgtype, *values) == _pymavlink_frame(mav, msgtype, *values)
    assert mav.seq == seq  # like msg.pack(mav): only mav.send advances it


def test_a_signing_endpoint_is_framed_by_pymavlink() -> None:
    mav = codec.endpoint("controller")
    mav.signing.secret_key = bytes(32)
    mav.signing.sign_outgoing = True
    frame = codec.encode_actuators(mav, 1, (0.5,) * 4, armed=True)
    assert frame[2] & mavlink.MAVLINK_IFLAG_SIGNED
    assert len(frame) == frame[1] + 12 + mavlink.MAVLINK_SIGNATURE_BLOCK_LEN


def test_a_string_message_is_refused_by_the_lean_encoder() -> None:
    mav = codec.endpoint("plant")
    try:
        codec._frame(mav, mavlink.MAVLink_named_value_int_message, 0, b"RUN_ID", 1)
    except ValueError as exc:
        assert "string field" in str(exc)
    else:
        raise AssertionError("expected a ValueError")


# ------------------------------------------------------------------------------ parsing


def _frames_of_every_kind() -> list[bytes]:
    """A stream's worth of frames: the link's own, a v1 frame, a signed one, a string, an unknown id."""
    plant, controller = codec.endpoint("plant"), codec.endpoint("controller")
    frames = [
        codec.encode_actuators(controller, 123_456, (0.1, 0.2, 0.3, 0.4), armed=True),
        codec.encode_heartbeat(controller),
        codec.encode_message_interval(controller, 115, 4000),
        codec.encode_run_id(plant, 77, t_us=5_000_000),
        codec.encode_command_ack(plant, 511, 0),
        plant.hil_sensor_encode(9, *[0.5] * 13, codec.FIELDS_ALL, 0).pack(plant),
        plant.hil_gps_encode(9, 3, 1, 2, 3, 4, 5, 6, -7, 8, -9, 10, 11, 0, 0).pack(plant),
        plant.system_time_encode(0, 0).pack(plant),
    ]
    v1 = mavlink.MAVLink(None, srcSystem=3, srcComponent=4)
    frames.append(v1.heartbeat_encode(2, 12, 0, 0, 4).pack(v1, force_mavlink1=True))
    signer = mavlink.MAVLink(None, srcSystem=5, srcComponent=6)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = 1
    frames.append(signer.heartbeat_encode(2, 12, 0, 0, 4).pack(signer))
    unknown = bytearray(codec.encode_heartbeat(controller))
    unknown[7:10] = (0xEE, 0xEE, 0x00)  # an id outside the dialect (its CRC no longer matters)
    frames.append(bytes(unknown))
    return frames


FRAMES = _frames_of_every_kind()


def _corrupt(frame: bytes, position: int, value: int) -> bytes:
    b = bytearray(frame)
    b[position % len(b)] = value
    return bytes(b)


pieces = st.one_of(
    st.sampled_from(FRAMES),
    st.builds(_corrupt, st.sampled_from(FRAMES), st.integers(0, 200), u8),  # bad CRC, length, flags…
    st.binary(min_size=1, max_size=40),  # garbage
    st.sampled_from([b"\xfd", b"\xfe", b"\xfd\x05", b"\x00\xfd\x00\x00"]),  # dangling markers
)


def _summary(msg) -> tuple:
    fields = {}
    for name in msg.get_fieldnames():
        v = getattr(msg, name)
        fields[name] = [_same(x) for x in v] if isinstance(v, list) else _same(v)
    h = msg.get_header()
    header = (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent)
    return (
        msg.get_type(),
        header,
        msg.get_crc(),
        bytes(msg.get_msgbuf()),
        bytes(msg.get_payload() or b""),
        fields,
    )


def _same(v):
    return "nan" if isinstance(v, float) and math.isnan(v) else v


def _reference(chunks: list[bytes]) -> tuple[list[tuple], dict[str, int]]:
    """What the parser did before its lean path: pymavlink's parse_buffer on every chunk."""
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    good, rejected = [], {}
    for chunk in chunks:
        try:
            messages = mav.parse_buffer(chunk) or []
        except Exception:
            rejected["bad_data"] = rejected.get("bad_data", 0) + 1
            continue
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                kind = "unknown" if "unknown MAVLink message ID" in getattr(msg, "reason", "") else "bad_data"
                rejected[kind] = rejected.get(kind, 0) + 1
            else:
                good.append(_summary(msg))
    return good, rejected


@settings(max_examples=400, deadline=None)
@given(stream=st.lists(pieces, min_size=1, max_size=12), cuts=st.lists(st.integers(0, 600), max_size=6))
def test_the_parser_decodes_any_stream_as_pymavlink_does(stream, cuts) -> None:
    data = b"".join(stream)
    bounds = sorted({0, len(data), *(c for c in cuts if c < len(data))})
    chunks = [data[a:b] for a, b in itertools.pairwise(bounds)]
    parser = codec.Parser.create()
    got = [_summary(m) for chunk in chunks for m in parser.feed(chunk)]
    want, rejected = _reference(chunks)
    assert got == want
    assert dict(parser.rejected) == rejected


def test_the_link_messages_take_the_lean_path() -> None:
    """The hot messages never reach pymavlink's framer (that is the point of the lean path)."""
    plant, controller = codec.endpoint("plant"), codec.endpoint("controller")
    stream = plant.hil_sensor_encode(9, *[0.5] * 13, codec.FIELDS_ALL, 0).pack(
        plant
    ) + codec.encode_actuators(controller, 1, (0.5,) * 4, armed=False)
    parser = codec.Parser.create()
    messages = parser.feed(stream[:30]) + parser.feed(stream[30:])  # split inside the first frame
    assert [m.get_type() for m in messages] == ["HIL_SENSOR", "HIL_ACTUATOR_CONTROLS"]
    assert parser.mav.total_bytes_received == 0
    assert messages[1].controls[:4] == [0.5] * 4 and messages[1].mode == codec.MODE_DISARMED
    assert struct.unpack("<f", struct.pack("<f", messages[0].xacc))[0] == messages[0].xacc
