"""`ZenohSession`: a session that opens in the background while its router is absent, and `open_session`.

The reasons are in `quav_sitl.tools.zenoh_io`'s docstring. `_Entity` is what the session declares
whenever it opens (publishers, subscribers and tokens, `quav_sitl.tools.zenoh_channels`).
"""

from __future__ import annotations

import logging
import threading
from typing import Self

import zenoh

from quav_sitl.tools.zenoh_config import ZenohOptions, build_config, describe_zenoh_error

_log = logging.getLogger("quav_sitl.tools.zenoh_io")  # the name these messages have always had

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
