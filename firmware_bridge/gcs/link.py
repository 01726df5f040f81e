"""Ground-station endpoints: pymavlink-style URLs, MAVLink 2 framing and signing, the tlog.

URLs (as pymavlink's ``mavutil.mavlink_connection`` spells them):

- ``udpout:HOST:PORT`` — send to HOST:PORT from an ephemeral port, and take the replies that come back
  to it (PX4's default ground-station link, ``udpout:127.0.0.1:14550``);
- ``udpin:HOST:PORT`` (or ``udp:HOST:PORT``) — listen on HOST:PORT; send to every peer heard from in the
  last `PEER_TIMEOUT_S` seconds;
- ``tcp:HOST:PORT`` — connect to a TCP server (retrying), ``tcpin:HOST:PORT`` — accept TCP clients.

Each endpoint has its own MAVLink 2 encoder and parser (its own sequence numbers and signing link id).
With a signing key (32 bytes), every outgoing message is signed; an incoming message that is unsigned or
wrongly signed is refused unless it is one of the read-only kinds in `UNSIGNED_ALLOWED` (a ground
station's HEARTBEAT, parameter and mission reads), so that nothing unsigned changes the vehicle.
The tlog (``--tlog FILE``) holds every packet sent and received, each behind its big-endian 8-byte
microsecond Unix timestamp, as pymavlink's log reader and MAVProxy write and read them.
"""

from __future__ import annotations

import logging
import socket
import struct
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from pymavlink.dialects.v20 import common as mavlink

from quav_sitl.contracts.urls import Url

log = logging.getLogger("quav.controller.gcs")

PEER_TIMEOUT_S = 30.0
MAX_DATAGRAM = 65535
# datagrams (or TCP reads) taken per endpoint per `receive` (called every 5 ms): 4,000/s at most; the
# rest of a flood waits in (and overflows) the kernel's buffer instead of costing the lockstep loop
MAX_READS_PER_CALL = 20
SIGNING_EPOCH_UNIX_S = 1420070400  # MAVLink signing timestamps: 10 µs units since 2015-01-01
SIGNING_KEY_BYTES = 32

# What an unsigned message may still be when signing is on: nothing that changes the vehicle.
UNSIGNED_ALLOWED = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT,
        mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
        mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST,
        mavlink.MAVLINK_MSG_ID_MISSION_ACK,
        mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
        mavlink.MAVLINK_MSG_ID_TIMESYNC,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
    }
)


def read_signing_key(path: str | Path) -> bytes:
    """The 32-byte key in ``path`` (raw bytes, or 64 hex digits); a clear error otherwise."""
    data = Path(path).read_bytes()
    text = data.strip()
    if len(text) == 2 * SIGNING_KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) != SIGNING_KEY_BYTES:
        raise ValueError(
            f"signing key {path}: expected {SIGNING_KEY_BYTES} bytes "
            f"(or {2 * SIGNING_KEY_BYTES} hex digits), got {len(data)} bytes"
        )
    return data


def signing_timestamp(now_unix_s: float | None = None) -> int:
    t = time.time() if now_unix_s is None else now_unix_s
    return int((t - SIGNING_EPOCH_UNIX_S) * 100_000)


