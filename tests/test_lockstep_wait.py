"""The lockstep wait (`quav_sitl.lockstep.wait`) and the tick profile (`quav_sitl.lockstep.tick_profile`),
on real loopback TCP sockets."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from quav_sitl.lockstep import tick_profile
from quav_sitl.lockstep.wait import SpinReceiver


@pytest.fixture
def pair():
    server = socket.create_server(("127.0.0.1", 0))
    client = socket.create_connection(server.getsockname())
    peer, _ = server.accept()
    server.close()
    client.settimeout(0.5)
    yield client, peer
    client.close()
    peer.close()


def test_bytes_already_there_are_taken_by_the_spin(pair):
    sock, peer = pair
    peer.sendall(b"tick")
    time.sleep(0.01)  # the bytes are in the receive queue before the wait starts
    rx = SpinReceiver(sock, spin_us=2000, cpus=2)
    assert rx.recv() == b"tick"
    assert (rx.spun, rx.blocked) == (1, 0)
    assert sock.gettimeout() == 0.5  # the socket's own timeout is back after the spin


def test_a_late_answer_is_waited_for_after_the_spin(pair):
    sock, peer = pair
    rx = SpinReceiver(sock, spin_us=100, cpus=2)
    timer = threading.Timer(0.05, peer.sendall, args=(b"late",))
    timer.start()
    try:
        assert rx.recv() == b"late"
    finally:
        timer.join()
    assert (rx.spun, rx.blocked) == (0, 1)


def test_after_a_long_wait_the_next_one_blocks_at_once_and_a_short_one_spins_again(pair):
    sock, peer = pair
    rx = SpinReceiver(sock, spin_us=1000, cpus=2)
    timer = threading.Timer(0.05, peer.sendall, args=(b"a",))
    timer.start()
    assert rx.recv() == b"a"  # spun 1 ms for nothing, then blocked for ~50 ms
    timer.join()
    peer.sendall(b"b")
    time.sleep(0.01)
    assert rx.recv() == b"b"  # the last wait was long: no spin, straight to the blocking recv
    assert (rx.spun, rx.blocked) == (0, 2)
    peer.sendall(b"c")
    time.sleep(0.01)
    assert rx.recv() == b"c"  # the last wait was short: the spin is back
    assert (rx.spun, rx.blocked) == (1, 2)


def test_the_socket_timeout_and_the_peer_closing_are_as_with_recv(pair):
    sock, peer = pair
    sock.settimeout(0.05)
    rx = SpinReceiver(sock, spin_us=200, cpus=2)
    with pytest.raises(TimeoutError):
        rx.recv()
    peer.close()
    assert rx.recv() == b""


def test_no_spin_when_asked_for_none_or_on_one_cpu(pair):
    sock, peer = pair
    for rx in (SpinReceiver(sock, spin_us=0, cpus=2), SpinReceiver(sock, spin_us=500, cpus=1)):
        peer.sendall(b"x")
        time.sleep(0.01)
        assert rx.recv() == b"x"
        assert (rx.spun, rx.blocked) == (0, 1)
    with pytest.raises(ValueError, match=r"^spin_us must be >= 0, got -1$"):
        SpinReceiver(sock, spin_us=-1)


def test_tick_profile_adds_each_lap_to_its_stage_and_divides_by_the_ticks():
    now = iter([0, 1_000, 5_000, 6_000, 10_000, 14_000]).__next__
    prof = tick_profile.TickProfile(clock=now)
    prof.lap("wait")  # 1 µs
    prof.lap("physics")  # 4 µs
    prof.tick()
    prof.lap("wait")  # 1 µs
    prof.lap("physics")  # 4 µs
    prof.tick()
    assert prof.per_tick_us() == {"wait": 1.0, "physics": 4.0}
    line = "2026-12-18 12:00:00 quav.plant INFO tick profile: " + prof.summary()
    assert tick_profile.parse_summary(line) == {"ticks": 2, "us_per_tick": {"wait": 1.0, "physics": 4.0}}
    assert tick_profile.parse_summary("plant stopped") is None
    prof.restart()
    assert (prof.ticks, prof.per_tick_us()) == (0, {})


def test_tick_profile_is_off_unless_the_environment_asks():
    assert tick_profile.from_environment({}) is tick_profile.OFF
    assert tick_profile.from_environment({"QUAV_TICK_PROFILE": "0"}) is tick_profile.OFF
    assert isinstance(tick_profile.from_environment({"QUAV_TICK_PROFILE": "1"}), tick_profile.TickProfile)
    tick_profile.OFF.lap("x")
    tick_profile.OFF.tick()
    assert tick_profile.OFF.ticks == 0 and not tick_profile.OFF.enabled
