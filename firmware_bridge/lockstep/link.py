"""The firmware's side of the lockstep link over TCP (docs/design.md §5): connect to `quav plant` as PX4
does, then answer every HIL_SENSOR with exactly one HIL_ACTUATOR_CONTROLS.

The per-tick logic is `FlightSoftware.handle`; this module is the socket loop around it: the connection
with back-off, the 1 Hz heartbeat, and the ground-station link served between messages (every
`GCS_PERIOD_S` of wall time, and while the controller waits for the plant). The protocol itself (codec,
pairing, resets, run ids) is `quav_sitl.lockstep`'s.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from typing import Any, Protocol

from quav_sitl.contracts import schema
from quav_sitl.lockstep import codec
from quav_sitl.lockstep.wait import DEFAULT_SPIN_US, SpinReceiver

POLL_S = 0.05
BACKOFF_INITIAL_S = 0.05
BACKOFF_MAX_S = 1.0
GCS_PERIOD_S = 0.005


class TelemetrySink(Protocol):
    def emit(self, samples: list[schema.Telemetry]) -> None: ...


def connect(
    host: str, port: int, stop: threading.Event, log: logging.Logger, pump: Any = None
) -> socket.socket | None:
    """Connect as PX4 does: retry until the plant listens (back-off up to 1 s), or ``stop``.
    While it waits, ``pump`` (the ground-station link) keeps being served."""
    delay = BACKOFF_INITIAL_S
    logged = False
    while not stop.is_set():
        try:
            sock = socket.create_connection((host, port), timeout=1.0)
        except OSError:
            if not logged:
                log.info("waiting for the plant on tcp %s:%d", host, port)
                logged = True
            wait_serving(stop, delay, pump)
            delay = min(BACKOFF_MAX_S, delay * 2)
            continue
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(POLL_S)
        return sock
    return None


def wait_serving(stop: threading.Event, seconds: float, pump: Any) -> None:
    if pump is None:
        stop.wait(seconds)
        return
    end = time.monotonic() + seconds
    while not stop.is_set() and time.monotonic() < end:
        pump.service()
        stop.wait(min(0.02, max(0.0, end - time.monotonic())))


def serve_connection(
    sock: socket.socket,
    firmware: Any,
    parser: codec.Parser,
    sink: TelemetrySink,
    *,
    duration_s: float | None,
    stop: threading.Event,
    log: logging.Logger,
    station: Any = None,
    spin_us: int = DEFAULT_SPIN_US,
) -> None:
    """One connection's lockstep loop: every HIL_SENSOR answered by `FlightSoftware` at once; the
    heartbeat and the ground-station link served between messages; returns when the plant goes away.
    ``spin_us``: how long each wait for the plant polls the socket before it blocks (`lockstep.wait`)."""
    try:
        sock.sendall(firmware.on_connect())
    except OSError:
        return
    next_heartbeat = time.monotonic() + 1.0
    next_gcs = 0.0
    prof = firmware.profile
    receiver = SpinReceiver(sock, spin_us=spin_us)
    while not stop.is_set():
        now = time.monotonic()
        if now >= next_heartbeat:
            sock.sendall(codec.encode_heartbeat(firmware.mav))
            next_heartbeat = now + 1.0
        prof.lap("loop")
        if station is not None and now >= next_gcs:
            station.service(now)
            next_gcs = now + GCS_PERIOD_S
            prof.lap("ground_station")
        try:
            data = receiver.recv()
        except TimeoutError:
            continue
        except OSError:
            data = b""
        prof.lap("wait")
        if not data:
            log.info("the plant went away; reconnecting")
            return
        out = b""
        messages = parser.feed(data)
        prof.lap("parse")
        for msg in messages:
            out += firmware.handle(msg)
            prof.lap("decode")  # what the firmware did outside its laps: the messages' own handling
        if out:
            try:
                sock.sendall(out)
            except OSError:
                log.info("the plant went away; reconnecting")
                return
            prof.lap("send")
        samples = firmware.take_telemetry()
        if samples:
            sink.emit(samples)
            prof.lap("telemetry")
        state = firmware.last_state
        if duration_s is not None and state is not None and state.t_s + firmware.dt_s >= duration_s:
            log.info("duration reached (%.3f s of sim time)", state.t_s + firmware.dt_s)
            stop.set()
