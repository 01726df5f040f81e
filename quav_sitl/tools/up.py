"""`quav up`: the whole stack as child processes (docs/design.md §9, issue 9 item 1).

It starts `quav router` (unless ``--no-router``), one predictor (unless ``--no-predictor``; before
the vehicles, so that it sees each flight from its start), then per vehicle a plant (``--instance i``,
TCP 4560+i, its spawn point `home_for_instance(i)`) and a controller (sysid i+1; ground stations on the
shared ``--gcs`` URLs, default ``udpout:127.0.0.1:14550``, and on ``udpout:127.0.0.1:14540+i``), each as
``python -m quav_sitl.tools.cli ...`` in its own process group with its output piped. Readiness is awaited
with
deadlines, never fixed sleeps: the router's TCP port accepts connections, each plant logs "plant
listening on tcp", each controller logs "connected to the plant" and its liveliness token
``quav/{v}/alive/controller`` is seen on zenoh, the predictor logs "serving". Every
child's log lines are forwarded to our stderr with a prefix (``[plant-1] ``). Then a status table with
the pids and the URLs a user needs is printed to stdout.

The stack stops (SIGINT to every child, up to 2 s in total, then SIGKILL, everything reaped) on
SIGINT/SIGTERM or when every plant has flown its run (exit 0). A child that dies unexpectedly (a
non-zero exit, or the router/predictor exiting at all) is always reported (``quav up: NAME exited with
code N``); with ``--restart stop`` (the default) the stack then stops with exit 1, with ``--restart
always`` the child is started again (with a back-off; a child that dies `MAX_RESTARTS` times within
`RESTART_WINDOW_S` stops the stack, so a crash loop ends but a long run survives many faults): a restarted
controller joins the run in flight and holds position (docs/design.md §5), a restarted predictor resumes
its forecasts. Children are asked to die with `quav up` (Linux: PR_SET_PDEATHSIG), so even a SIGKILL of
`quav up` leaves no orphans behind.

Zenoh: the children connect to the router's endpoints (``--zenoh-listen``, default
tcp/127.0.0.1:7447), or with ``--no-router`` to ``--zenoh-connect``. ``--zenoh-role-config KIND=FILE``
(or a ``[zenoh_role_config]`` table in ``--config``) gives one kind of child (router, plant,
controller, predictor) its own zenoh config file, passed on as its ``--zenoh-config``: with zenoh
access control, each kind's credentials (examples/zenoh/acl). A client child still connects to the
stack's endpoints unless its file names its own ``connect/endpoints``; the router listens on
``--zenoh-listen``, else on its file's own ``listen/endpoints``, else on tcp/127.0.0.1:7447 (as `quav
router` does). `quav up`'s own session (which watches the controllers' liveliness tokens) joins with
``--zenoh-config`` (``[zenoh] config_file``). Every file is loaded before any child starts.
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import IO

import zenoh

from quav_sitl.contracts.config import ConfigError, InvalidValue
from quav_sitl.tools.options import (
    GCS_INSTANCE_BASE_PORT,
    GCS_PORT,
    build_config,
    home_for_instance,
    speed_argument,
    vehicle_id,
)
from quav_sitl.tools.router import listen_endpoints_named
from quav_sitl.tools.zenoh_io import ZenohOptions, describe_zenoh_error

__all__ = ["CHILD_KINDS", "UpConfig", "ZenohRoleConfig", "add_arguments", "config_from_args", "main", "run"]

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
STOP_GRACE_S = 2.0
MAX_RESTARTS = 5  # deaths of one child within RESTART_WINDOW_S that stop the stack
RESTART_WINDOW_S = 60.0
RESTART_BACKOFF_S = 0.5  # before the first restart; doubled per death within the window, at most 5 s
RESTART_POLICIES = ("stop", "always")
CHILD_KINDS = ("router", "plant", "controller", "predictor")
_POLL_S = 0.05
_RUN_END_GRACE_S = 2.0  # a controller that exits 0 is done if its plant exits within this
_ENDPOINT_RE = re.compile(r"^tcp/(?P<host>\[[^\]]+\]|[^:/]+):(?P<port>\d+)$")
_PEST_ERROR_RE = re.compile(
    r"-->\s*(?P<line>\d+):(?P<column>\d+).*?^\s*=\s*(?P<message>.+?)\s*$", re.S | re.M
)
_SERDE_ERROR_RE = re.compile(r'\b(?:msg|message): "(?P<message>(?:[^"\\]|\\.)*)"')
_SERDE_LOCATION_RE = re.compile(r"Location \{ line: (?P<line>\d+), column: (?P<column>\d+) \}")

_log = logging.getLogger("quav.up")


def _load_zenoh_file(path: str) -> zenoh.Config:
    """The zenoh config file at ``path``; ValueError with a one-line reason (not naming the file) if
    it is missing or does not load."""
    if not os.path.exists(path):
        raise ValueError("no such file")
    if os.path.isdir(path):
        raise ValueError("is a directory, not a zenoh config file")
    try:
        return zenoh.Config.from_file(path)
    except (zenoh.ZError, OSError) as exc:
        reason = _one_line(describe_zenoh_error(exc))
    if "unknown field `zenoh`" in reason:
        reason += " (a quav --config file? give the file its [zenoh] config_file names)"
    raise ValueError(f"does not load: {reason}")


def _one_line(message: str) -> str:
    """zenoh's parse errors (pest's multi-line JSON5 report, serde's debug print) on one line."""
    pest = _PEST_ERROR_RE.search(message)
    if pest is not None:
        return f"line {pest['line']}, column {pest['column']}: {pest['message']}"
    serde = _SERDE_ERROR_RE.search(message)
    if serde is not None:
        location = _SERDE_LOCATION_RE.search(message)
        where = "" if location is None else f"line {location['line']}, column {location['column']}: "
        return where + serde["message"]
    return " ".join(message.split())


