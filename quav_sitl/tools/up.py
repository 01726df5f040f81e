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

Scale-out (docs/scale-out.md): several `quav up` share one zenoh network, each flying its own vehicles
(``--instance``: instances, sysids, plant and ground-station ports follow it). One joins another's
router (``--no-router --zenoh-connect``), or runs its own router meshed with the others'
(``--router-connect``). Each predictor serves its own stack's vehicles (``--predictor-vehicles own``,
the default: the predictor's ``--vehicles``), so two stacks never forecast a vehicle twice; ``all``
serves every vehicle on the network. Before its first plant starts, `quav up` refuses to fly a vehicle
whose plant or controller is already alive on the network (another stack on the same instances).
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import IO

import zenoh

from quav_sitl.contracts.config import ConfigError, InvalidValue
from quav_sitl.contracts.params import StateSource
from quav_sitl.tools.options import (
    GCS_INSTANCE_BASE_PORT,
    GCS_PORT,
    Pacing,
    build_config,
    check_speed,
    pacing,
    set_help,
    speed_argument,
    vehicle_id,
)
from quav_sitl.tools.router import listen_endpoints_named
from quav_sitl.tools.up_plan import CHILD_KINDS
from quav_sitl.tools.up_plan import ENDPOINT_RE as _ENDPOINT_RE
from quav_sitl.tools.up_plan import plan as plan_specs
from quav_sitl.tools.up_status import format_status_table

# the supervisor's names that tests and callers reach on this module
from quav_sitl.tools.up_supervisor import STOP_GRACE_S, Child, RestartPolicy, Tokens, stop_all, supervise
from quav_sitl.tools.up_supervisor import port_accepts as _port_accepts  # noqa: F401
from quav_sitl.tools.up_supervisor import start_child as _start  # noqa: F401
from quav_sitl.tools.zenoh_io import ZenohOptions, describe_zenoh_error

__all__ = ["CHILD_KINDS", "UpConfig", "ZenohRoleConfig", "add_arguments", "config_from_args", "main", "run"]

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
# the restart policy, read when the stack is supervised (so that a test may patch it here)
MAX_RESTARTS = 5  # deaths of one child within RESTART_WINDOW_S that stop the stack
RESTART_WINDOW_S = 60.0
RESTART_BACKOFF_S = 0.5  # before the first restart; doubled per death within the window, at most 5 s
RESTART_POLICIES = ("stop", "always")
_PEST_ERROR_RE = re.compile(
    r"-->\s*(?P<line>\d+):(?P<column>\d+).*?^\s*=\s*(?P<message>.+?)\s*$", re.S | re.M
)
_SERDE_ERROR_RE = re.compile(r'\b(?:msg|message): "(?P<message>(?:[^"\\]|\\.)*)"')
_SERDE_LOCATION_RE = re.compile(r"Location \{ line: (?P<line>\d+), column: (?P<column>\d+) \}")

