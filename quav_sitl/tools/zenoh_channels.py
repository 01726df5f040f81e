"""What the helpers in `quav_sitl.tools.zenoh_io` declare on a `ZenohSession`: the DROP `Publisher`, the
queued `ChannelSubscriber` and the `LivelinessTokenHandle`; each is declared whenever the session opens.
"""

from __future__ import annotations

import queue

import zenoh

from quav_sitl.tools.zenoh_session import ZenohSession, _Entity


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