@dataclass(frozen=True)
class ZenohRoleConfig:
    """Each kind of child's own zenoh config file (as its ``--zenoh-config``), or None: the stack's
    options alone. Each file is loaded on construction, to validate it and to learn the endpoints
    it names."""

    router: str | None = None
    plant: str | None = None
    controller: str | None = None
    predictor: str | None = None
    # what the files name (not config keys): the router's own listen endpoints, and the kinds whose
    # file names its own connect endpoints
    router_listen: tuple[str, ...] = field(init=False, default=(), repr=False, compare=False)
    own_connect: frozenset[str] = field(init=False, default=frozenset(), repr=False, compare=False)

    def __post_init__(self) -> None:
        default_connect = zenoh.Config().get_json("connect/endpoints")
        own_connect = set()
        for kind in CHILD_KINDS:
            path = self.file(kind)
            if path is None:
                continue
            try:
                file = _load_zenoh_file(path)
            except ValueError as exc:
                raise InvalidValue(kind, f"{path!r}: {exc}") from None
            if kind == "router":
                object.__setattr__(self, "router_listen", listen_endpoints_named(file))
            elif file.get_json("connect/endpoints") != default_connect:
                own_connect.add(kind)
        object.__setattr__(self, "own_connect", frozenset(own_connect))

    def file(self, kind: str) -> str | None:
        """The zenoh config file of ``kind`` (one of `CHILD_KINDS`), or None."""
        return getattr(self, kind)  # type: ignore[no-any-return]


