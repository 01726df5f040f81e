"""A small pymavlink ground station for the tests: a UDP socket the vehicle's ``udpout`` reaches.

It speaks MAVLink 2 with pymavlink's generated classes (sysid 255, compid 190, as QGroundControl),
sends its own HEARTBEAT once a second while it waits, optionally signs, and waits for messages by type
and predicate with a deadline (never a fixed sleep).
"""

from __future__ import annotations

import collections
import socket
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink


class Gcs:
    def __init__(self, *, port: int = 0, signing_key: bytes | None = None, system_id: int = 255) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 7
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            self.mav.signing.allow_unsigned_callback = lambda *_: True
        self.peer: tuple[str, int] | None = None
        self.inbox: collections.deque[Any] = collections.deque(maxlen=5000)  # not yet consumed by a wait
        self._next_heartbeat = 0.0
        self.send_heartbeats = True  # False: the ground station goes silent (a link-loss test)
        self.last_heartbeat_s: float | None = None  # when the last HEARTBEAT went out (monotonic)

    @property
    def url(self) -> str:
        """What to give the controller: ``--gcs udpout:127.0.0.1:PORT``."""
        return f"udpout:127.0.0.1:{self.port}"

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: Any, *, mav: Any = None) -> None:
        assert self.peer is not None, "no vehicle heard yet"
        self.sock.sendto(msg.pack(mav or self.mav), self.peer)

    def heartbeat(self) -> None:
        if self.peer is not None:
            self.send(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                )
            )
            self.last_heartbeat_s = time.monotonic()

    def poll(self) -> list[Any]:
        now = time.monotonic()
        if now >= self._next_heartbeat and self.send_heartbeats:
            self.heartbeat()
            self._next_heartbeat = now + 1.0
        try:
            data, addr = self.sock.recvfrom(65535)
        except TimeoutError:
            return []
        self.peer = addr
        msgs = [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        self.inbox.extend(msgs)
        return msgs

    def wait(
        self, msg_type: str, predicate: Callable[[Any], bool] = lambda m: True, *, timeout_s: float = 30.0
    ) -> Any:
        """The first message of ``msg_type`` matching ``predicate`` received since the last `collect` or
        `fresh` (earlier matches are consumed with it), waiting up to ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            while self.inbox:
                msg = self.inbox.popleft()
                if msg.get_type() == msg_type and predicate(msg):
                    return msg
            if time.monotonic() >= deadline:
                raise AssertionError(f"no {msg_type} matching within {timeout_s} s")
            self.poll()

    def fresh(self, msg_type: str, *, timeout_s: float = 10.0) -> Any:
        """The next ``msg_type`` to arrive from now on."""
        self.inbox.clear()
        return self.wait(msg_type, timeout_s=timeout_s)

    def collect(self, seconds: float) -> list[Any]:
        """Every message received in the next ``seconds`` (they are consumed)."""
        self.inbox.clear()
        out: list[Any] = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            out.extend(self.poll())
        self.inbox.clear()
        return out

    def command(self, command: int, *params: float, target: int = 1, timeout_s: float = 10.0) -> Any:
        """COMMAND_LONG; returns its COMMAND_ACK."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(mavlink.MAVLink_command_long_message(target, 1, command, 0, *p))
        return self.wait("COMMAND_ACK", lambda m: m.command == command, timeout_s=timeout_s)

    def set_mode(self, main: int, sub: int = 0, *, target: int = 1) -> Any:
        flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, flags, main, sub, target=target)
