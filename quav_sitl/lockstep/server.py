"""`quav plant`: one vehicle's plant served over PX4's simulator protocol on TCP 4560+i (docs/design.md §5).

The plant is the TCP server (TCP_NODELAY, address reuse, 127.0.0.1 unless told otherwise); the controller
connects as PX4 does. One controller at a time; one that disconnects can reconnect and resumes the same
run. Until a connection's first answer the vehicle is held and sim time runs on at real time (or
slower under ``--speed``), one held tick per tick of wall time (docs/design.md §5). After that a missing
answer is a stall: counted and logged, never integrated through. Truth goes to zenoh ``quav/{v}/truth``
and, with ``--record``, to a CSV file, at the scenario's telemetry rate in sim time.
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from quav_sitl.contracts import schema
from quav_sitl.contracts.config import InvalidValue
from quav_sitl.contracts.params import load_setup
from quav_sitl.contracts.recording import CsvRecordingWriter
from quav_sitl.lockstep import codec, tick_profile
from quav_sitl.lockstep.core import SimulatorCore
from quav_sitl.lockstep.wait import DEFAULT_SPIN_US, SpinReceiver
from quav_sitl.tools.options import (
    build_config,
    check_speed,
    checked_home_option,
    pacing,
    plant_home,
    plant_port,
    speed_argument,
    vehicle_id,
    with_environment_home,
)
from quav_sitl.tools.zenoh_io import ZenohOptions

_POLL_S = 0.05


@dataclass(frozen=True)
class PlantConfig:
    scenario: str = "sitl-time-varying"
    instance: int = 0
    host: str = "127.0.0.1"
    port: int | None = None  # default 4560 + instance
    # "LAT,LON,ALT" (degrees, degrees, m AMSL); default: PX4_HOME_LAT/LON/ALT (`quav plant` only), else
    # Zürich moved 5 m·i east for instance i (`home_for_instance`). A given home is used as is.
    home: str | None = None
    # "auto" (real time for a scenario that does not autostart, else max: `options.pacing`), "max", or
    # the ratio of sim time to wall time (1.0 = real time)
    speed: float | str = "auto"
    duration_s: float | None = None  # default: the scenario's
    repeat: int = 1  # runs to fly before exiting; 0 = forever
    seed: int | None = None  # default: the scenario's
    record: str | None = None  # CSV file of the truth
    publish_truth: bool = True
    stall_log_s: float = 1.0  # wall time without an answer before a stall is logged
    spin_us: int = DEFAULT_SPIN_US  # poll the socket this long before a blocking recv (`lockstep.wait`)
    max_runtime_s: float | None = None  # wall-time bound (tests)
    log_level: str = "INFO"
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    scenario_overrides: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_speed(self.speed)
        if self.repeat < 0:
            raise InvalidValue("repeat", f"must be >= 0, got {self.repeat}")
        if self.instance < 0:
            raise InvalidValue("instance", f"must be >= 0, got {self.instance}")
        if self.spin_us < 0:
            raise InvalidValue("spin_us", f"must be >= 0, got {self.spin_us}")
        checked_home_option(self.home)

    @property
    def tcp_port(self) -> int:
        return plant_port(self.instance, self.port)

    @property
    def vehicle_id(self) -> int:
        return vehicle_id(self.instance)


class _TruthSink:
    """Publishes and records truth at the telemetry rate."""

    def __init__(self, core: SimulatorCore, config: PlantConfig, session: Any) -> None:
        rates = core.setup.scenario.rates
        self.every = rates.control_hz // rates.telemetry_hz
        self.core = core
        self.vehicle = config.vehicle_id
        self.publisher = None
        if session is not None:
            from quav_sitl.tools import zenoh_io

            self.publisher = zenoh_io.declare_publisher(session, zenoh_io.truth_key(self.vehicle))
        self.writer: CsvRecordingWriter | None = None
        self.record_path = config.record
        self.writer_run = -1

    @property
    def wanted(self) -> bool:
        """Whether anyone takes the truth (zenoh or a recording): if not, none is built."""
        return self.publisher is not None or self.record_path is not None

    def maybe_emit(self) -> None:
        core = self.core
        if core.plant.tick % self.every or not self.wanted:
            return
        t = core.truth()
        record = schema.Truth(
            vehicle=self.vehicle, run_id=core.run_id, t_s=t.t_us / 1e6, t_us=t.t_us, pos_enu_m=t.pos_enu_m,
            vel_enu_mps=t.vel_enu_mps, euler_rad=t.euler_rad, mass_kg=t.mass_kg, d_f_n=t.d_f_n,
            d_tau_nm=t.d_tau_nm,
        )  # fmt: skip
        if self.publisher is not None:
            self.publisher.put(schema.encode(record))
        if self.record_path is not None:
            if self.writer_run != core.run_id:
                self._open_writer()
            assert self.writer is not None
            self.writer.write_row(schema.flatten(record))

    def _open_writer(self) -> None:
        if self.writer is not None:
            self.writer.close()
        path = Path(self.record_path)
        if self.core.runs > 1:
            path = path.with_name(f"{path.stem}-run{self.core.run_id}{path.suffix}")
        metadata = {"vehicle": self.vehicle, "run_id": self.core.run_id, "writer": "quav plant",
                    "scenario": self.core.setup.scenario.name}  # fmt: skip
        self.writer = CsvRecordingWriter(path, schema.columns(schema.Truth), metadata=metadata)
        self.writer_run = self.core.run_id

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


_REJECTIONS = ("bad_data", "unknown", "stale_answers", "invalid_controls", "ignored_messages")


def _log_new_rejections(log: logging.Logger, counts: Counter[str], logged: set[str]) -> None:
    """Log each kind of rejected input once (later ones are only counted: no log floods)."""
    for kind in _REJECTIONS:
        if counts.get(kind) and kind not in logged:
            logged.add(kind)
            log.warning("rejected input from the controller: %s (further ones are only counted)", kind)


def _load_kernels(log: logging.Logger, build: Callable[[], SimulatorCore]) -> SimulatorCore:
    """``build()``, which loads the plant's numba kernels from their cache or compiles them (a first
    start: several seconds), with a log line before and after: before the plant says it listens."""
    from quav_sitl.physics import backend

    if backend.resolve()[1] is None:
        log.info(
            "plant's physics: the pure-Python reference (%s=%s)", backend.ENV, os.environ.get(backend.ENV)
        )
    return backend.load_kernels_logged(log, build)


def _listen(host: str, port: int) -> socket.socket:
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind((host, port))
    server.listen(1)
    server.settimeout(_POLL_S)
    return server


def serve(config: PlantConfig, *, stop: threading.Event, session: Any = None) -> int:
    """The lockstep loop. Returns 0 when the runs are flown or ``stop`` is set, 1 if it cannot listen."""
    log = logging.getLogger("quav.plant")
    overrides = dict(config.scenario_overrides)
    if config.duration_s is not None:
        overrides["duration_s"] = config.duration_s
    setup = load_setup(config.scenario, overrides=overrides)
    home = plant_home(config.instance, config.home)
    core = _load_kernels(
        log, lambda: SimulatorCore(setup, vehicle_id=config.vehicle_id, seed=config.seed, home=home)
    )
    parser = codec.Parser.create()
    if config.record is not None and Path(config.record).exists():  # never overwrite, never a traceback
        log.error("cannot record to %s: the file exists (remove it or name another)", config.record)
        return 1
    try:
        server = _listen(config.host, config.tcp_port)
    except OSError as exc:
        log.error("cannot listen on tcp %s:%d: %s", config.host, config.tcp_port, exc.strerror or exc)
        return 1
    sink = _TruthSink(core, config, session)
    prof = core.profile = tick_profile.from_environment(os.environ)
    paced = pacing(config.speed, scenario=setup.scenario.name, autostart=setup.scenario.autostart)
    log.info("%s", paced)  # which speed and why, before the readiness line
    log.info(
        "plant listening on tcp %s:%d (vehicle %d, scenario %s, run %d, home %.7f, %.7f, %.2f m)",
        config.host, config.tcp_port, config.vehicle_id, setup.scenario.name, core.run_id,
        home.lat_deg, home.lon_deg, home.alt_m,
    )  # fmt: skip
    speed = paced.ratio
    # the hold runs at real time, or slower under --speed: one held tick per period of wall time
    hold_period_s = core.tick_us / 1e6 / min(1.0, speed if speed is not None else 1.0)
    next_hold = 0.0
    hold_logged = False
    started = time.monotonic()
    wall0, sim0 = started, 0.0
    client: socket.socket | None = None
    receiver: SpinReceiver | None = None
    waiting_since = time.monotonic()
    stall_logged = False
    stalls = 0
    logged_kinds: set[str] = set()
    seen_kinds = (0, 0)
    sink.maybe_emit()
    ticks, first_answer = 0, time.monotonic()
    try:
        while not stop.is_set():
            if config.max_runtime_s is not None and time.monotonic() - started > config.max_runtime_s:
                log.info("max_runtime_s reached")
                break
            if client is None:
                try:
                    client, peer = server.accept()
                except TimeoutError:
                    continue
                client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                client.settimeout(_POLL_S)
                receiver = SpinReceiver(client, spin_us=config.spin_us if speed is None else 0)
                core.counters["connections"] += 1
                parser = codec.Parser.create(rejected=parser.rejected)  # no half frame from the last link
                log.info(
                    "controller connected from %s:%d; holding the vehicle at t=%.3f s until it answers",
                    *peer, core.t_us / 1e6,
                )  # fmt: skip
                try:
                    client.sendall(core.greeting())
                except OSError:
                    client.close()
                    client = None
                waiting_since, stall_logged, hold_logged = time.monotonic(), False, False
                next_hold = time.monotonic() + hold_period_s
                continue
            if core.holding:
                now = time.monotonic()
                if now >= next_hold:
                    next_hold = max(next_hold + hold_period_s, now)
                    if not hold_logged and now - waiting_since > config.stall_log_s:
                        hold_logged = True
                        log.info("holding the vehicle: no answer from the controller yet (%d held ticks)",
                                 core.hold_ticks)  # fmt: skip
                    try:
                        client.sendall(core.hold_tick())
                    except OSError:
                        client.close()
                        client = None
                        continue
                client.settimeout(max(1e-4, next_hold - time.monotonic()))
            prof.lap("loop")
            try:
                assert receiver is not None
                data = receiver.recv()
            except TimeoutError:
                if core.holding:
                    continue
                waited = time.monotonic() - waiting_since
                if waited > config.stall_log_s and not stall_logged:
                    stalls += 1
                    stall_logged = True
                    log.warning("lockstep stall: no answer to t=%.3f s for %.1f s", core.t_us / 1e6, waited)
                continue
            except OSError:
                data = b""
            if not data:
                log.info(
                    "controller disconnected; waiting for a controller to resume t=%.3f s", core.t_us / 1e6
                )
                client.close()
                client = None
                continue
            prof.lap("wait")
            out = b""
            was_holding = core.holding
            messages = parser.feed(data)
            prof.lap("parse")
            emit_due = False  # the tick just integrated: its truth goes out after the answer is sent
            for msg in messages:
                before = core.answered
                reply = core.handle(msg)
                if core.answered != before:
                    emit_due = True
                    if not ticks:
                        first_answer = time.monotonic()
                    ticks += 1
                if core.run_over:
                    if emit_due:
                        sink.maybe_emit()  # the run's last tick, before a new run resets the plant
                        emit_due = False
                    if config.repeat and core.runs >= config.repeat:
                        log.info("run %d flown (%.1f s of sim time)", core.run_id, core.plant.t_s)
                        stop.set()
                        break
                    core.start_run()
                    sink.maybe_emit()
                    log.info("new run %d", core.run_id)
                    wall0, sim0 = time.monotonic(), 0.0
                    reply = core.announce()
                    next_hold = time.monotonic() + hold_period_s
                if reply:
                    out += reply
                    waiting_since, stall_logged = time.monotonic(), False
            if was_holding and not core.holding:
                if not ticks:
                    prof.restart()  # the profile covers the flight, not the wait before it
                client.settimeout(_POLL_S)
                wall0, sim0 = time.monotonic(), core.plant.t_s
                log.info("the controller answered after %d held ticks: flying from t=%.3f s",
                         core.hold_ticks, core.t_us / 1e6)  # fmt: skip
            kinds = (len(core.counters), len(parser.rejected))  # a new kind of rejection adds a key
            if kinds != seen_kinds:
                seen_kinds = kinds
                _log_new_rejections(log, core.counters + parser.rejected, logged_kinds)
            if out:
                if speed is not None:
                    target = wall0 + (core.plant.t_s - sim0) / speed
                    delay = target - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    elif delay < -0.25:  # fell behind (a stall): re-base rather than sprint
                        wall0, sim0 = time.monotonic(), core.plant.t_s
                    prof.lap("pace")
                try:
                    client.sendall(out)
                except OSError:
                    client.close()
                    client = None
                prof.lap("send")
            if emit_due:  # off the critical path: the controller is busy with the tick just sent
                sink.maybe_emit()
                prof.lap("truth")
    finally:
        if client is not None:
            client.close()
        server.close()
        sink.close()
        if ticks:
            wall = time.monotonic() - first_answer
            log.info(
                "flew %d ticks in %.3f s of wall time (%.0f ticks/s)", ticks, wall, ticks / max(wall, 1e-9)
            )
        if prof.enabled:
            log.info("tick profile: %s", prof.summary())
        counts = Counter(core.counters) + Counter(parser.rejected)
        counts["stalls"] = stalls
        log.info(
            "plant stopped at t=%.3f s of run %d; counters %s", core.plant.t_s, core.run_id, dict(counts)
        )
    return 0


def main(config: PlantConfig, *, stop: threading.Event | None = None) -> int:
    """`quav plant`: serve until the runs are flown, SIGINT/SIGTERM, or ``stop``."""
    from quav_sitl.tools.process import EXIT_DEADLINE_S, setup_logging, stop_on_signals

    setup_logging(config.log_level, name="quav.plant")
    with stop_on_signals(stop, exit_deadline_s=EXIT_DEADLINE_S) as stopping:
        if not config.publish_truth:
            return serve(config, stop=stopping)
        from quav_sitl.tools import zenoh_io

        with zenoh_io.alive_session(config.zenoh, zenoh_io.alive_key(config.vehicle_id, "plant")) as session:
            return serve(config, stop=stopping, session=session)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sup = argparse.SUPPRESS
    parser.add_argument("--scenario", default=sup, help="scenario name or TOML path")
    parser.add_argument("--host", default=sup, help="address to listen on")
    parser.add_argument("--port", type=int, default=sup, help="TCP port (default: 4560 + instance)")
    parser.add_argument(
        "--home",
        metavar="LAT,LON,ALT",
        default=sup,
        help="the vehicle's home: degrees, degrees, metres AMSL; write --home=LAT,... for a southern "
        "latitude (default: PX4_HOME_LAT/LON/ALT if set, else PX4's Zürich, 5 m east per instance)",
    )
    parser.add_argument(
        "--speed",
        default=sup,
        type=speed_argument,
        help="'auto' (real time for a scenario that waits on the ground for a ground station or an external "
        "firmware, interactive and external; else max), 'max' (as fast as the controller answers) or a "
        "sim/wall ratio, e.g. 1.0 for real time",
    )
    parser.add_argument("--repeat", type=int, default=sup, help="runs to fly before exiting, 0 for ever")
    parser.add_argument(
        "--spin-us", type=int, metavar="US", default=sup,
        help="at --speed max, poll the controller's socket this many µs before blocking, 0 to always "
        "block: faster lockstep for one CPU's worth of polling",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=sup, help="the run's seed (default: the scenario's)")
    parser.add_argument("--record", metavar="FILE.csv", default=sup, help="record the truth to a CSV file")
    parser.add_argument(
        "--no-truth",
        dest="publish_truth",
        action="store_false",
        default=sup,
        help="do not publish truth on zenoh",
    )


def run(args: argparse.Namespace) -> int:
    return main(with_environment_home(build_config(PlantConfig, args), os.environ))