@dataclass(frozen=True)
class UpConfig:
    scenario: str = "sitl-time-varying"
    vehicles: int = 1
    instance: int = 0  # the first vehicle's instance; vehicle k (0-based) is instance + k
    speed: float | str = "max"
    state_source: str = "estimate"
    router: bool = True
    predictor: bool = True
    ready_timeout_s: float = 60.0  # wall seconds for the whole stack to become ready
    duration_s: float | None = None  # sim seconds, passed to plants and controllers
    gcs: tuple[str, ...] = ()  # ground-station URLs every vehicle shares; () = udpout:127.0.0.1:14550
    no_gcs: bool = False  # no ground-station link at all
    model: str | None = None  # the predictor's model directory (None: the packaged default)
    restart: str = "stop"  # a child that dies: "stop" the stack (exit 1) or restart it ("always")
    log_level: str = "INFO"
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)  # config_file: `quav up`'s own session
    zenoh_role_config: ZenohRoleConfig = field(default_factory=ZenohRoleConfig)

    def __post_init__(self) -> None:
        if self.vehicles < 1:
            raise InvalidValue("vehicles", f"must be >= 1, got {self.vehicles}")
        if self.instance < 0:
            raise InvalidValue("instance", f"must be >= 0, got {self.instance}")
        if isinstance(self.speed, str) and self.speed != "max":
            raise InvalidValue("speed", f"must be 'max' or a number > 0, got {self.speed!r}")
        if not isinstance(self.speed, str) and not self.speed > 0:
            raise InvalidValue("speed", f"must be 'max' or a number > 0, got {self.speed!r}")
        if self.state_source not in ("estimate", "truth"):
            raise InvalidValue("state_source", f"must be 'estimate' or 'truth', got {self.state_source!r}")
        if self.restart not in RESTART_POLICIES:
            raise InvalidValue(
                "restart", f"must be one of {', '.join(RESTART_POLICIES)}, got {self.restart!r}"
            )
        from quav_sitl.contracts.urls import Url, UrlError

        for url in self.gcs:
            try:
                Url.parse(url)
            except UrlError as exc:
                raise InvalidValue("gcs", str(exc)) from None
        if not self.ready_timeout_s > 0:
            raise InvalidValue("ready_timeout_s", f"must be > 0, got {self.ready_timeout_s}")
        if self.zenoh.config_file is not None:
            try:
                _load_zenoh_file(self.zenoh.config_file)
            except ValueError as exc:
                raise InvalidValue("zenoh.config_file", f"{self.zenoh.config_file!r}: {exc}") from None
        if self.router:
            source = "zenoh.listen" if self.zenoh.listen else "zenoh_role_config.router"
            for endpoint in self.router_endpoints:
                if not _ENDPOINT_RE.match(endpoint):
                    raise InvalidValue(source, f"the router needs tcp/HOST:PORT, got {endpoint!r}")

    @property
    def instances(self) -> tuple[int, ...]:
        return tuple(range(self.instance, self.instance + self.vehicles))

    def gcs_urls(self, instance: int) -> tuple[str, ...]:
        """Vehicle ``instance``'s ground-station URLs: the shared ones, then its own 14540 + i."""
        if self.no_gcs:
            return ()
        shared = self.gcs or (f"udpout:127.0.0.1:{GCS_PORT}",)
        return (*shared, f"udpout:127.0.0.1:{GCS_INSTANCE_BASE_PORT + instance}")

    @property
    def router_endpoints(self) -> tuple[str, ...]:
        """Where our router listens: ``--zenoh-listen``, else the router's zenoh config file's own
        listen endpoints, else tcp/127.0.0.1:7447."""
        return self.zenoh.listen or self.zenoh_role_config.router_listen or (DEFAULT_ROUTER,)

    @property
    def connect_endpoints(self) -> tuple[str, ...]:
        """Where the children connect: our router, or (``--no-router``) ``--zenoh-connect``."""
        return self.router_endpoints if self.router else self.zenoh.connect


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


def _endpoint_address(endpoint: str) -> tuple[str, int]:
    match = _ENDPOINT_RE.match(endpoint)
    if match is None:
        raise ValueError(f"expected tcp/HOST:PORT, got {endpoint!r}")
    return match["host"].strip("[]"), int(match["port"])


def _port_accepts(address: tuple[str, int]) -> bool:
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


def _zenoh_arguments(config: UpConfig, kind: str) -> list[str]:
    """The zenoh flags of a child of ``kind``: its kind's config file, if any; the router listens on
    the stack's endpoints; a client connects to them unless its file names its own."""
    roles = config.zenoh_role_config
    path = roles.file(kind)
    args = [] if path is None else ["--zenoh-config", path]
    if kind == "router":
        return [*args, *(a for endpoint in config.router_endpoints for a in ("--zenoh-listen", endpoint))]
    if kind in roles.own_connect:
        return [*args, "--set", "zenoh.connect=[]"]  # with a config file, no endpoints keep the file's
    return [*args, *(a for endpoint in config.connect_endpoints for a in ("--zenoh-connect", endpoint))]


