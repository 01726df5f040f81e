"""How a lockstep process waits for its peer: a short spin on the socket, then a blocking ``recv``.

In lockstep the two processes take turns: each one's tick starts when the other's bytes arrive. A
blocking ``recv`` puts the process to sleep, and waking it costs more than the bytes: measured on the
2-core machine of benchmarks/lockstep.py, a loopback TCP round trip of two small messages took 35-55 µs
with both sides blocking and 7.5 µs with both polling the socket, and the whole lockstep tick went from
3,690 to 6,640 ticks/s. So `SpinReceiver.recv` polls the socket (non-blocking ``recv`` in a loop) for up
to ``spin_us`` before it blocks with the socket's own timeout.

The spin only pays when the answer comes within it, so it is skipped when the last wait was longer than
the spin (a peer paced to real time answers after milliseconds: spinning would only burn a core), and it
is off on a machine with one CPU (the peer cannot run while this process spins). ``spin_us = 0`` turns it
off: every wait blocks.
"""

from __future__ import annotations

import os
import socket
import time

RECV_BYTES = 65536
DEFAULT_SPIN_US = 200


def usable_cpus() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


class SpinReceiver:
    """``recv`` on one connected socket: spin up to ``spin_us``, then block for the socket's timeout."""

    def __init__(
        self, sock: socket.socket, *, spin_us: int = DEFAULT_SPIN_US, cpus: int | None = None
    ) -> None:
        if spin_us < 0:
            raise ValueError(f"spin_us must be >= 0, got {spin_us}")
        self.sock = sock
        cpus = usable_cpus() if cpus is None else cpus
        self.spin_s = spin_us / 1e6 if cpus > 1 else 0.0
        self._last_wait_s = 0.0
        self.spun = 0  # waits that the spin ended
        self.blocked = 0  # waits that blocked

    def recv(self) -> bytes:
        """The next bytes from the peer (b"" when it closed); raises TimeoutError like ``sock.recv``."""
        sock = self.sock
        clock = time.perf_counter
        start = clock()
        spin = self.spin_s
        if spin and self._last_wait_s <= spin:
            timeout = sock.gettimeout()
            sock.settimeout(0.0)
            try:
                end = start + spin
                while True:
                    try:
                        data = sock.recv(RECV_BYTES)
                    except BlockingIOError:
                        if clock() >= end:
                            break
                        continue
                    self.spun += 1
                    self._last_wait_s = clock() - start
                    return data
            finally:
                sock.settimeout(timeout)
        self.blocked += 1
        try:
            return sock.recv(RECV_BYTES)
        finally:
            self._last_wait_s = clock() - start
