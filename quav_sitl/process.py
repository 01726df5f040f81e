"""The shell every process shares: logging, and stopping cleanly on SIGINT/SIGTERM."""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
import threading
from collections.abc import Iterator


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
def stop_on_signals(stop: threading.Event | None = None) -> Iterator[threading.Event]:
    """Set the returned event on SIGINT or SIGTERM while inside the block.

    Handlers are installed only in the main thread (elsewhere, e.g. in tests, the caller sets the
    event itself) and the previous handlers are restored on exit.
    """
    stop = stop or threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def _handler(signum: int, frame: object) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, _handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
