"""Running `quav up`'s plan (docs/design.md §9): spawn, readiness, supervision, shutdown.

Each child runs as its own process group with its output piped; `Child` holds its process, its
readiness and its log forwarder, which copies its lines to our stderr with a prefix (``[plant-1] ``).
Readiness is awaited with deadlines, never fixed sleeps (`wait_ready`). `supervise` starts the plan's
children group by group (`quav_sitl.tools.up_plan.START_ORDER`), prints the status table, and then
watches them: a child that dies unexpectedly is reported and, by the `RestartPolicy`, either stops the
stack or is started again (with a back-off). `stop_all` stops everything (SIGINT, a grace, SIGKILL,
reaped). Children are asked to die with `quav up` (Linux: PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import IO

from quav_sitl.tools.up_plan import START_ORDER, ChildSpec
from quav_sitl.tools.zenoh_io import ZenohOptions

__all__ = [
    "STOP_GRACE_S",
    "Child",
    "RestartPolicy",
    "Tokens",
    "port_accepts",
    "start_child",
    "stop_all",
    "supervise",
    "wait_ready",
]

STOP_GRACE_S = 2.0
_POLL_S = 0.05
_RUN_END_GRACE_S = 2.0  # a controller that exits 0 is done if its plant exits within this
_TOKENS_WARN_S = 5.0  # a readiness session not open after this is worth a hint

_log = logging.getLogger("quav.up")


@dataclass(frozen=True)
class RestartPolicy:
    """What a child that dies unexpectedly does to the stack: ``restart`` "stop" (exit 1) or "always"
    (started again after ``backoff_s``, doubled per death within ``window_s``, at most 5 s; the
    ``max_restarts``-th death within ``window_s`` stops the stack)."""

    restart: str
    max_restarts: int
    window_s: float
    backoff_s: float


@dataclass
class Child:
    """One child process, its readiness and its log forwarder."""

    name: str
    kind: str  # router, plant, controller, predictor
    argv: list[str]
    ready_line: str | None = None  # a substring of a log line that means ready
    ready_port: tuple[str, int] | None = None  # or a TCP port that accepts connections
    ready_token: str | None = None  # and a zenoh liveliness token that must be alive
    restarts: int = 0  # in all
    recent_deaths: list[float] = field(default_factory=list)  # monotonic times, the last RESTART_WINDOW_S
    process: subprocess.Popen[bytes] | None = None
    ready: threading.Event = field(default_factory=threading.Event)
    reader: threading.Thread | None = None
    env: dict[str, str] = field(default_factory=dict)  # added to our own environment

    @classmethod
    def from_spec(cls, spec: ChildSpec) -> Child:
        """The child of a plan's `ChildSpec`, not started yet."""
        r = spec.readiness
        return cls(spec.name, spec.kind, list(spec.argv), ready_line=r.line, ready_port=r.port,
                   ready_token=r.token, env=dict(spec.env))  # fmt: skip

    @property
    def pid(self) -> int:
        assert self.process is not None
        return self.process.pid

    def state(self) -> str:
        if self.process is None:
            return "not started"
        code = self.process.poll()
        if code is not None:
            return f"exited ({code})"
        return "ready" if self.ready.is_set() else "starting"

    def status_row(self) -> tuple[str, str, str]:
        """Its row in the status table: name, pid (or "-"), state."""
        return self.name, str(self.pid) if self.process else "-", self.state()


def port_accepts(address: tuple[str, int]) -> bool:
    try:
        with socket.create_connection(address, timeout=0.2):
            return True
    except OSError:
        return False


def _forward(child: Child, stream: IO[bytes], out: IO[str]) -> None:
    """Copy the child's lines to ``out`` with a prefix, and watch for its ready line."""
    prefix = f"[{child.name}] "
    for raw in iter(stream.readline, b""):
        line = raw.decode("utf-8", errors="replace").rstrip("\n")
        if child.ready_line is not None and child.ready_line in line:
            child.ready.set()
        try:
            out.write(prefix + line + "\n")
            out.flush()
        except (OSError, ValueError):
            pass
    stream.close()


def _libc_prctl() -> Callable[..., int] | None:
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl  # type: ignore[no-any-return]
    except (OSError, AttributeError):
        return None


