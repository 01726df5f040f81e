"""Small pure pieces of the ground-station link: URLs, PX4's mode encoding, signing keys, the tlog."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge import commander
from firmware_bridge.gcs import px4
from firmware_bridge.gcs.link import Tlog, read_signing_key
from quav_sitl.contracts.urls import Url, UrlError


@pytest.mark.parametrize(
    ("text", "url"),
    [
        ("udpout:127.0.0.1:14550", Url("udpout", "127.0.0.1", 14550)),
        ("udpin:0.0.0.0:14540", Url("udpin", "0.0.0.0", 14540)),
        ("udp:127.0.0.1:14541", Url("udpin", "127.0.0.1", 14541)),
        ("tcp:localhost:5760", Url("tcp", "localhost", 5760)),
        ("tcpin:127.0.0.1:5760", Url("tcpin", "127.0.0.1", 5760)),
    ],
)
def test_urls_parse_as_pymavlink_spells_them(text: str, url: Url) -> None:
    assert Url.parse(text) == url
    assert Url.parse(str(url)) == url


@pytest.mark.parametrize(
    "text", ["serial:/dev/ttyUSB0:57600", "udpout:14550", "udpout:host:port", "14550", ""]
)
def test_a_bad_url_says_what_is_expected(text: str) -> None:
    with pytest.raises(UrlError) as info:
        Url.parse(text)
    assert str(info.value) == (
        f"ground-station URL '{text}': expected udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT or tcpin:HOST:PORT"
    )


def test_a_port_out_of_range_is_refused() -> None:
    with pytest.raises(UrlError, match=r"port 70000 is not in 1\.\.65535"):
        Url.parse("udpout:127.0.0.1:70000")


def test_px4_custom_modes_encode_as_px4_does() -> None:
    # px4_custom_mode.h: AUTO = 4, AUTO_LOITER = 3, OFFBOARD = 6; main << 16 | sub << 24
    assert px4.custom_mode(commander.MODE_LOITER) == 4 << 16 | 3 << 24 == 0x03040000
    assert px4.custom_mode(commander.MODE_MISSION) == 0x04040000
    assert px4.custom_mode(commander.MODE_OFFBOARD) == 6 << 16
    for mode in commander.MODES:
        assert px4.mode_name(*px4.decode(px4.custom_mode(mode))) == mode
    assert px4.mode_name(px4.MAIN_POSCTL, 0) is None and px4.describe(px4.MAIN_POSCTL, 0) == "POSCTL"
    assert px4.describe(px4.MAIN_AUTO, 7) == "AUTO.7" and px4.describe(42, 0) == "main mode 42"
    armed = px4.base_mode(commander.MODE_LOITER, armed=True)
    assert armed & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and armed & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not px4.base_mode(commander.MODE_LOITER, armed=False) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


@given(st.binary(min_size=32, max_size=32))
def test_signing_keys_read_raw_or_hex(key: bytes) -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        raw, hexed = Path(tmp) / "raw", Path(tmp) / "hex"
        raw.write_bytes(key)
        hexed.write_text(key.hex() + "\n")
        assert read_signing_key(raw) == key == read_signing_key(hexed)


def test_a_signing_key_of_the_wrong_size_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "short.key"
    bad.write_bytes(b"x" * 31)
    with pytest.raises(ValueError, match=r"short.key: expected 32 bytes \(or 64 hex digits\), got 31 bytes"):
        read_signing_key(bad)


def test_tlog_records_are_big_endian_microseconds_then_the_packet(tmp_path: Path) -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packet = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(mav)
    log = Tlog(tmp_path / "a.tlog")
    log.write(packet, 1_700_000_000.25)
    log.close()
    data = (tmp_path / "a.tlog").read_bytes()
    assert struct.unpack(">Q", data[:8])[0] == 1_700_000_000_250_000 and data[8:] == packet
