"""The in-process SITL run: plant and firmware joined by a loopback MAVLink link without sockets.

`fly_loopback` drives the plant's `SimulatorCore` and the firmware's `FlightSoftware` exactly as the two
processes drive them over TCP — every message is encoded to MAVLink bytes, parsed, and handled in stream
order — so a `realistic` in-process run and a SITL run of the same scenario and seed are the same
flight, bit for bit (DESIGN.md §5). It is also much faster: no sockets, no second process.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from firmware_bridge.flight import FlightSoftware
from quav_sitl import schema
from quav_sitl.params import Setup
from quav_sitl.sitl import codec
from quav_sitl.sitl.core import SimulatorCore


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


def run_realistic(
    setup: Setup,
    *,
    controller: str = "smc",
    state_source: str = "estimate",
    duration_s: float | None = None,
    record_every: int = 1,
) -> Any:
    """`quav simulate` in realistic mode: the loopback run, recorded as a `SimResult`.

    One row every ``record_every`` control ticks, with what the firmware saw and commanded at that tick
    and the plant's truth at the same instant.
    """
    from firmware_bridge.simulate import RunStatus, SimResult

    sc = setup.scenario
    if duration_s is not None:
        from dataclasses import replace

        setup = replace(setup, scenario=replace(sc, duration_s=duration_s))
        sc = setup.scenario
    core = SimulatorCore(setup, vehicle_id=1)
    firmware = FlightSoftware(setup, controller=controller, state_source=state_source, telemetry=False)
    rows: list[tuple[Any, ...]] = []
    sat = {"controller": 0, "allocation": 0, "yaw": 0}
    status = RunStatus.COMPLETED

    def record(truth: Any) -> bool:
        nonlocal status
        cmd, alloc = firmware.last_command, firmware.last_allocation
        sat["controller"] += cmd.thrust_saturated
        sat["allocation"] += alloc.thrust_saturated or alloc.roll_pitch_saturated
        sat["yaw"] += alloc.yaw_saturated
        if truth is not None:
            rows.append(_row(truth.t_us, firmware, truth))
        pos = core.plant.state.pos_enu_m
        if not all(abs(v) < 1e6 for v in pos):  # also catches NaN
            status = RunStatus.DIVERGED
            return True
        return False

    wall0 = time.perf_counter()
    drive(core, firmware, record, truth_every=record_every)
    ticks = core.answered
    wall = time.perf_counter() - wall0
    arrays = _arrays(rows, len(setup.vehicle.rotors))
    rates = sc.rates
    metadata = {
        "format": "quav.simresult/1", "scenario": sc.name, "controller": controller, "mode": sc.mode,
        "seed": sc.seed, "vehicle": setup.vehicle.name, "gains": sc.gains, "physics_hz": rates.physics_hz,
        "control_hz": rates.control_hz, "record_every": record_every, "duration_s": sc.duration_s,
        "ticks": ticks, "status": status.value, "state_source": state_source, "link": "mavlink-loopback",
        "run_id": core.run_id, "saturated_ticks_controller": sat["controller"],
        "saturated_ticks_allocation": sat["allocation"], "saturated_ticks_yaw": sat["yaw"],
        "invalid_commands": core.counters.get("invalid_controls", 0),
        "mass_times_s": list(sc.mass.times_s), "mass_values_kg": list(sc.mass.values_kg), "wall_s": wall,
    }  # fmt: skip
    return SimResult(arrays=arrays, metadata=metadata)


def _row(t_us: int, firmware: FlightSoftware, truth: Any) -> tuple[Any, ...]:
    st, ref, cmd = firmware.last_state, firmware.last_reference, firmware.last_command
    p, r = st.pos_enu_m, ref.pos_enu_m
    e = (p[0] - r[0], p[1] - r[1], p[2] - r[2])
    return (
        t_us / 1e6, t_us, p, st.vel_enu_mps, r, e, (e[0] ** 2 + e[1] ** 2 + e[2] ** 2) ** 0.5, st.euler_rad,
        cmd.euler_cmd_rad, cmd.u1_n, cmd.u2_nm, cmd.torque_flu_nm, cmd.mass_hat_kg, cmd.d_hat_f_n, cmd.sigma1,
        cmd.sigma2, firmware.last_controls, cmd.thrust_saturated, firmware.armed, truth.mass_kg, truth.d_f_n,
        truth.d_tau_nm, truth.pos_enu_m,
    )  # fmt: skip


_NAMES = (
    "t_s", "t_us", "pos_enu_m", "vel_enu_mps", "ref_enu_m", "err_enu_m", "err_norm_m", "euler_rad",
    "euler_cmd_rad", "u1_n", "u2_nm", "torque_flu_nm", "mass_hat_kg", "d_hat_f_n", "sigma1", "sigma2",
    "motor_cmd", "thrust_saturated", "armed", "true_mass_kg", "true_d_f_n", "true_d_tau_nm", "true_pos_enu_m",
)  # fmt: skip


def _arrays(rows: list[tuple[Any, ...]], n_rotors: int) -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {}
    for i, name in enumerate(_NAMES):
        column = [row[i] for row in rows]
        if name == "t_us":
            arrays[name] = np.array(column, dtype=np.int64)
        elif name in ("thrust_saturated", "armed"):
            arrays[name] = np.array(column, dtype=bool)
        elif name == "motor_cmd":
            arrays[name] = np.array(column, dtype=float).reshape(len(rows), n_rotors)
        else:
            arrays[name] = np.array(column, dtype=float)
    return arrays
