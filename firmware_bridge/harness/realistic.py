"""`quav simulate` in realistic mode: the lockstep loopback run recorded as a `SimResult`.

The plant and the firmware meet through `firmware_bridge.lockstep.loopback`, the same MAVLink bytes as
over TCP, so this run is bit for bit the SITL flight of the same scenario and seed (docs/design.md §5).
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from firmware_bridge.flight import FlightSoftware
from firmware_bridge.harness.result import RunStatus, SimResult
from firmware_bridge.lockstep.loopback import drive
from quav_sitl.contracts.params import Setup, StateSource
from quav_sitl.lockstep.core import SimulatorCore
from quav_sitl.physics import backend

log = logging.getLogger("firmware_bridge.harness.realistic")


def run_realistic(
    setup: Setup,
    *,
    controller: str = "smc",
    state_source: str = StateSource.ESTIMATE,
    duration_s: float | None = None,
    record_every: int = 1,
) -> Any:
    """`quav simulate` in realistic mode: the loopback run, recorded as a `SimResult`.

    One row every ``record_every`` control ticks, with what the firmware saw and commanded at that tick
    and the plant's truth at the same instant.
    """
    sc = setup.scenario
    if duration_s is not None:
        from dataclasses import replace

        setup = replace(setup, scenario=replace(sc, duration_s=duration_s))
        sc = setup.scenario
    core = backend.load_kernels_logged(log, lambda: SimulatorCore(setup, vehicle_id=1))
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