def plan(config: UpConfig) -> list[Child]:
    """The children of the stack: router, plants, controllers, predictor (started router first, then
    the predictor, the plants and the controllers)."""
    base = [sys.executable, "-m", "quav_sitl.tools.cli"]
    zenoh_args = {kind: _zenoh_arguments(config, kind) for kind in CHILD_KINDS}
    common = ["--log-level", config.log_level]
    duration = [] if config.duration_s is None else ["--duration", repr(config.duration_s)]
    children: list[Child] = []
    if config.router:
        address = _endpoint_address(config.router_endpoints[0])
        argv = [*base, "router", *zenoh_args["router"], *common]
        children.append(Child("router", "router", argv, ready_port=address))
    for i in config.instances:
        argv = [*base, "plant", "--instance", str(i), "--scenario", config.scenario,
                "--speed", str(config.speed), *duration, *zenoh_args["plant"], *common]  # fmt: skip
        children.append(Child(f"plant-{i + 1}", "plant", argv, ready_line="plant listening on tcp"))
    for i in config.instances:
        gcs = [a for url in config.gcs_urls(i) for a in ("--gcs", url)] or ["--no-gcs"]
        argv = [*base, "controller", "--instance", str(i), "--scenario", config.scenario,
                "--state-source", config.state_source, *gcs, *duration, *zenoh_args["controller"],
                *common]  # fmt: skip
        children.append(Child(
            f"controller-{i + 1}", "controller", argv, ready_line="connected to the plant",
            ready_token=f"quav/{vehicle_id(i)}/alive/controller",
        ))  # fmt: skip
    if config.predictor:
        model = [] if config.model is None else ["--model", config.model]
        argv = [*base, "predictor", *model, *zenoh_args["predictor"], *common]
        children.append(Child("predictor", "predictor", argv, ready_line="serving"))
    return children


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


