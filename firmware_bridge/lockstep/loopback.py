"""The in-process SITL run: plant and firmware joined by a loopback MAVLink link without sockets.

`fly_loopback` drives the plant's `SimulatorCore` and the firmware's `FlightSoftware` exactly as the two
processes drive them over TCP — every message is encoded to MAVLink bytes, parsed, and handled in stream
order — so a `realistic` in-process run and a SITL run of the same scenario and seed are the same
flight, bit for bit (docs/design.md §5). It is also much faster: no sockets, no second process.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from firmware_bridge.flight import FlightSoftware
from quav_sitl.contracts import schema
from quav_sitl.contracts.params import Setup
from quav_sitl.lockstep import codec
from quav_sitl.lockstep.core import SimulatorCore


@dataclass
class LoopbackRun:
    """A loopback run: truth and telemetry at the telemetry rate, and what the link counted."""

    truth: dict[str, np.ndarray]
    telemetry: list[schema.Telemetry]
    run_id: int
    ticks: int
    wall_s: float
    counters: dict[str, int] = field(default_factory=dict)

    @property
    def ticks_per_s(self) -> float:
        return self.ticks / self.wall_s if self.wall_s > 0 else float("inf")


def drive(
    core: SimulatorCore,
    firmware: FlightSoftware,
    on_tick: Callable[[Any], bool | None],
    *,
    truth_every: int = 0,
) -> Counter[str]:
    """Exchange bytes between plant and firmware, in stream order, until the run is over.

    ``on_tick(truth)`` is called after every integrated tick; ``truth`` is the plant's truth at the
    tick just answered (taken before integrating) on every ``truth_every``-th tick, else None (it costs
    ~30 µs). Returning True stops the run. Returns what the two parsers rejected.
    """
    to_plant, to_firmware = codec.Parser.create(), codec.Parser.create()
    downstream = core.greeting()  # as on a TCP connection: the plant greets, the firmware says hello
    upstream = firmware.on_connect()
    while True:
        for msg in to_firmware.feed(downstream):
            upstream += firmware.handle(msg)
        downstream = b""
        stop = False
        for msg in to_plant.feed(upstream):
            before = core.answered
            due = (
                truth_every
                and before % truth_every == 0
                and msg.get_msgId() == codec.MSG_HIL_ACTUATOR_CONTROLS
            )
            truth = core.truth() if due else None
            downstream += core.handle(msg)
            if core.answered != before:
                stop = bool(on_tick(truth)) or stop
        upstream = b""
        if stop or core.run_over or not downstream:
            return to_plant.rejected + to_firmware.rejected


def fly_loopback(
    setup: Setup,
    *,
    controller: str = "smc",
    state_source: str = "estimate",
    seed: int | None = None,
    run_id: int | None = None,
    vehicle_id: int = 1,
) -> LoopbackRun:
    """Fly ``setup`` (a realistic scenario) through the loopback link until its duration."""
    core = SimulatorCore(setup, vehicle_id=vehicle_id, seed=seed)
    if run_id is not None:
        core.start_run(run_id=run_id)  # same state as a fresh core, with a chosen id
    firmware = FlightSoftware(setup, controller=controller, state_source=state_source, vehicle_id=vehicle_id)
    rates = setup.scenario.rates
    every = rates.control_hz // rates.telemetry_hz
    rows: list[tuple[Any, ...]] = []

    def sample_truth(_: Any = None) -> None:
        if core.plant.tick % every == 0:
            t = core.truth()
            rows.append((t.t_us, t.pos_enu_m, t.vel_enu_mps, t.euler_rad, t.mass_kg, t.d_f_n, t.d_tau_nm))

    wall0 = time.perf_counter()
    sample_truth()
    rejected = drive(core, firmware, sample_truth)
    ticks = core.answered
    wall = time.perf_counter() - wall0
    names = ("t_us", "pos_enu_m", "vel_enu_mps", "euler_rad", "mass_kg", "d_f_n", "d_tau_nm")
    truth = {name: np.array([row[i] for row in rows]) for i, name in enumerate(names)}
    truth["t_s"] = truth["t_us"] / 1e6
    counters = dict(core.counters + rejected + firmware.counters)
    return LoopbackRun(
        truth=truth,
        telemetry=firmware.take_telemetry(),
        run_id=core.run_id,
        ticks=ticks,
        wall_s=wall,
        counters=counters,
    )
