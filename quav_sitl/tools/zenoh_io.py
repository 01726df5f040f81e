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
from collections.abc import Iterator, Sequence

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

# The parts live in zenoh_keys, zenoh_config, zenoh_session and zenoh_channels (each importing only the
# ones before it); every name this module had stays importable from here. The helpers below read
# `open_session`, `declare_liveliness_token` and `declare_subscriber_channel` from this module, so
# patching them here patches them for `alive_session` and `declare_subscriber_channels` too; the
# session's timing constants (`_RETRY_MAX_S`, ...) are read from zenoh_session.
from quav_sitl.tools.zenoh_channels import ChannelSubscriber, LivelinessTokenHandle, Publisher
from quav_sitl.tools.zenoh_config import (  # noqa: F401
    _ENDPOINT_RE,
    _SOURCE_LOCATION_RE,
    _ZENOH_RETRY_JSON5,
    MODES,
    ZenohOptions,
    build_config,
    describe_zenoh_error,
)
from quav_sitl.tools.zenoh_keys import (  # noqa: F401
    _CHUNK_FORBIDDEN,
    _VEHICLE_KEY_RE,
    _checked_key,
    _checked_vehicle,
    alerts_key,
    alive_key,
    forecast_key,
    telemetry_key,
    truth_key,
    vehicle_from_key,
)
from quav_sitl.tools.zenoh_session import (  # noqa: F401
    _CLOSE_WAIT_S,
    _FIRST_ATTEMPT_WAIT_S,
    _OPENER_JOIN_S,
    _RETRY_INITIAL_S,
    _RETRY_MAX_S,
    ZenohSession,
    _close_quietly,
    _Entity,
    _init_zenoh_logging,
    close_abandoned,
    open_session,
)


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