_PRCTL = _libc_prctl() if sys.platform.startswith("linux") else None
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """In the child before exec (Linux): SIGTERM when `quav up`'s main thread dies, however it dies.
    Only an already-resolved libc call here: nothing that could take a lock another thread holds."""
    if _PRCTL is not None:
        _PRCTL(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


def start_child(child: Child, *, out: IO[str]) -> None:
    child.ready.clear()
    child.process = subprocess.Popen(
        child.argv,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env={**os.environ, **child.env} if child.env else None,
        process_group=0,
        preexec_fn=_die_with_parent if _PRCTL is not None else None,
    )
    assert child.process.stdout is not None
    child.reader = threading.Thread(
        target=_forward, args=(child, child.process.stdout, out), name=f"quav-up-{child.name}", daemon=True
    )
    child.reader.start()
    _log.info("started %s (pid %d)", child.name, child.pid)


def _failed(children: Sequence[Child], *, finished_ok: Callable[[Child], bool]) -> Child | None:
    """The first child that died unexpectedly, if any."""
    for child in children:
        if child.process is None:
            continue
        code = child.process.poll()
        if code is None:
            continue
        if code != 0 or not finished_ok(child):
            return child
    return None


def wait_ready(
    children: Sequence[Child], *, deadline: float, stop: threading.Event, tokens: Callable[[], set[str]]
) -> str | None:
    """Wait until every child is ready; a message if one dies, the deadline passes, or ``stop``."""
    while True:
        pending = []
        alive: set[str] | None = None
        for child in children:
            if child.ready.is_set() and child.ready_token is not None:
                alive = tokens() if alive is None else alive
                if child.ready_token not in alive:
                    pending.append(f"{child.name} (liveliness token {child.ready_token})")
                    continue
            if child.ready.is_set():
                continue
            if child.ready_port is not None and port_accepts(child.ready_port):
                child.ready.set()
                continue
            assert child.process is not None
            code = child.process.poll()
            if code is not None:
                return f"{child.name} exited with code {code} before it was ready"
            pending.append(child.name)
        if not pending:
            return None
        if time.monotonic() >= deadline:
            return f"timed out waiting for {', '.join(pending)} to be ready"
        if stop.wait(_POLL_S):
            return None


def stop_all(children: Sequence[Child], *, grace_s: float = STOP_GRACE_S) -> None:
    """SIGINT every child's process group, wait up to ``grace_s`` in total, SIGKILL the rest, reap all."""
    started = [c for c in children if c.process is not None]
    for child in started:
        assert child.process is not None
        if child.process.poll() is None:
            _signal_group(child, signal.SIGINT)
    deadline = time.monotonic() + grace_s
    for child in started:
        assert child.process is not None
        try:
            child.process.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for child in started:
        assert child.process is not None
        if child.process.poll() is None:
            _log.warning("%s did not stop within %.1f s; killing it", child.name, grace_s)
        _signal_group(child, signal.SIGKILL)  # also any grandchild left in its group
        child.process.wait()
    for child in started:
        if child.reader is not None:
            child.reader.join(timeout=1.0)


def _signal_group(child: Child, sig: signal.Signals) -> None:
    try:
        os.killpg(child.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


class Tokens:
    """The liveliness tokens alive on the stack's zenoh network (a session opened on first use, with
    `quav up`'s own ``--zenoh-config``)."""

    def __init__(self, connect: tuple[str, ...], config_file: str | None) -> None:
        self.connect = connect  # the stack's endpoints
        self.config_file = config_file
        self.session = None
        self.warn_at: float | None = None  # once, if the session has not opened by then

    def __call__(self) -> set[str]:
        from quav_sitl.tools import zenoh_io

        if self.session is None:
            options = ZenohOptions(connect=self.connect, config_file=self.config_file)
            self.session = zenoh_io.open_session(options)
            self.warn_at = time.monotonic() + _TOKENS_WARN_S
        if self.warn_at is not None and not self.session.is_open and time.monotonic() >= self.warn_at:
            self.warn_at = None
            _log.warning(
                "quav up: its own zenoh session has not joined %s yet (a router with access control "
                "needs quav up's credentials too: --zenoh-config)", ", ".join(self.connect),
            )  # fmt: skip
        return set(zenoh_io.alive_keys(self.session, timeout_s=0.5))

    def wait_open(self, *, timeout_s: float, stop: threading.Event) -> bool:
        """Open the session (if not yet) and wait up to ``timeout_s`` for it to join; True if it has."""
        deadline = time.monotonic() + timeout_s
        while True:
            self()  # opens the session on first use, and warns once if it is slow to join
            assert self.session is not None
            if self.session.is_open:
                return True
            if time.monotonic() >= deadline or stop.wait(_POLL_S):
                return False

    def close(self) -> None:
        if self.session is not None:
            self.session.close()


def supervise(
    children: list[Child],
    *,
    policy: RestartPolicy,
    ready_timeout_s: float,
    status: Callable[[], str],
    stop: threading.Event,
    out: IO[str],
    log_out: IO[str],
    tokens: Callable[[], set[str]],
    preflight: Callable[[], str | None] | None = None,
) -> int:
    """Start ``children`` and supervise them until ``stop``, the plants' runs end (0), or a child dies
    and ``policy`` says stop (1); ``status()`` (the status table) goes to ``out`` once all are ready.
    ``preflight()``, once the router is ready and before anything else starts, may name a reason not to
    start (the stack's vehicles already fly on the network): the stack then stops (1)."""
    deadline = time.monotonic() + ready_timeout_s
    # Start in groups and wait for each group (START_ORDER: the predictor before the plants, the
    # controllers last).
    for kind in START_ORDER:
        group = [c for c in children if c.kind == kind]
        for child in group:
            start_child(child, out=log_out)
        problem = wait_ready(group, deadline=deadline, stop=stop, tokens=tokens)
        if problem is None and kind == START_ORDER[0] and preflight is not None and not stop.is_set():
            problem = preflight()
        if problem is not None:
            _log.error("quav up: %s", problem)
            return 1
        if stop.is_set():
            return 0
    out.write(status())
    out.flush()

    plant_of = {c.name: p for c in children for p in children if p.kind == "plant" and c.kind == "controller"
                and p.name.split("-")[1] == c.name.split("-")[1]}  # fmt: skip

    def finished_ok(child: Child) -> bool:
        """Plants end (exit 0) after their run; a controller only with its plant's run over: one that
        exits 0 mid-run (a SIGTERM, a stray Ctrl-C) left its vehicle waiting in lockstep."""
        if child.kind == "plant":
            return True
        plant = plant_of.get(child.name)
        if child.kind != "controller":
            return False
        if plant is None or plant.process is None:
            return True
        try:  # at a run's end the two exit together, in either order
            plant.process.wait(timeout=_RUN_END_GRACE_S)
        except subprocess.TimeoutExpired:
            return False
        return True

    plants = [c for c in children if c.kind == "plant"]
    while not stop.wait(_POLL_S * 2):
        if all(p.process is not None and p.process.poll() == 0 for p in plants):
            _log.info("every plant has flown its run; stopping the stack")
            return 0
        dead = _failed(children, finished_ok=finished_ok)
        if dead is None:
            continue
        assert dead.process is not None
        _log.error("quav up: %s exited with code %s", dead.name, dead.process.returncode)
        now = time.monotonic()
        dead.recent_deaths = [t for t in dead.recent_deaths if now - t < policy.window_s] + [now]
        recent = len(dead.recent_deaths)
        if policy.restart == "stop" or recent >= policy.max_restarts:
            if policy.restart != "stop":
                _log.error(
                    "quav up: %s died %d times within %g s; stopping the stack",
                    dead.name, recent, policy.window_s,
                )  # fmt: skip
            return 1
        if dead.reader is not None:
            dead.reader.join(timeout=1.0)
        dead.restarts += 1
        stop.wait(min(5.0, policy.backoff_s * 2 ** (recent - 1)))  # back-off, by the deaths in the window
        if stop.is_set():
            return 0
        _log.warning(
            "quav up: restarting %s (restart %d; %d deaths within %g s, %d stop the stack)",
            dead.name, dead.restarts, recent, policy.window_s, policy.max_restarts,
        )  # fmt: skip
        start_child(dead, out=log_out)
    return 0
