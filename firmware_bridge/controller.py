"""`quav controller` (`python -m firmware_bridge`): the flight firmware as a process (docs/design.md §5).

It connects to the plant on TCP 4560+i as PX4 does (a client, retrying with back-off), sends HEARTBEAT at
start and at 1 Hz of wall time, and answers every HIL_SENSOR with exactly one HIL_ACTUATOR_CONTROLS
(the per-tick logic is `FlightSoftware`; the socket loop is `firmware_bridge.lockstep.link`). When the plant
goes away it waits and reconnects; a reset bit
re-initialises it. Telemetry goes to zenoh ``quav/{v}/telemetry`` (never blocking: DROP) and, with
``--record``, to a CSV file.

The ground-station link (`firmware_bridge.gcs.station`) runs in the same loop, between ticks: every
`link.GCS_PERIOD_S` of wall time, and while the controller waits for the plant. Its endpoints are the
``--gcs`` URLs (default ``udpout:127.0.0.1:14550`` and ``udpout:127.0.0.1:14540+i``); predictor alerts
on ``quav/{v}/alerts`` reach it as STATUSTEXT.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_bridge.lockstep import link
from quav_sitl.contracts import schema
from quav_sitl.contracts.config import InvalidValue
from quav_sitl.contracts.params import StateSource, load_setup
from quav_sitl.contracts.recording import CsvRecordingWriter
from quav_sitl.lockstep import codec, tick_profile
from quav_sitl.lockstep.wait import DEFAULT_SPIN_US
from quav_sitl.physics.backend import how_loaded
from quav_sitl.tools.options import (
    GCS_INSTANCE_BASE_PORT,
    GCS_PORT,
    build_config,
    checked_home_option,
    plant_home,
    plant_port,
    vehicle_id,
    with_environment_home,
)
from quav_sitl.tools.zenoh_io import ZenohOptions


@dataclass(frozen=True)
class ControllerConfig:
    scenario: str = "sitl-time-varying"
    instance: int = 0
    host: str = "127.0.0.1"
    port: int | None = None  # the plant's port; default 4560 + instance
    controller: str = "smc"  # smc, pid, se3 or package.module:Class
    # the scenario's home, "LAT,LON,ALT" (the plant's --home; default PX4_HOME_LAT/LON/ALT, else Zürich
    # moved 5 m·i east); the firmware's origin is its first fix, the references are anchored here
    home: str | None = None
    anchor: str | None = None  # "home" or "start" (None: the scenario's reference.anchor, else "home")
    state_source: str = "estimate"  # estimate (from HIL_SENSOR/HIL_GPS) or truth (from ODOMETRY)
    duration_s: float | None = None  # stop once sim time reaches this
    record: str | None = None  # CSV file of the telemetry
    publish_telemetry: bool = True
    gcs: tuple[str, ...] = ()  # ground-station URLs; () = the defaults (udpout 14550 and 14540 + instance)
    no_gcs: bool = False  # no ground-station link at all
    signing_key: str | None = None  # a file with the 32-byte MAVLink 2 signing key
    tlog: str | None = None  # write the ground-station traffic to this tlog file
    max_runtime_s: float | None = None  # wall-time bound (tests)
    spin_us: int = DEFAULT_SPIN_US  # poll the plant's socket this long before a blocking recv
    log_level: str = "INFO"
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    scenario_overrides: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.spin_us < 0:
            raise InvalidValue("spin_us", f"must be >= 0, got {self.spin_us}")
        if self.state_source not in tuple(StateSource):
            raise InvalidValue("state_source", f"must be 'estimate' or 'truth', got {self.state_source!r}")
        checked_home_option(self.home)
        if self.anchor not in (None, "home", "start"):
            raise InvalidValue("anchor", f"must be 'home' or 'start', got {self.anchor!r}")
        if self.instance < 0:
            raise InvalidValue("instance", f"must be >= 0, got {self.instance}")
        from quav_sitl.contracts.urls import Url, UrlError

        for url in self.gcs:
            try:
                Url.parse(url)
            except UrlError as exc:
                raise InvalidValue("gcs", str(exc)) from None

    @property
    def gcs_urls(self) -> tuple[str, ...]:
        if self.no_gcs:
            return ()
        if self.gcs:
            return self.gcs
        return (f"udpout:127.0.0.1:{GCS_PORT}", f"udpout:127.0.0.1:{GCS_INSTANCE_BASE_PORT + self.instance}")

    @property
    def tcp_port(self) -> int:
        return plant_port(self.instance, self.port)

    @property
    def vehicle_id(self) -> int:
        return vehicle_id(self.instance)


class _TelemetrySink:
    """Telemetry to zenoh (never blocking) and, with ``--record``, to a CSV file per run."""

    def __init__(self, config: ControllerConfig, session: Any) -> None:
        self.publisher = None
        if session is not None:
            from quav_sitl.tools import zenoh_io

            self.publisher = zenoh_io.declare_publisher(session, zenoh_io.telemetry_key(config.vehicle_id))
        self.path = config.record
        self.writer: CsvRecordingWriter | None = None
        self.writer_run: int | None = None
        self.dropped = 0

    def emit(self, samples: list[schema.Telemetry]) -> None:
        for sample in samples:
            if self.publisher is not None and not self.publisher.put(schema.encode(sample)):
                self.dropped += 1
            if self.path is not None:
                if self.writer_run != sample.run_id:
                    self._open(sample)
                assert self.writer is not None
                self.writer.write_row(schema.flatten(sample))

    def _open(self, sample: schema.Telemetry) -> None:
        path = Path(self.path)
        if self.writer is not None:
            self.writer.close()
            path = path.with_name(f"{path.stem}-run{sample.run_id}{path.suffix}")
        metadata = {"vehicle": sample.vehicle, "run_id": sample.run_id, "writer": "quav controller"}
        self.writer = CsvRecordingWriter(path, schema.columns(schema.Telemetry), metadata=metadata)
        self.writer_run = sample.run_id

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _ground_station(config: ControllerConfig, firmware: Any, session: Any, log: logging.Logger) -> Any:
    urls = config.gcs_urls
    if not urls:
        return None
    from firmware_bridge.gcs.link import read_signing_key
    from firmware_bridge.gcs.station import GroundStation

    key = read_signing_key(config.signing_key) if config.signing_key is not None else None
    channel = None
    if session is not None:
        from quav_sitl.tools import zenoh_io

        channel = zenoh_io.declare_subscriber_channel(
            session, zenoh_io.alerts_key(config.vehicle_id), capacity=256
        )
    station = GroundStation(firmware, urls, signing_key=key, tlog=config.tlog, alert_channel=channel)
    log.info(
        "ground station on %s%s%s", ", ".join(urls), "; signing on" if key is not None else "",
        f"; tlog {config.tlog}" if config.tlog else "",
    )  # fmt: skip
    return station


def fly(config: ControllerConfig, *, stop: threading.Event, session: Any = None) -> int:
    """Connect, fly, reconnect: until ``stop``, ``duration_s`` of sim time, or ``max_runtime_s``."""
    from firmware_bridge.flight import FlightSoftware

    log = logging.getLogger("quav.controller")
    if config.record is not None and Path(config.record).exists():  # never overwrite, never a traceback
        log.error("cannot record to %s: the file exists (remove it or name another)", config.record)
        return 1
    setup = load_setup(config.scenario, overrides=config.scenario_overrides)
    firmware = FlightSoftware(
        setup,
        controller=config.controller,
        state_source=config.state_source,
        vehicle_id=config.vehicle_id,
        telemetry=config.publish_telemetry or config.record is not None,
        home=plant_home(config.instance, config.home),
        anchor=config.anchor,
        profile=tick_profile.from_environment(os.environ),
    )
    sink = _TelemetrySink(config, session)
    station = _ground_station(config, firmware, session, log)
    started = time.monotonic()
    if config.max_runtime_s is not None:
        timer = threading.Timer(config.max_runtime_s, stop.set)
        timer.daemon = True
        timer.start()
    try:
        while not stop.is_set():
            sock = link.connect(config.host, config.tcp_port, stop, log, station)
            if sock is None:
                break
            log.info("connected to the plant on tcp %s:%d", config.host, config.tcp_port)
            parser = codec.Parser.create()
            try:
                link.serve_connection(
                    sock,
                    firmware,
                    parser,
                    sink,
                    duration_s=config.duration_s,
                    stop=stop,
                    log=log,
                    station=station,
                    spin_us=config.spin_us,
                )
            finally:
                sock.close()
            for kind, count in parser.rejected.items():
                log.warning("rejected %d %s frames from the plant", count, kind)
    finally:
        sink.close()
        if station is not None:
            station.close()
            log.info("ground station: %s; links %s", dict(station.counters), dict(station.links.counters))
        if firmware.profile.enabled:
            log.info("tick profile: %s", firmware.profile.summary())
        log.info(
            "controller stopped after %.1f s wall; counters %s; telemetry dropped %d",
            time.monotonic() - started, dict(firmware.counters), sink.dropped,
        )  # fmt: skip
    return 0


def compile_kernels(log: logging.Logger) -> str:
    """Compile the controllers' kernels (or load them from numba's cache) and log how long it took:
    before the process says it is alive or connects to the plant, never inside a control tick."""
    from firmware_bridge.control import compiled

    if compiled.is_compiled():  # the reference (QUAV_PHYSICS=reference, no numba) or already built
        state = compiled.ensure_compiled()
        log.info("controller's kernels: %s", state)
        return state
    log.info("loading the controller's kernels (a first start compiles them: a few seconds)")
    started = time.monotonic()
    state = compiled.ensure_compiled()
    how = state if compiled.dispatcher is None else how_loaded(compiled.dispatcher, compiled.allocation)
    log.info("controller's kernels ready in %.2f s (%s)", time.monotonic() - started, how)
    return state


def main(config: ControllerConfig, *, stop: threading.Event | None = None) -> int:
    """`quav controller`: fly until SIGINT/SIGTERM, ``stop``, or a bound in the config. The kernels are
    compiled first (`compile_kernels`), before the liveliness token and the plant's connection."""
    from quav_sitl.tools.process import EXIT_DEADLINE_S, setup_logging, stop_on_signals

    setup_logging(config.log_level, name="quav.controller")
    with stop_on_signals(stop, exit_deadline_s=EXIT_DEADLINE_S) as stopping:
        compile_kernels(logging.getLogger("quav.controller"))
        if not config.publish_telemetry:
            return fly(config, stop=stopping)
        from quav_sitl.tools import zenoh_io

        key = zenoh_io.alive_key(config.vehicle_id, "controller")
        with zenoh_io.alive_session(config.zenoh, key) as session:
            return fly(config, stop=stopping, session=session)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sup = argparse.SUPPRESS
    parser.add_argument("--scenario", default=sup, help="scenario name or TOML path")
    parser.add_argument("--host", default=sup, help="the plant's address")
    parser.add_argument(
        "--port", type=int, default=sup, help="the plant's TCP port (default: 4560 + instance)"
    )
    parser.add_argument(
        "--home", metavar="LAT,LON,ALT", default=sup,
        help="the scenario's home, as the plant's --home; the firmware's origin is the first GPS fix "
        "(default: PX4_HOME_LAT/LON/ALT if set, else PX4's Zürich, 5 m east per instance)",
    )  # fmt: skip
    parser.add_argument(
        "--anchor", choices=("home", "start"), default=sup,
        help="where the scenario's references are: at its home, or at the start point (for a simulator "
        "whose home is unknown; default: the scenario's reference.anchor, else home)",
    )  # fmt: skip
    parser.add_argument("--controller", default=sup, help="smc, pid, se3 or package.module:Class")
    parser.add_argument(
        "--state-source",
        choices=tuple(StateSource),
        default=sup,
        help="what the controller flies on",
    )
    parser.add_argument(
        "--record", metavar="FILE.csv", default=sup, help="record the telemetry to a CSV file"
    )
    parser.add_argument(
        "--no-telemetry", dest="publish_telemetry", action="store_false", default=sup,
        help="do not publish telemetry on zenoh",
    )  # fmt: skip
    parser.add_argument(
        "--gcs", metavar="URL", action="append", default=sup,
        help="a ground-station endpoint, e.g. udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, "
        "tcpin:HOST:PORT (repeatable; default: udpout:127.0.0.1:14550 and udpout:127.0.0.1:14540+instance)",
    )  # fmt: skip
    parser.add_argument(
        "--no-gcs", dest="no_gcs", action="store_true", default=sup, help="no ground-station link"
    )
    parser.add_argument(
        "--signing-key", metavar="FILE", default=sup,
        help="MAVLink 2 signing: a file with the 32-byte key (raw or 64 hex digits); "
        "unsigned commands are refused",
    )  # fmt: skip
    parser.add_argument(
        "--tlog", metavar="FILE.tlog", default=sup, help="write the ground-station traffic to a tlog file"
    )
    parser.add_argument(
        "--spin-us", type=int, metavar="US", default=sup,
        help="poll the plant's socket this many µs before blocking, 0 to always block; skipped while the "
        "plant answers slower, as at --speed 1.0",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    return main(with_environment_home(build_config(ControllerConfig, args), os.environ))
