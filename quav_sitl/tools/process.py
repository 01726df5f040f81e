"""The shell every process shares: logging, and stopping cleanly on SIGINT/SIGTERM (`stop_on_signals`
for a loop that polls a stop event, `SignalGuard` for in-process work that has no stop hook)."""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
import threading
from collections.abc import Iterator
from typing import Any

# How long a process may take to leave once asked to stop (`stop_on_signals(exit_deadline_s=…)`):
# its own stop is well under 2 s (a zenoh close is bounded at ~1.5 s); this catches a hang in native
# teardown, which zenoh has been known to have.
EXIT_DEADLINE_S = 5.0


def setup_logging(level: str, *, name: str) -> logging.Logger:
    """Log to stderr as ``<time> <name> <LEVEL> <message>``; returns the process's logger."""
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format=f"%(asctime)s {name} %(levelname)s %(message)s",
        stream=sys.stderr,
        force=True,
    )
    return logging.getLogger(name)


@contextlib.contextmanager
def stop_on_signals(
    stop: threading.Event | None = None, *, exit_deadline_s: float | None = None
) -> Iterator[threading.Event]:
    """Set the returned event on SIGINT or SIGTERM while inside the block.

    Handlers are installed only in the main thread (elsewhere, e.g. in tests, the caller sets the
    event itself) and the previous handlers are restored on exit.

    With ``exit_deadline_s``, the first signal also arms a real-time timer whose SIGALRM, left at its
    default action, ends the process if it is still alive that long after: a bound on shutdown that
    holds even when the main thread then gets stuck in native code (zenoh's close or teardown) and no
    Python code can run. The timer is armed by the Python handler, so a process already stuck when the
    signal arrives is not covered. Only for processes whose files (a controller's tlog or recording)
    are closed before the zenoh close they could hang in; `quav record` writes as long as samples come,
    and has none.
    """
    stop = stop or threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    armed = False  # the deadline runs from the first signal (the event may have been set otherwise)

    def _handler(signum: int, frame: object) -> None:
        nonlocal armed
        if exit_deadline_s is not None and not armed:
            armed = True
            signal.signal(signal.SIGALRM, signal.SIG_DFL)
            signal.setitimer(signal.ITIMER_REAL, exit_deadline_s)
        stop.set()

    previous = {sig: signal.signal(sig, _handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived during an in-process flight (a BaseException, as KeyboardInterrupt is,
    so that no ``except Exception`` inside the flight swallows it)."""


class SignalGuard:
    """Turns SIGINT/SIGTERM into `Interrupted` in the main thread, so an in-process flight (which has no
    stop hook) ends at once. Inside `deferred()` a signal is held until the block ends, so that what the
    block writes (a run file, a flight's rows) is written whole. Use it as ``with SignalGuard() as g:``;
    outside the main thread it installs nothing."""

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self._deferring = False
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> SignalGuard:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *_exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def _handler(self, signum: int, _frame: object) -> None:
        self.signal_name = signal.Signals(signum).name
        if not self._deferring:
            raise Interrupted(self.signal_name)

    @contextlib.contextmanager
    def deferred(self, *, reraise: bool = True) -> Iterator[None]:
        """Hold SIGINT/SIGTERM while inside; on leaving, raise `Interrupted` if one arrived (with
        ``reraise=False`` only `signal_name` tells)."""
        self._deferring = True
        try:
            yield
        finally:
            self._deferring = False
        if reraise and self.signal_name is not None:
            raise Interrupted(self.signal_name)