class Endpoint:
    """One URL's socket(s), non-blocking: `send` to the peer(s), `receive` what arrived."""

    def __init__(self, url: Url) -> None:
        self.url = url
        self.sock: socket.socket | None = None
        self.server: socket.socket | None = None
        self.clients: list[socket.socket] = []
        self.peers: dict[tuple[str, int], float] = {}
        self._next_connect = 0.0
        if url.kind in ("udpout", "udpin"):
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setblocking(False)
            if url.kind == "udpin":
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.sock.bind((url.host, url.port))
            else:
                self.target = (socket.gethostbyname(url.host), url.port)
        elif url.kind == "tcpin":
            self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.server.bind((url.host, url.port))
            self.server.listen(4)
            self.server.setblocking(False)

    def send(self, data: bytes, now: float) -> None:
        kind = self.url.kind
        try:
            if kind == "udpout":
                assert self.sock is not None
                self.sock.sendto(data, self.target)
            elif kind == "udpin":
                assert self.sock is not None
                for peer, seen in list(self.peers.items()):
                    if now - seen > PEER_TIMEOUT_S:
                        del self.peers[peer]
                    else:
                        self.sock.sendto(data, peer)
            else:
                for client in list(self.clients):
                    try:
                        client.sendall(data)
                    except OSError:
                        self._drop(client)
        except OSError:
            pass  # a UDP peer that is not listening (ICMP refused): datagrams are best effort

    def receive(self, now: float) -> list[bytes]:
        out: list[bytes] = []
        kind = self.url.kind
        if kind in ("udpout", "udpin"):
            assert self.sock is not None
            for _ in range(MAX_READS_PER_CALL):
                try:
                    data, addr = self.sock.recvfrom(MAX_DATAGRAM)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ECONNREFUSED reported for an earlier sendto
                    continue
                if kind == "udpin":
                    self.peers[addr] = now
                out.append(data)
            return out
        self._accept_or_connect(now)
        for client in list(self.clients):
            try:
                data = client.recv(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            if data:
                out.append(data)
            else:
                self._drop(client)
        return out

    def _accept_or_connect(self, now: float) -> None:
        if self.server is not None:
            while True:
                try:
                    client, _ = self.server.accept()
                except (BlockingIOError, InterruptedError):
                    return
                client.setblocking(False)
                client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.clients.append(client)
        elif not self.clients and now >= self._next_connect:
            self._next_connect = now + 1.0
            try:
                client = socket.create_connection((self.url.host, self.url.port), timeout=0.2)
            except OSError:
                return
            client.setblocking(False)
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.clients.append(client)

    def _drop(self, client: socket.socket) -> None:
        client.close()
        if client in self.clients:
            self.clients.remove(client)

    def close(self) -> None:
        for s in [self.sock, self.server, *self.clients]:
            if s is not None:
                s.close()
        self.clients.clear()


class Tlog:
    """A telemetry log: each packet behind its 8-byte big-endian µs Unix timestamp."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.file: BinaryIO = open(self.path, "ab")  # closed by close()

    def write(self, packet: bytes, unix_s: float) -> None:
        self.file.write(struct.pack(">Q", int(unix_s * 1e6)) + packet)

    def flush(self) -> None:
        self.file.flush()

    def close(self) -> None:
        self.file.close()


@dataclass
class Received:
    """A message from a ground station, and the endpoint it came on (replies go back there)."""

    msg: Any
    link: int


class GcsLinks:
    """All endpoints of one vehicle: encode, sign, send, receive, parse, count, log."""

    def __init__(
        self,
        urls: Iterable[str],
        *,
        system_id: int,
        component_id: int = 1,
        signing_key: bytes | None = None,
        tlog: str | Path | None = None,
    ) -> None:
        self.urls = [Url.parse(u) for u in urls]
        self.system_id = system_id
        self.counters: Counter[str] = Counter()
        self.endpoints: list[Endpoint] = []
        self.mavs: list[mavlink.MAVLink] = []
        self.signing = signing_key is not None
        self.tlog = Tlog(tlog) if tlog is not None else None
        self._logged: set[str] = set()
        try:
            for k, url in enumerate(self.urls):
                self.endpoints.append(Endpoint(url))
                mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
                mav.robust_parsing = True
                if signing_key is not None:
                    mav.signing.secret_key = signing_key
                    mav.signing.link_id = k
                    mav.signing.timestamp = signing_timestamp()
                    mav.signing.sign_outgoing = True
                    mav.signing.allow_unsigned_callback = _allow_unsigned
                self.mavs.append(mav)
        except OSError:
            self.close()
            raise

    def send(self, msg: Any, now: float, *, link: int | None = None) -> None:
        """Send one message on every endpoint (or only on ``link``)."""
        unix = time.time()
        targets = range(len(self.endpoints)) if link is None else (link,)
        for k in targets:
            packet = msg.pack(self.mavs[k])
            self.endpoints[k].send(packet, now)
            if self.tlog is not None:
                self.tlog.write(packet, unix)
        self.counters["sent"] += len(targets)

    def receive(self, now: float) -> list[Received]:
        out: list[Received] = []
        for k, endpoint in enumerate(self.endpoints):
            for data in endpoint.receive(now):
                mav = self.mavs[k]
                signing = mav.signing
                before, good_before = signing.badsig_count, signing.goodsig_count
                streams = dict(signing.stream_timestamps) if self.signing else None
                try:
                    msgs = mav.parse_buffer(data) or []
                except Exception as exc:  # pymavlink raises odd types on hostile input
                    self._reject("unparsable", f"{type(exc).__name__}: {exc}")
                    continue
                if (
                    streams is not None
                    and signing.badsig_count > before
                    and signing.goodsig_count == good_before
                ):
                    # pymavlink records a stream's timestamp before it checks the signature: a forged
                    # message would otherwise lock the real ground station out (its next timestamps
                    # look like replays). Only a good signature may advance a stream.
                    signing.stream_timestamps = streams
                for msg in msgs:
                    if msg.get_type() == "BAD_DATA":
                        reason = getattr(msg, "reason", "")
                        if reason == "Invalid signature":
                            kind = "bad_signature" if mav.signing.badsig_count > before else "unsigned"
                            self._reject(kind, "refused: a message with an invalid or missing signature")
                        else:
                            self._reject("bad_frame", reason)
                        continue
                    if self.tlog is not None:
                        self.tlog.write(bytes(msg.get_msgbuf()), time.time())
                    self.counters["received"] += 1
                    out.append(Received(msg, k))
        return out

    def _reject(self, kind: str, detail: str) -> None:
        self.counters[f"rejected_{kind}"] += 1
        if kind not in self._logged:  # once per kind: no log floods
            self._logged.add(kind)
            log.warning("ground station: rejected %s (%s); further ones are only counted", kind, detail)

    def flush(self) -> None:
        if self.tlog is not None:
            self.tlog.flush()

    def close(self) -> None:
        for endpoint in self.endpoints:
            endpoint.close()
        if self.tlog is not None:
            self.tlog.close()
            self.tlog = None


def _allow_unsigned(mav: Any, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED
