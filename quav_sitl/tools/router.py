"""`quav router`: a local zenoh router that the stack's client sessions meet at (docs/design.md §6, §9).

Run it as `python -m quav_sitl.tools.router [--listen EP ...] [--connect EP ...] [--max-runtime S]`, or
call `main(RouterConfig())`.
It exits 0 on SIGINT/SIGTERM, on `stop`, or after `max_runtime_s`; 1 if it cannot listen.

Routers mesh: ``connect`` (``quav router --zenoh-connect EP``) names other routers this one links to
(in the background, retried while they are away), so that clients of either router meet clients of the
other: the stack spread over several hosts (docs/scale-out.md). A zenoh config file's own
``connect/endpoints`` do the same.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import zenoh

from quav_sitl.contracts.config import ConfigError
from quav_sitl.tools.options import build_config
from quav_sitl.tools.process import EXIT_DEADLINE_S, setup_logging, stop_on_signals
from quav_sitl.tools.zenoh_io import ZenohOptions, describe_zenoh_error, open_session

__all__ = ["RouterConfig", "RouterOptions", "add_arguments", "listen_endpoints_named", "main", "run"]

_log = logging.getLogger("quav_sitl.tools.router")  # also under python -m

_LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
_WAIT_SLICE_S = 0.2
_OS_ERROR_RE = re.compile(r"([A-Za-z][^\[\]:]*\(os error \d+\))")


@dataclass(frozen=True)
class RouterConfig:
    """Where the router listens and how long it may run; validated on construction."""

    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()  # other routers to mesh with
    config_file: str | None = None
    max_runtime_s: float | None = None
    log_level: str = "INFO"

    def __post_init__(self) -> None:
        if isinstance(self.listen, str):
            raise ValueError(f"router listen must be a sequence of endpoints, got the string {self.listen!r}")
        if isinstance(self.connect, str):
            raise ValueError(
                f"router connect must be a sequence of endpoints, got the string {self.connect!r}"
            )
        object.__setattr__(self, "listen", tuple(self.listen))
        object.__setattr__(self, "connect", tuple(self.connect))
        self.zenoh_options()  # validates the endpoints with ZenohOptions' messages
        for endpoint in self.connect:
            if endpoint in self.listen:
                raise ValueError(
                    f"router connect endpoint {endpoint!r} is one of its own listen endpoints (connect "
                    "names the other routers to mesh with)"
                )
        if not self.listen and self.config_file is None:
            raise ValueError("router needs at least one listen endpoint")
        if self.max_runtime_s is not None and not self.max_runtime_s > 0.0:
            raise ValueError(f"max_runtime_s must be positive or None, got {self.max_runtime_s!r}")
        if self.log_level.upper() not in _LOG_LEVELS:
            raise ValueError(f"log_level must be one of {', '.join(_LOG_LEVELS)}, got {self.log_level!r}")

    def zenoh_options(self) -> ZenohOptions:
        """The zenoh options of the router's session."""
        return ZenohOptions(
            mode="router", connect=self.connect, listen=self.listen, config_file=self.config_file
        )


def main(config: RouterConfig, *, stop: threading.Event | None = None) -> int:
    """Run the router until `stop` is set, SIGINT/SIGTERM arrives, or `max_runtime_s` passes."""
    setup_logging(config.log_level, name="quav.router")
    deadline = None if config.max_runtime_s is None else time.monotonic() + config.max_runtime_s
    with stop_on_signals(stop, exit_deadline_s=EXIT_DEADLINE_S) as stop:
        try:
            session = open_session(config.zenoh_options())
        except zenoh.ZError as exc:
            _log.error("cannot listen on %s: %s", _failed_endpoint(config.listen, exc), _reason(exc))
            return 1
        except ValueError as exc:
            _log.error("%s", exc)
            return 1
        with session:
            for endpoint in config.listen:
                _log.info("zenoh router listening on %s", endpoint)
            for endpoint in config.connect:
                _log.info(
                    "zenoh router meshing with the router at %s (connecting in the background)", endpoint
                )
            while not stop.is_set():
                if deadline is not None:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0.0:
                        _log.info("zenoh router reached max_runtime_s=%s", config.max_runtime_s)
                        break
                    stop.wait(min(_WAIT_SLICE_S, remaining))
                else:
                    stop.wait(_WAIT_SLICE_S)
        _log.info("zenoh router stopped")
    return 0


def _failed_endpoint(listen: tuple[str, ...], exc: BaseException) -> str:
    """The endpoint named in zenoh's error, else all of them."""
    message = str(exc)
    for endpoint in listen:
        if endpoint in message:
            return endpoint
    return ", ".join(listen) or "the configured endpoints"


def _reason(exc: BaseException) -> str:
    """The OS reason in a zenoh listen error (e.g. `Address already in use (os error 98)`)."""
    message = str(exc)
    match = _OS_ERROR_RE.search(message)
    if match:
        return match.group(1).strip()
    return describe_zenoh_error(exc)


@dataclass(frozen=True)
class RouterOptions:
    """The shape of `quav router`'s ``--config`` file and flags; only zenoh's listen and config apply, and
    ``connect`` (``--zenoh-connect``: the routers to mesh with; not zenoh's own ``connect``, whose
    default is a client's router)."""

    zenoh: ZenohOptions = field(
        default_factory=lambda: ZenohOptions(mode="router", connect=(), listen=RouterConfig.listen)
    )
    connect: tuple[str, ...] = ()
    max_runtime_s: float | None = None
    log_level: str = "INFO"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """`quav router`'s own options (the common ones, with ``--duration``/``--max-runtime`` in wall-clock
    seconds, are added by the dispatcher)."""
    parser.add_argument(
        "--zenoh-connect",
        dest="connect",
        metavar="ENDPOINT",
        action="append",
        default=argparse.SUPPRESS,
        help="another zenoh router to mesh with, e.g. tcp/10.0.0.2:7447 (repeatable; retried in the "
        "background while it is away)",
    )


def listen_endpoints_named(file: zenoh.Config) -> tuple[str, ...]:
    """The router listen endpoints a zenoh config names itself; () if it keeps zenoh's default (for a
    router ``tcp/[::]:7447``, every interface, which the stack never uses unasked: docs/design.md §9)."""
    named = file.get_json("listen/endpoints")
    if named == zenoh.Config().get_json("listen/endpoints"):
        return ()
    endpoints = json.loads(named)
    if isinstance(endpoints, dict):  # per mode: {router: [...], peer: [...]}
        endpoints = endpoints.get("router", [])
    return tuple(str(e) for e in endpoints)


def _file_sets_listen(config_file: str | None) -> bool:
    """True if the zenoh config file names its own router listen endpoints."""
    if config_file is None:
        return False
    try:
        return bool(listen_endpoints_named(zenoh.Config.from_file(config_file)))
    except (zenoh.ZError, OSError):
        return False  # the router reports the unreadable file when it opens its session


def run(args: argparse.Namespace) -> int:
    """`quav router`: listens on tcp/127.0.0.1:7447 unless --zenoh-listen, ``listen`` in the ``[zenoh]``
    table of --config, or the zenoh config file's own ``listen/endpoints`` say otherwise."""
    options = build_config(RouterOptions, args)
    listen = options.zenoh.listen
    if not listen and not _file_sets_listen(options.zenoh.config_file):
        listen = RouterConfig.listen  # a [zenoh] table without `listen` keeps the loopback default
    try:
        config = RouterConfig(
            listen=listen,
            connect=options.connect,
            config_file=options.zenoh.config_file,
            max_runtime_s=options.max_runtime_s,
            log_level=options.log_level,
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return main(config)


def _parse_args(argv: Sequence[str] | None) -> RouterConfig:
    parser = argparse.ArgumentParser(
        prog="python -m quav_sitl.tools.router", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--listen",
        action="append",
        metavar="EP",
        help="endpoint to listen on, repeatable (tcp/127.0.0.1:7447)",
    )
    parser.add_argument(
        "--connect", action="append", metavar="EP", help="another router to mesh with, repeatable"
    )
    parser.add_argument("--config-file", metavar="FILE", help="zenoh JSON5 config file, loaded first")
    parser.add_argument("--max-runtime", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument("--log-level", default="INFO", choices=_LOG_LEVELS)
    args = parser.parse_args(argv)
    listen = tuple(args.listen) if args.listen else RouterConfig.listen
    try:
        return RouterConfig(
            listen=listen,
            connect=tuple(args.connect or ()),
            config_file=args.config_file,
            max_runtime_s=args.max_runtime,
            log_level=args.log_level,
        )
    except ValueError as exc:
        parser.error(str(exc))
        raise  # unreachable: parser.error exits


if __name__ == "__main__":
    sys.exit(main(_parse_args(None)))
