"""Zenoh sessions, publishers, subscribers and key names for the QUAV stack (docs/design.md §6).

Every process talks to a zenoh router as a client. zenoh 1.x cannot open a client session before it
reaches a router: `zenoh.open` either fails at once (`connect/timeout_ms: 0`) or blocks in its own retry
loop (`-1`); `connect/exit_on_failure` is ignored in client mode. Peer mode is no substitute either:
since zenoh 1.9 a router does not relay between two peers. So `open_session` returns a `ZenohSession`
at once and, while the router is absent, retries `zenoh.open` in a background thread. The publishers,
subscribers and liveliness tokens made by the helpers below are declared whenever the session opens.
Once open, zenoh itself reconnects after a router restart and declares everything again.

Publishers use `CongestionControl.DROP`: a message that cannot be queued is dropped, never waited for
(zenoh waits at most `transport/link/tx/queue/congestion_control/drop/wait_before_drop`, 1 ms by
default). While the session is not open, `put` drops at once.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import re
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Self

import zenoh

__all__ = [
    "MODES",
    "ChannelSubscriber",
    "LivelinessTokenHandle",
    "Publisher",
    "ZenohOptions",
    "ZenohSession",
    "alerts_key",
    "alive_key",
    "alive_keys",
    "alive_session",
    "build_config",
    "declare_liveliness_token",
    "declare_publisher",
    "declare_subscriber_channel",
    "declare_subscriber_channels",
    "describe_zenoh_error",
    "forecast_key",
    "open_session",
    "telemetry_key",
    "truth_key",
    "vehicle_from_key",
]

_log = logging.getLogger(__name__)

MODES: tuple[str, ...] = ("client", "peer", "router")
_ENDPOINT_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*/\S+$")
_VEHICLE_KEY_RE = re.compile(r"^quav/([1-9][0-9]*)/[^/]+(?:/[^/]+)*$")
_CHUNK_FORBIDDEN = frozenset("/*$?#")

# Background reconnection of a client session that has never reached its router.
_RETRY_INITIAL_S = 0.1
_RETRY_MAX_S = 1.0
# How long open_session waits for the first client attempt (a refused loopback port answers in ~1 ms).
_FIRST_ATTEMPT_WAIT_S = 0.25
# close(): how long to wait for an opener attempt in flight, then for zenoh's own close.
_OPENER_JOIN_S = 0.5
_CLOSE_WAIT_S = 1.0
_abandoned_closes = 0  # sessions whose close was left running in its thread (see `close_abandoned`)


def close_abandoned() -> bool:
    """Whether a session's close was left running: the interpreter's own shutdown could then block on
    zenoh for many seconds, so a process about to exit should leave with `os._exit`
    (`quav_sitl.tools.cli`)."""
    return _abandoned_closes > 0


# zenoh's own retry for links it has opened once (and, in peer mode, for the first connection).
_ZENOH_RETRY_JSON5 = "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}"


@dataclass(frozen=True)
class ZenohOptions:
    """How a process joins the zenoh network; validated on construction.

    Without `config_file`, `connect` and `listen` are applied exactly (an empty `listen` means no
    listener). With `config_file`, the file is loaded first and empty tuples leave its values alone.
    """

    mode: str = "client"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    listen: tuple[str, ...] = ()
    config_file: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"zenoh mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        for field in ("connect", "listen"):
            value = getattr(self, field)
            if isinstance(value, str):
                raise ValueError(f"zenoh {field} must be a sequence of endpoints, got the string {value!r}")
            endpoints = tuple(value)
            for endpoint in endpoints:
                if not isinstance(endpoint, str) or not _ENDPOINT_RE.match(endpoint):
                    raise ValueError(f"zenoh endpoint {endpoint!r} must look like tcp/127.0.0.1:7447")
            object.__setattr__(self, field, endpoints)
        if self.mode == "client" and not self.connect and self.config_file is None:
            raise ValueError("zenoh client mode needs at least one connect endpoint")


def build_config(options: ZenohOptions) -> zenoh.Config:
    """The zenoh configuration for `options`: multicast scouting off, background-friendly retries.

    Client mode: `connect/timeout_ms: 0` so each `zenoh.open` attempt returns at once (`ZenohSession`
    retries), and gossip off. Peer and router modes: `connect/timeout_ms: -1` with
    `connect/exit_on_failure: false`, so zenoh connects in the background, and `scouting/delay: 0` so
    a peer does not wait 500 ms for scouting. These keys, and `connect/retry`, override a config file's.
    Raises ValueError if the config file cannot be loaded.
    """
    if options.config_file is not None:
        try:
            config = zenoh.Config.from_file(options.config_file)
        except (zenoh.ZError, OSError) as exc:
            raise ValueError(
                f"cannot load zenoh config file {options.config_file!r}: {describe_zenoh_error(exc)}"
            ) from None
    else:
        config = zenoh.Config()
    config.insert_json5("mode", json.dumps(options.mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    if options.connect or options.config_file is None:
        config.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
    if options.listen or options.config_file is None:
        config.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
    config.insert_json5("connect/retry", _ZENOH_RETRY_JSON5)
    if options.mode == "client":
        config.insert_json5("connect/timeout_ms", "0")
        config.insert_json5("scouting/gossip/enabled", "false")
    else:
        config.insert_json5("connect/timeout_ms", "-1")
        config.insert_json5("connect/exit_on_failure", "false")
        config.insert_json5("scouting/delay", "0")
    return config


def open_session(options: ZenohOptions) -> ZenohSession:
    """Open a session for `options`; use it as `with open_session(options) as session:`.

    Client mode returns within `_FIRST_ATTEMPT_WAIT_S` whether or not the router answers, and keeps
    trying in the background. Peer mode returns at once. Router mode raises `zenoh.ZError` if it cannot
    listen. Raises ValueError if the config file cannot be loaded.
    """
    _init_zenoh_logging()
    build_config(options)  # surface config errors here, not in the background thread
    session = ZenohSession(options)
    session._start()
    return session


def _init_zenoh_logging() -> None:
    """Route zenoh's own logs to stdout only if the user set RUST_LOG (e.g. `RUST_LOG=zenoh=info`).

    zenoh installs its log subscriber once per process and ignores later calls, so no guard is needed.
    """
    zenoh.try_init_log_from_env()


class ZenohSession:
    """A zenoh session that may still be waiting for its router; made by `open_session` only."""

    def __init__(self, options: ZenohOptions) -> None:
        self.options = options
        self._lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._entities: list[_Entity] = []
        self._closing = threading.Event()
        self._opened = threading.Event()
        self._first_attempt_done = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    @property
    def zenoh(self) -> zenoh.Session | None:
        """The underlying zenoh session, or None while it has not opened yet."""
        return self._session

    @property
    def is_open(self) -> bool:
        """True once zenoh has opened the session (client mode: reached a router once)."""
        return self._session is not None

    @property
    def is_closed(self) -> bool:
        """True once `close` has been called."""
        return self._closing.is_set()

    def is_connected(self) -> bool:
        """True if the session currently has a link to at least one router or peer."""
        session = self._session
        if session is None or self._closing.is_set():
            return False
        info = session.info
        return bool(info.routers_zid() or info.peers_zid())

    def wait_open(self, *, timeout_s: float) -> bool:
        """Wait up to `timeout_s` for the session to open; True if it is open."""
        return self._opened.wait(timeout_s) and not self._closing.is_set()

    def close(self) -> None:
        """Undeclare everything and close; idempotent and bounded (about 1.5 s at worst).

        zenoh's own close can block for over 10 s when the router is stalled (link up, not reading)
        and data is queued, so it runs in a daemon thread; if that thread is still busy after
        `_CLOSE_WAIT_S`, close logs a warning and returns, and the process can still exit.
        """
        if self._closing.is_set():
            return
        self._closing.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(_OPENER_JOIN_S)
        with self._lock:
            session, self._session = self._session, None
            entities, self._entities = self._entities, []
        for entity in entities:
            entity._detach()
        if session is not None:
            closer = threading.Thread(target=_close_quietly, args=(session,), name="zenoh-close", daemon=True)
            closer.start()
            closer.join(_CLOSE_WAIT_S)
            if closer.is_alive():
                global _abandoned_closes
                _abandoned_closes += 1
                _log.warning("zenoh session still closing after %.1f s; not waiting for it", _CLOSE_WAIT_S)

    def _start(self) -> None:
        if self.options.mode != "client":
            self._adopt(zenoh.open(build_config(self.options)))
            return
        self._thread = threading.Thread(target=self._open_in_background, name="zenoh-open", daemon=True)
        self._thread.start()
        self._first_attempt_done.wait(_FIRST_ATTEMPT_WAIT_S)

    def _open_in_background(self) -> None:
        delay_s = _RETRY_INITIAL_S
        endpoints = ", ".join(self.options.connect) or "the configured endpoints"
        waiting_logged = False
        while not self._closing.is_set():
            try:
                session = zenoh.open(build_config(self.options))
            except zenoh.ZError as exc:
                if not waiting_logged:
                    _log.info("zenoh: no router at %s yet, retrying in the background", endpoints)
                    waiting_logged = True
                _log.debug("zenoh open failed: %s", describe_zenoh_error(exc))
                self._first_attempt_done.set()
                if self._closing.wait(delay_s):
                    return
                delay_s = min(2.0 * delay_s, _RETRY_MAX_S)
                continue
            self._adopt(session)
            self._first_attempt_done.set()
            if waiting_logged:
                _log.info("zenoh: connected to %s", endpoints)
            return

    def _adopt(self, session: zenoh.Session) -> None:
        with self._lock:
            if self._closing.is_set():
                session.close()
                return
            self._session = session
            for entity in self._entities:
                entity._attach(session)
        self._opened.set()

    def _register(self, entity: _Entity) -> None:
        with self._lock:
            if self._closing.is_set():
                raise RuntimeError("zenoh session is closed")
            self._entities.append(entity)
            if self._session is not None:
                entity._attach(self._session)

    def _unregister(self, entity: _Entity) -> None:
        with self._lock:
            if entity in self._entities:
                self._entities.remove(entity)


def _close_quietly(session: zenoh.Session) -> None:
    try:
        session.close()
    except zenoh.ZError as exc:
        _log.warning("zenoh session close failed: %s", describe_zenoh_error(exc))


class _Entity:
    """Something declared on a zenoh session as soon as the session opens."""

    def __init__(self, session: ZenohSession, key_expr: str) -> None:
        self.key_expr = key_expr
        self._session = session
        self._undeclared = False

    def _attach(self, session: zenoh.Session) -> None:
        raise NotImplementedError

    def _drop_declaration(self) -> None:
        raise NotImplementedError

    def _detach(self) -> None:
        self._undeclared = True
        self._drop_declaration()

    def undeclare(self) -> None:
        """Undeclare now; also done when the session closes."""
        if self._undeclared:
            return
        self._session._unregister(self)
        self._detach()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.undeclare()


class Publisher(_Entity):
    """A DROP publisher: `put` never blocks and returns False when the message was not sent."""

    def __init__(self, session: ZenohSession, key_expr: str, *, express: bool) -> None:
        super().__init__(session, key_expr)
        self.express = express
        self._publisher: zenoh.Publisher | None = None

    def _attach(self, session: zenoh.Session) -> None:
        self._publisher = session.declare_publisher(
            self.key_expr, congestion_control=zenoh.CongestionControl.DROP, express=self.express
        )

    def _drop_declaration(self) -> None:
        publisher, self._publisher = self._publisher, None
        if publisher is not None:
            publisher.undeclare()

    def put(self, payload: bytes | str) -> bool:
        """Publish `payload`; False (dropped) while the session is not open yet."""
        if self._undeclared:
            raise RuntimeError(f"publisher on {self.key_expr!r} is undeclared")
        publisher = self._publisher
        if publisher is None:
            return False
        publisher.put(payload)
        return True


class ChannelSubscriber(_Entity):
    """A subscriber whose samples wait in a bounded queue; read with `try_recv`, `recv` or `drain`.

    zenoh's callback only puts the sample in the queue (no work in zenoh's thread). When the queue is
    full the newest sample is dropped and counted in `dropped` — zenoh's receiving thread never waits
    for a slow reader (a full `zenoh.handlers.FifoChannel` would stall the whole session). `recv`
    blocks on the queue, so a waiting reader wakes the moment a sample arrives and costs nothing idle.
    """

    def __init__(
        self, session: ZenohSession, key_expr: str, *, capacity: int, joined: ChannelSubscriber | None = None
    ) -> None:
        super().__init__(session, key_expr)
        self.capacity = capacity
        self.dropped = 0
        self._queue: queue.Queue[zenoh.Sample] = joined._queue if joined else queue.Queue(maxsize=capacity)
        self._subscriber: zenoh.Subscriber | None = None
        self._members: list[ChannelSubscriber] = []  # subscribers joined to this one's queue
        self._owner = joined or self  # whose queue (and drop count) this is
        if joined is not None:
            joined._members.append(self)

    def undeclare(self) -> None:
        """Undeclare this subscriber and those joined to its queue."""
        for member in self._members:
            member.undeclare()
        super().undeclare()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            self._queue.put_nowait(sample)
        except queue.Full:
            self._owner.dropped += 1

    def _attach(self, session: zenoh.Session) -> None:
        self._subscriber = session.declare_subscriber(self.key_expr, self._on_sample)

    def _drop_declaration(self) -> None:
        subscriber, self._subscriber = self._subscriber, None
        if subscriber is not None:
            subscriber.undeclare()

    def try_recv(self) -> zenoh.Sample | None:
        """The next sample, or None if none is waiting (or the session is not open yet)."""
        try:
            return self._queue.get_nowait()
        except queue.Empty:
            return None

    def recv(self, *, timeout_s: float) -> zenoh.Sample | None:
        """The next sample, waiting up to `timeout_s`; None on timeout."""
        if self._undeclared:
            return self.try_recv()
        try:
            return self._queue.get(timeout=max(timeout_s, 0.0))
        except queue.Empty:
            return None

    def drain(self, *, max_items: int | None = None) -> list[zenoh.Sample]:
        """Every sample waiting now (at most `max_items`), oldest first, without blocking."""
        samples: list[zenoh.Sample] = []
        while max_items is None or len(samples) < max_items:
            sample = self.try_recv()
            if sample is None:
                break
            samples.append(sample)
        return samples


class LivelinessTokenHandle(_Entity):
    """A liveliness token, alive while the session is connected and the token is not undeclared."""

    def __init__(self, session: ZenohSession, key_expr: str) -> None:
        super().__init__(session, key_expr)
        self._token: zenoh.LivelinessToken | None = None

    def _attach(self, session: zenoh.Session) -> None:
        self._token = session.liveliness().declare_token(self.key_expr)

    def _drop_declaration(self) -> None:
        token, self._token = self._token, None
        if token is not None:
            token.undeclare()


def declare_publisher(session: ZenohSession, key: str, *, express: bool = False) -> Publisher:
    """A publisher on `key` with `CongestionControl.DROP`: drops rather than blocks under congestion.

    `express=True` sends each message at once instead of batching (lower latency, more packets).
    """
    publisher = Publisher(session, _checked_key(key), express=express)
    session._register(publisher)
    return publisher


def declare_subscriber_channel(
    session: ZenohSession, key_expr: str, *, capacity: int = 4096, joined: ChannelSubscriber | None = None
) -> ChannelSubscriber:
    """A subscriber on `key_expr` whose samples wait in a queue of `capacity` (newest dropped when full).

    With ``joined``, its samples go into that subscriber's queue instead, so one reader can wait on
    several key expressions at once (``joined.recv`` returns samples of both).
    """
    if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
        raise ValueError(f"subscriber capacity must be a positive integer, got {capacity!r}")
    subscriber = ChannelSubscriber(session, _checked_key(key_expr), capacity=capacity, joined=joined)
    session._register(subscriber)
    return subscriber


def declare_subscriber_channels(
    session: ZenohSession, key_exprs: Sequence[str], *, capacity: int = 4096
) -> ChannelSubscriber:
    """One queue fed by subscribers on every key expression; read (and undeclare) them all through the
    returned subscriber.

    Each key expression's samples arrive in order, but not in order with the others': zenoh-python runs
    every subscriber's callback in a thread of its own, so a burst on one key can overtake an earlier
    burst on another (seen in a test: more than 50 telemetry samples ahead of truth published between
    them, when both were published as fast as possible)."""
    first = declare_subscriber_channel(session, key_exprs[0], capacity=capacity)
    for key_expr in key_exprs[1:]:
        declare_subscriber_channel(session, key_expr, capacity=capacity, joined=first)
    return first


def declare_liveliness_token(session: ZenohSession, key: str) -> LivelinessTokenHandle:
    """A liveliness token on `key` (e.g. `alive_key(1, "plant")`), declared once the session opens."""
    token = LivelinessTokenHandle(session, _checked_key(key))
    session._register(token)
    return token


@contextlib.contextmanager
def alive_session(options: ZenohOptions, key: str) -> Iterator[ZenohSession]:
    """A session that holds a liveliness token on `key` while inside (a process's `alive_key`): the
    token goes first on the way out, then the session closes."""
    with open_session(options) as session:
        token = declare_liveliness_token(session, key)
        try:
            yield session
        finally:
            token.undeclare()


def alive_keys(
    session: ZenohSession, key_expr: str = "quav/*/alive/*", *, timeout_s: float = 1.0
) -> list[str]:
    """Keys of the liveliness tokens alive now that match `key_expr`, sorted; [] if not open."""
    zsession = session.zenoh
    if zsession is None:
        return []
    keys = {
        str(reply.ok.key_expr)
        for reply in zsession.liveliness().get(_checked_key(key_expr), timeout=timeout_s)
        if reply.ok is not None
    }
    return sorted(keys)


def telemetry_key(v: int) -> str:
    """`quav/{v}/telemetry`: the controller's telemetry for vehicle `v`."""
    return f"quav/{_checked_vehicle(v)}/telemetry"


def truth_key(v: int) -> str:
    """`quav/{v}/truth`: the plant's true state for vehicle `v`."""
    return f"quav/{_checked_vehicle(v)}/truth"


def forecast_key(v: int) -> str:
    """`quav/{v}/forecast`: the predictor's tracking-error forecast for vehicle `v`."""
    return f"quav/{_checked_vehicle(v)}/forecast"


def alerts_key(v: int) -> str:
    """`quav/{v}/alerts`: the predictor's alerts for vehicle `v`."""
    return f"quav/{_checked_vehicle(v)}/alerts"


def alive_key(v: int, component: str) -> str:
    """`quav/{v}/alive/{component}`: the liveliness token of one process."""
    if not isinstance(component, str) or not component or _CHUNK_FORBIDDEN.intersection(component):
        raise ValueError(f"component must be a non-empty name without / * $ ? #, got {component!r}")
    return f"quav/{_checked_vehicle(v)}/alive/{component}"


def vehicle_from_key(key: str) -> int | None:
    """The vehicle number in `quav/{v}/...`, or None if `key` does not have that form."""
    if not isinstance(key, str):
        return None
    match = _VEHICLE_KEY_RE.match(key)
    return int(match.group(1)) if match else None


def _checked_vehicle(v: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ValueError(f"vehicle must be a positive integer, got {v!r}")
    return v


def _checked_key(key: str) -> str:
    if not isinstance(key, str) or not key or key.startswith("/") or key.endswith("/") or "//" in key:
        raise ValueError(f"zenoh key expression must be non-empty without empty chunks, got {key!r}")
    return key


_SOURCE_LOCATION_RE = re.compile(r"\s+at \S+\.rs:\d+\.?")


def describe_zenoh_error(exc: BaseException) -> str:
    """A zenoh error message without its Rust source locations."""
    return _SOURCE_LOCATION_RE.sub("", str(exc)).strip()