PREDICTOR_VEHICLES = ("own", "all")
MAX_VEHICLE_ID = 255  # the last MAVLink sysid
_TAKEN_KINDS = ("plant", "controller")  # whose liveliness token means a vehicle already flies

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
    speed: float | str = (
        "auto"  # for every plant: "auto" (from the scenario: `options.pacing`), "max", a ratio
    )
    state_source: str = "estimate"
    router: bool = True
    router_connect: tuple[str, ...] = ()  # other routers our router meshes with (another host's stack)
    predictor: bool = True
    predictor_vehicles: str = "own"  # "own": this stack's vehicles; "all": every vehicle on the network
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
        if self.instance + self.vehicles > MAX_VEHICLE_ID:
            raise InvalidValue(
                "vehicles",
                f"instances {self.instance}..{self.instance + self.vehicles - 1} are vehicle ids "
                f"{self.instance + 1}..{self.instance + self.vehicles}, past {MAX_VEHICLE_ID} (the last "
                "MAVLink sysid)",
            )
        if self.predictor_vehicles not in PREDICTOR_VEHICLES:
            raise InvalidValue(
                "predictor_vehicles", f"must be 'own' or 'all', got {self.predictor_vehicles!r}"
            )
        check_speed(self.speed)
        if self.state_source not in tuple(StateSource):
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
        self._check_scale_out()

    def _check_scale_out(self) -> None:
        """The combinations of router options that cannot mean what they say (docs/scale-out.md)."""
        if self.router and self.zenoh.connect != ZenohOptions().connect:
            raise InvalidValue(
                "zenoh.connect",
                "the children connect to the stack's own router; to join another router give --no-router "
                "too, to mesh this stack's router with another give --router-connect",
            )
        if not self.router and self.router_connect:
            raise InvalidValue(
                "router_connect",
                "needs a router of its own: with --no-router the children connect to --zenoh-connect",
            )
        try:
            ZenohOptions(mode="router", connect=self.router_connect)
        except ValueError as exc:
            raise InvalidValue("router_connect", str(exc)) from None
        for endpoint in self.router_connect:
            if endpoint in self.router_endpoints:
                raise InvalidValue("router_connect", f"{endpoint!r} is where this stack's own router listens")

    @property
    def instances(self) -> tuple[int, ...]:
        return tuple(range(self.instance, self.instance + self.vehicles))

    def pacing(self) -> Pacing:
        """The plants' speed and why (each plant resolves ``auto`` from the same scenario file): loads
        the scenario, so a bad name is a ConfigError before any child starts."""
        from quav_sitl.contracts.params import load_scenario

        scenario = load_scenario(self.scenario)
        return pacing(self.speed, scenario=scenario.name, autostart=scenario.autostart)

    @property
    def predictor_serves(self) -> tuple[int, ...]:
        """The vehicle ids the predictor serves: this stack's (``own``), or () for every vehicle."""
        return tuple(vehicle_id(i) for i in self.instances) if self.predictor_vehicles == "own" else ()

    def gcs_urls(self, instance: int) -> tuple[str, ...]:
        """Vehicle ``instance``'s ground-station URLs: the shared ones, then its own 14540 + i (unless it
        is one of them: instance 10's is 14550, where it would send every message twice)."""
        if self.no_gcs:
            return ()
        shared = self.gcs or (f"udpout:127.0.0.1:{GCS_PORT}",)
        own = f"udpout:127.0.0.1:{GCS_INSTANCE_BASE_PORT + instance}"
        return shared if own in shared else (*shared, own)

    @property
    def router_endpoints(self) -> tuple[str, ...]:
        """Where our router listens: ``--zenoh-listen``, else the router's zenoh config file's own
        listen endpoints, else tcp/127.0.0.1:7447."""
        return self.zenoh.listen or self.zenoh_role_config.router_listen or (DEFAULT_ROUTER,)

    @property
    def connect_endpoints(self) -> tuple[str, ...]:
        """Where the children connect: our router, or (``--no-router``) ``--zenoh-connect``."""
        return self.router_endpoints if self.router else self.zenoh.connect


def plan(config: UpConfig) -> list[Child]:
    """The children of the stack, not started yet: `quav_sitl.tools.up_plan.plan`'s specs (router,
    plants, controllers, predictor; started router first, then the predictor, the plants and the
    controllers)."""
    return [Child.from_spec(spec) for spec in plan_specs(config)]


def status_table(config: UpConfig, children: Sequence[Child], *, speed: Pacing | None = None) -> str:
    """The table printed once the stack is ready: processes, then the URLs a user needs (and the
    plants' ``speed``, if given)."""
    return format_status_table(config, [c.status_row() for c in children], speed=speed)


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
    speed = config.pacing()
    _log.info("%s", speed)  # which speed the plants run at, and why
    children = plan(config)
    with stop_on_signals(stop, exit_deadline_s=STOP_GRACE_S + EXIT_DEADLINE_S) as stopping:
        try:
            return _supervise(config, children, stop=stopping, out=out, log_out=log_out, speed=speed)
        finally:
            stop_all(children)
            _log.info("stack stopped")


def _supervise(
    config: UpConfig,
    children: list[Child],
    *,
    stop: threading.Event,
    out: IO[str],
    log_out: IO[str],
    speed: Pacing | None = None,
) -> int:
    tokens = Tokens(config.connect_endpoints, config.zenoh.config_file)
    deadline = time.monotonic() + config.ready_timeout_s

    def preflight() -> str | None:
        return vehicles_taken(tokens, config, timeout_s=deadline - time.monotonic(), stop=stop)

    try:
        return _supervise_with(
            config, children, stop=stop, out=out, log_out=log_out, tokens=tokens, preflight=preflight,
            speed=speed,
        )  # fmt: skip
    finally:
        tokens.close()


def vehicles_taken(
    tokens: Tokens, config: UpConfig, *, timeout_s: float, stop: threading.Event
) -> str | None:
    """Why the stack must not start: `quav up`'s own session did not join the network within
    ``timeout_s``, or some of its vehicles' plants or controllers are already alive there (another stack
    flies the same instances); None if neither (or on ``stop``)."""
    if not tokens.wait_open(timeout_s=timeout_s, stop=stop):
        if stop.is_set():
            return None
        return (
            f"quav up's own zenoh session did not join {', '.join(config.connect_endpoints)} within "
            f"{config.ready_timeout_s:g} s (is a router listening there? a router with access control "
            "needs quav up's credentials too: --zenoh-config)"
        )
    return taken_message(tokens(), config)