def _start(child: Child, *, out: IO[str]) -> None:
    child.ready.clear()
    child.process = subprocess.Popen(
        child.argv,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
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


def _wait_ready(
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
            if child.ready_port is not None and _port_accepts(child.ready_port):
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


def status_table(config: UpConfig, children: Sequence[Child]) -> str:
    """The table printed once the stack is ready: processes, then the URLs a user needs."""
    rows = [("PROCESS", "PID", "STATE")]
    rows += [(c.name, str(c.pid) if c.process else "-", c.state()) for c in children]
    width = [max(len(r[k]) for r in rows) for k in range(3)]
    lines = ["quav up: the stack is ready", ""]
    lines += [f"  {r[0]:<{width[0]}}  {r[1]:>{width[1]}}  {r[2]}" for r in rows]
    zenoh = ", ".join(config.connect_endpoints)
    lines += ["", f"  zenoh:          {zenoh}"]
    for i in config.instances:
        home = home_for_instance(i)
        urls = ", ".join(config.gcs_urls(i)) or "none (--no-gcs)"
        lines.append(
            f"  {f'vehicle {vehicle_id(i)}:':<16}MAVLink sysid {vehicle_id(i)} to {urls}; "
            f"home {home.lat_deg:.6f}, {home.lon_deg:.6f}"
        )
    if not config.no_gcs:
        lines.append(
            f"  ground station: QGroundControl listens on udp {GCS_PORT} already; "
            f"mavproxy.py --master=udpin:127.0.0.1:{GCS_PORT}"
        )
    alerts = f"quav alerts --zenoh-connect {config.connect_endpoints[0]}"
    if any(config.zenoh_role_config.file(kind) is not None for kind in CHILD_KINDS):
        alerts += " --zenoh-config FILE (an observer's credentials, e.g. examples/zenoh/acl/observer.json5)"
    lines.append(f"  alerts:         {alerts}")
    lines.append("  stop:           Ctrl-C")
    return "\n".join(lines) + "\n"


def main(
    config: UpConfig,
    *,
    stop: threading.Event | None = None,
    out: IO[str] | None = None,
    log_out: IO[str] | None = None,
) -> int:
    """`quav up`: run the stack until SIGINT/SIGTERM, ``stop``, the plants' runs end, or a child dies."""
    from quav_sitl.tools.process import EXIT_DEADLINE_S, setup_logging, stop_on_signals

    setup_logging(config.log_level, name="quav.up")
    out = sys.stdout if out is None else out
    log_out = sys.stderr if log_out is None else log_out
    children = plan(config)
    with stop_on_signals(stop, exit_deadline_s=STOP_GRACE_S + EXIT_DEADLINE_S) as stopping:
        try:
            return _supervise(config, children, stop=stopping, out=out, log_out=log_out)
        finally:
            stop_all(children)
            _log.info("stack stopped")


_TOKENS_WARN_S = 5.0  # a readiness session not open after this is worth a hint


class _Tokens:
    """The liveliness tokens alive on the stack's zenoh network (a session opened on first use, with
    `quav up`'s own ``--zenoh-config``)."""

    def __init__(self, config: UpConfig) -> None:
        self.config = config
        self.session = None
        self.warn_at: float | None = None  # once, if the session has not opened by then

    def __call__(self) -> set[str]:
        from quav_sitl.tools import zenoh_io

        if self.session is None:
            options = ZenohOptions(
                connect=self.config.connect_endpoints, config_file=self.config.zenoh.config_file
            )
            self.session = zenoh_io.open_session(options)
            self.warn_at = time.monotonic() + _TOKENS_WARN_S
        if self.warn_at is not None and not self.session.is_open and time.monotonic() >= self.warn_at:
            self.warn_at = None
            _log.warning(
                "quav up: its own zenoh session has not joined %s yet (a router with access control "
                "needs quav up's credentials too: --zenoh-config)", ", ".join(self.config.connect_endpoints),
            )  # fmt: skip
        return set(zenoh_io.alive_keys(self.session, timeout_s=0.5))

    def close(self) -> None:
        if self.session is not None:
            self.session.close()


def _supervise(
    config: UpConfig, children: list[Child], *, stop: threading.Event, out: IO[str], log_out: IO[str]
) -> int:
    tokens = _Tokens(config)
    try:
        return _supervise_with(config, children, stop=stop, out=out, log_out=log_out, tokens=tokens)
    finally:
        tokens.close()


def _supervise_with(
    config: UpConfig,
    children: list[Child],
    *,
    stop: threading.Event,
    out: IO[str],
    log_out: IO[str],
    tokens: Callable[[], set[str]],
) -> int:
    deadline = time.monotonic() + config.ready_timeout_s
    # Start in groups and wait for each group. The predictor (slow to import torch) comes before the
    # plants so that it forecasts the whole flight: at --speed max a run starts as soon as its
    # controller connects, and the controllers come last.
    for kind in ("router", "predictor", "plant", "controller"):
        group = [c for c in children if c.kind == kind]
        for child in group:
            _start(child, out=log_out)
        problem = _wait_ready(group, deadline=deadline, stop=stop, tokens=tokens)
        if problem is not None:
            _log.error("quav up: %s", problem)
            return 1
        if stop.is_set():
            return 0
    out.write(status_table(config, children))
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
        dead.recent_deaths = [t for t in dead.recent_deaths if now - t < RESTART_WINDOW_S] + [now]
        recent = len(dead.recent_deaths)
        if config.restart == "stop" or recent >= MAX_RESTARTS:
            if config.restart != "stop":
                _log.error(
                    "quav up: %s died %d times within %g s; stopping the stack",
                    dead.name, recent, RESTART_WINDOW_S,
                )  # fmt: skip
            return 1
        if dead.reader is not None:
            dead.reader.join(timeout=1.0)
        dead.restarts += 1
        stop.wait(min(5.0, RESTART_BACKOFF_S * 2 ** (recent - 1)))  # back-off, by the deaths in the window
        if stop.is_set():
            return 0
        _log.warning(
            "quav up: restarting %s (restart %d; %d deaths within %g s, %d stop the stack)",
            dead.name, dead.restarts, recent, RESTART_WINDOW_S, MAX_RESTARTS,
        )  # fmt: skip
        _start(dead, out=log_out)
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sup = argparse.SUPPRESS
    parser.add_argument("--scenario", default=sup, help="scenario every vehicle flies (sitl-time-varying)")
    parser.add_argument("--vehicles", type=int, metavar="N", default=sup, help="number of vehicles (1)")
    parser.add_argument(
        "--speed", default=sup, type=speed_argument, help="'max' or a sim/wall ratio, for every plant (max)"
    )
    parser.add_argument(
        "--state-source", choices=("estimate", "truth"), default=sup,
        help="what the controllers fly on (estimate)",
    )  # fmt: skip
    parser.add_argument(
        "--no-router", dest="router", action="store_false", default=sup,
        help="do not start a router; the children connect to --zenoh-connect",
    )  # fmt: skip
    parser.add_argument(
        "--no-predictor", dest="predictor", action="store_false", default=sup, help="do not start a predictor"
    )
    parser.add_argument(
        "--ready-timeout", dest="ready_timeout_s", type=float, metavar="S", default=sup,
        help="wall seconds for the whole stack to become ready (60)",
    )  # fmt: skip
    parser.add_argument(
        "--gcs", metavar="URL", action="append", default=sup,
        help="a ground-station endpoint every vehicle shares (repeatable; default udpout:127.0.0.1:14550); "
        "each vehicle also sends to udpout:127.0.0.1:14540+i",
    )  # fmt: skip
    parser.add_argument(
        "--no-gcs", dest="no_gcs", action="store_true", default=sup, help="no ground-station link"
    )
    parser.add_argument(
        "--model", metavar="DIR", default=sup, help="the predictor's model (the packaged default)"
    )
    parser.add_argument(
        "--restart", choices=RESTART_POLICIES, default=sup,
        help="a part that dies: stop the stack (stop, the default) or restart it (always; 5 deaths of "
        "one part within 60 s stop the stack)",
    )  # fmt: skip
    parser.add_argument(
        "--zenoh-role-config", dest="zenoh_role_config", metavar="KIND=FILE.json5", action="append",
        default=sup,
        help="give every child of one KIND (router, plant, controller, predictor) its own zenoh config "
        "file, as its --zenoh-config: with access control, that kind's credentials (repeatable; "
        "[zenoh_role_config] KIND = FILE in --config). A client still connects to the stack's router "
        "unless its file names connect endpoints; the router listens on --zenoh-listen, else on its "
        "file's listen endpoints, else on tcp/127.0.0.1:7447. quav up's own session (it watches the "
        "controllers' liveliness tokens) joins with --zenoh-config. Example: quav up --config "
        "examples/zenoh/acl/up.toml",
    )  # fmt: skip


def _role_config_flags(items: Sequence[str]) -> dict[str, str]:
    """``--zenoh-role-config KIND=FILE`` flags as a ``[zenoh_role_config]`` table; a bad one is a
    ConfigError naming the flag and its value."""
    table: dict[str, str] = {}
    for text in items:
        kind, sep, path = text.partition("=")
        if not sep or not path:
            raise ConfigError(f"--zenoh-role-config {text!r}: expected KIND=FILE")
        if kind not in CHILD_KINDS:
            raise ConfigError(
                f"--zenoh-role-config {text!r}: unknown kind {kind!r} (expected router, plant, controller "
                "or predictor)"
            )
        try:
            _load_zenoh_file(path)
        except ValueError as exc:
            raise ConfigError(f"--zenoh-role-config {text!r}: {exc}") from None
        table[kind] = path
    return table


def config_from_args(args: argparse.Namespace) -> UpConfig:
    """`quav up`'s config from its parsed command line (`build_config`, after the role flags)."""
    values = dict(vars(args))
    if "zenoh_role_config" in values:
        values["zenoh_role_config"] = _role_config_flags(values["zenoh_role_config"])
    return build_config(UpConfig, argparse.Namespace(**values))


def run(args: argparse.Namespace) -> int:
    return main(config_from_args(args))


if __name__ == "__main__":  # the same as `quav up`
    from quav_sitl.tools.cli import main as quav

    sys.exit(quav(["up", *sys.argv[1:]]))