def taken_message(alive: set[str], config: UpConfig) -> str | None:
    """The error for the liveliness keys ``alive`` that show this stack's vehicles already flying."""
    ours = {vehicle_id(i) for i in config.instances}
    taken: dict[int, list[str]] = {}
    for key in sorted(alive):
        parts = key.split("/")
        if len(parts) == 4 and parts[3] in _TAKEN_KINDS and parts[1].isdigit() and int(parts[1]) in ours:
            taken.setdefault(int(parts[1]), []).append(key)
    if not taken:
        return None
    many = len(taken) > 1
    keys = ", ".join(k for v in sorted(taken) for k in taken[v])
    return (
        f"vehicle{'s' if many else ''} {', '.join(map(str, sorted(taken)))} already "
        f"fl{'y' if many else 'ies'} on the zenoh network at {', '.join(config.connect_endpoints)} ({keys}): "
        "another stack has these instances; give this one others (--instance)"
    )


def _supervise_with(
    config: UpConfig,
    children: list[Child],
    *,
    stop: threading.Event,
    out: IO[str],
    log_out: IO[str],
    tokens: Callable[[], set[str]],
    preflight: Callable[[], str | None] | None = None,
    speed: Pacing | None = None,
) -> int:
    """`quav_sitl.tools.up_supervisor.supervise` with this config and this module's restart policy."""
    policy = RestartPolicy(config.restart, MAX_RESTARTS, RESTART_WINDOW_S, RESTART_BACKOFF_S)
    return supervise(
        children, policy=policy, ready_timeout_s=config.ready_timeout_s,
        status=lambda: status_table(config, children, speed=speed), stop=stop, out=out, log_out=log_out,
        tokens=tokens, preflight=preflight,
    )  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sup = argparse.SUPPRESS
    set_help(
        parser, "zenoh_listen",
        f"where the stack's router listens, and its children connect (repeatable; default: {DEFAULT_ROUTER})",
    )  # fmt: skip
    set_help(
        parser, "zenoh_connect",
        "with --no-router: the router the children connect to (repeatable)",
    )  # fmt: skip
    set_help(
        parser, "zenoh_config",
        "quav up's own zenoh config file, for its session that watches the controllers' liveliness "
        "tokens; the children's are --zenoh-role-config",
    )  # fmt: skip
    parser.add_argument("--scenario", default=sup, help="scenario every vehicle flies")
    parser.add_argument("--vehicles", type=int, metavar="N", default=sup, help="number of vehicles")
    parser.add_argument(
        "--speed", default=sup, type=speed_argument,
        help="every plant's: 'auto' (real time for a scenario that waits on the ground for a ground station "
        "or an external firmware, interactive and external; else max), 'max' (as fast as the lockstep "
        "goes) or a sim/wall ratio, e.g. 1.0 for real time",
    )  # fmt: skip
    parser.add_argument(
        "--state-source", choices=tuple(StateSource), default=sup, help="what the controllers fly on"
    )
    parser.add_argument(
        "--no-router", dest="router", action="store_false", default=sup,
        help="do not start a router; the children connect to --zenoh-connect",
    )  # fmt: skip
    parser.add_argument(
        "--router-connect", dest="router_connect", metavar="ENDPOINT", action="append", default=sup,
        help="mesh the stack's router with another zenoh router, e.g. another host's stack at "
        "tcp/10.0.0.2:7447 (repeatable; retried in the background)",
    )  # fmt: skip
    parser.add_argument(
        "--no-predictor", dest="predictor", action="store_false", default=sup, help="do not start a predictor"
    )
    parser.add_argument(
        "--predictor-vehicles", dest="predictor_vehicles", choices=PREDICTOR_VEHICLES, default=sup,
        help="what the predictor serves: this stack's vehicles (own: two stacks on one network never "
        "forecast a vehicle twice) or every vehicle on the network (all)",
    )  # fmt: skip
    parser.add_argument(
        "--ready-timeout", dest="ready_timeout_s", type=float, metavar="S", default=sup,
        help="wall-clock seconds for the whole stack to become ready",
    )  # fmt: skip
    parser.add_argument(
        "--gcs", metavar="URL", action="append", default=sup,
        help="a ground-station endpoint every vehicle shares; each vehicle also sends to "
        "udpout:127.0.0.1:14540+i (repeatable; default: udpout:127.0.0.1:14550)",
    )  # fmt: skip
    parser.add_argument(
        "--no-gcs", dest="no_gcs", action="store_true", default=sup, help="no ground-station link"
    )
    parser.add_argument(
        "--model", metavar="DIR", default=sup, help="the predictor's model (default: the packaged model)"
    )
    parser.add_argument(
        "--restart", choices=RESTART_POLICIES, default=sup,
        help="a part that dies: 'stop' stops the stack, 'always' restarts the part; 5 deaths of one part "
        "within 60 s stop the stack",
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
