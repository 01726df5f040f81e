"""`quav simulate`: plant and controller in one process, as fast as possible, and its Python API.

>>> result = simulate("paper-time-varying", controller="smc", duration_s=10.0)
>>> result.err_norm_m.max(), result.metadata["status"]

- `paper` mode (docs/design.md §4): ideal wrench (U1, τ_body), plant and controller at the scenario's rate
  (4 kHz), the exact float state handed straight to the controller.
- `realistic` mode: rotors with the motor model, physics at ``physics_hz``, control at ``control_hz``.
  A controller name with the scenario's own trajectory flies through the in-process MAVLink loopback
  (`firmware_bridge.harness.realistic`, `firmware_bridge.lockstep.loopback`, docs/design.md §5): the
  same bytes and estimator as SITL. A controller instance or an explicit trajectory flies the loop
  below on the plant's truth (`state_from_plant`): the controller's wrench goes through `Allocator` to
  ``controls[i]`` in [0, 1] and back through the plant's own `rotor_command_from_controls`, the path of
  HIL_ACTUATOR_CONTROLS.

Recording: every ``record_every``-th control tick (default: at most 500 Hz) one row of the telemetry
columns (docs/design.md §6–7) plus ``true_*`` truth columns; saturation counts cover every tick.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from firmware_bridge.control import Controller, ControllerSpecError, VehicleState, make_controller
from firmware_bridge.control.allocation import Allocator
from firmware_bridge.control.attitude_model import euler_rates
from firmware_bridge.harness.closed_loop_layout import DIVERGED_POS_M
from firmware_bridge.harness.realistic import run_realistic
from firmware_bridge.harness.result import VECTOR_COLUMNS, RunStatus, SimResult
from firmware_bridge.trajectories import Trajectory, from_params
from quav_sitl.contracts.config import ConfigError, overrides_to_mapping
from quav_sitl.contracts.frames import quat_to_euler
from quav_sitl.contracts.params import FidelityMode, Setup, StateSource, load_setup
from quav_sitl.physics import Plant, PlantState, WrenchCommand, rotor_command_from_controls
from quav_sitl.tools.options import build_config
from quav_sitl.tools.process import Interrupted, SignalGuard

log = logging.getLogger("firmware_bridge.harness.simulate")

MAX_RECORD_HZ = 500


# ------------------------------------------------------------------------------------- the state


def state_from_plant(t_s: float, st: PlantState, *, armed: bool = True) -> VehicleState:
    """A `VehicleState` from the plant's state: ZYX Euler angles from q, Θ̇ = W⁻¹·ω."""
    euler = quat_to_euler(st.q_wxyz)
    return VehicleState(
        t_s,
        st.pos_enu_m,
        st.vel_enu_mps,
        euler,
        euler_rates(euler[0], euler[1], st.omega_body_rad_s),
        st.omega_body_rad_s,
        armed=armed,
        on_ground=st.on_ground,
    )


# ------------------------------------------------------------------------------------- the loop


def run_setup(
    setup: Setup,
    *,
    controller: str | Controller = "smc",
    duration_s: float | None = None,
    record_every: int | None = None,
    trajectory: Trajectory | None = None,
    state_source: str = StateSource.ESTIMATE,
) -> SimResult:
    """Fly ``setup`` in process; return the recording. ``controller`` is a name, an import path or an
    instance (then it must have been built for this setup's rate)."""
    sc = setup.scenario
    mode = sc.mode
    if mode == FidelityMode.REALISTIC and trajectory is None and isinstance(controller, str):
        # docs/design.md §5: realistic runs pass through the same MAVLink encode/decode as SITL
        every = record_every if record_every is not None else 1
        return run_realistic(
            setup, controller=controller, state_source=state_source, duration_s=duration_s, record_every=every
        )
    rates = sc.rates
    control_hz = rates.control_hz
    duration = sc.duration_s if duration_s is None else duration_s
    if not duration > 0:
        raise ValueError(f"duration_s must be > 0, got {duration!r}")
    n_ticks = round(duration * control_hz)
    if record_every is None:
        record_every = max(1, control_hz // MAX_RECORD_HZ)
    if mode == FidelityMode.PAPER:
        # paper mode: plant, reference and a built-in controller in one compiled loop when it can (bit for
        # bit this loop, which stays the reference: firmware_bridge.harness.closed_loop)
        from firmware_bridge.harness import closed_loop

        if closed_loop.why_not_compiled(setup, controller, trajectory) is None:
            assert isinstance(controller, str)
            return closed_loop.run_compiled(
                setup, controller=controller, duration_s=duration, record_every=record_every
            )
    if isinstance(controller, str):
        spec = controller
        ctrl = make_controller(
            controller, gains=setup.gains, vehicle=setup.vehicle, rate_hz=control_hz, mode=mode
        )
    else:
        ctrl = controller
        spec = getattr(ctrl, "name", type(ctrl).__name__)
    ctrl.reset()
    plant = Plant(setup)
    traj = trajectory if trajectory is not None else from_params(sc.reference)
    vehicle = setup.vehicle
    allocator = Allocator(vehicle) if mode == FidelityMode.REALISTIC else None
    n_rotors = len(vehicle.rotors) if allocator is not None else 0
    armed = sc.autostart
    rows: list[tuple[Any, ...]] = []
    sat_ctrl = sat_alloc = sat_yaw = 0
    status = RunStatus.COMPLETED
    wall0 = time.perf_counter()
    empty: tuple[float, ...] = ()
    st = plant.state
    k = -1
    for k in range(n_ticks):
        est = state_from_plant(plant.t_us / 1e6, st, armed=armed)
        ref = traj.sample(est.t_s)
        cmd = ctrl.update(est, ref)
        if cmd.thrust_saturated:
            sat_ctrl += 1
        if allocator is None:
            pcmd: Any = WrenchCommand(cmd.u1_n, cmd.torque_flu_nm)
            controls = empty
        else:
            alloc = allocator.allocate(cmd.u1_n, cmd.torque_flu_nm)
            controls = alloc.controls if armed else (0.0,) * n_rotors
            if alloc.thrust_saturated or alloc.roll_pitch_saturated:
                sat_alloc += 1
            if alloc.yaw_saturated:
                sat_yaw += 1
            pcmd = rotor_command_from_controls(vehicle, controls)  # HIL_ACTUATOR_CONTROLS
        if k % record_every == 0:
            truth = plant.truth()
            p, r = est.pos_enu_m, ref.pos_enu_m
            e = (p[0] - r[0], p[1] - r[1], p[2] - r[2])
            rows.append((
                truth.t_s, truth.t_us, p, est.vel_enu_mps, r, e, math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2),
                est.euler_rad, cmd.euler_cmd_rad, cmd.u1_n, cmd.u2_nm, cmd.torque_flu_nm, cmd.mass_hat_kg,
                cmd.d_hat_f_n, cmd.sigma1, cmd.sigma2, controls, cmd.thrust_saturated, armed,
                truth.mass_kg, truth.d_f_n, truth.d_tau_nm,
            ))  # fmt: skip
        st = plant.advance_tick(pcmd)
        pos = st.pos_enu_m
        if not (
            abs(pos[0]) < DIVERGED_POS_M and abs(pos[1]) < DIVERGED_POS_M and abs(pos[2]) < DIVERGED_POS_M
        ):
            status = RunStatus.DIVERGED  # also catches NaN
            log.warning("run diverged at t = %.3f s", plant.t_s)
            break
        q, w, v = st.q_wxyz, st.omega_body_rad_s, st.vel_enu_mps
        if not math.isfinite(q[0] + q[1] + q[2] + q[3] + w[0] + w[1] + w[2] + v[0] + v[1] + v[2]):
            status = RunStatus.DIVERGED
            log.warning("state became non-finite at t = %.3f s", plant.t_s)
            break
    wall = time.perf_counter() - wall0
    names = (
        "t_s", "t_us", "pos_enu_m", "vel_enu_mps", "ref_enu_m", "err_enu_m", "err_norm_m", "euler_rad",
        "euler_cmd_rad", "u1_n", "u2_nm", "torque_flu_nm", "mass_hat_kg", "d_hat_f_n", "sigma1", "sigma2",
        "motor_cmd", "thrust_saturated", "armed", "true_mass_kg", "true_d_f_n", "true_d_tau_nm",
    )  # fmt: skip
    arrays: dict[str, np.ndarray] = {}
    for i, name in enumerate(names):
        col = [row[i] for row in rows]
        if name == "motor_cmd":
            arrays[name] = np.array(col, dtype=float).reshape(len(rows), n_rotors)
        elif name == "t_us":
            arrays[name] = np.array(col, dtype=np.int64)
        elif name in ("thrust_saturated", "armed"):
            arrays[name] = np.array(col, dtype=bool)
        else:
            arrays[name] = np.array(col, dtype=float).reshape(
                (len(rows), 3) if name in VECTOR_COLUMNS else (len(rows),)
            )
    ticks_done = k + 1 if n_ticks else 0
    metadata = {
        "format": "quav.simresult/1",
        "scenario": sc.name,
        "controller": spec,
        "mode": mode,
        "seed": sc.seed,
        "vehicle": vehicle.name,
        "gains": sc.gains,
        "physics_hz": rates.physics_hz,
        "control_hz": control_hz,
        "record_every": record_every,
        "duration_s": duration,
        "ticks": ticks_done,
        "status": status.value,
        "state_source": StateSource.TRUTH,
        "saturated_ticks_controller": sat_ctrl,
        "saturated_ticks_allocation": sat_alloc,
        "saturated_ticks_yaw": sat_yaw,
        "invalid_commands": plant.invalid_commands,
        "invalid_controller_inputs": int(getattr(ctrl, "invalid_inputs", 0)),
        "mass_times_s": list(sc.mass.times_s),
        "mass_values_kg": list(sc.mass.values_kg),
        "wall_s": wall,
    }
    return SimResult(arrays=arrays, metadata=metadata)


def simulate(
    scenario: str,
    *,
    controller: str | Controller = "smc",
    overrides: Mapping[str, Any] | Sequence[str] | None = None,
    duration_s: float | None = None,
    record_every: int | None = None,
    out: str | os.PathLike[str] | None = None,
    state_source: str = StateSource.ESTIMATE,
) -> SimResult:
    """Load ``scenario`` (a shipped name or a path) with ``--set``-style overrides (a nested mapping or
    ``"key=value"`` strings) and fly it; with ``out`` also write the run (``.npz`` or ``.csv``)."""
    if overrides is None:
        mapping: dict[str, Any] = {}
    elif isinstance(overrides, Mapping):
        mapping = dict(overrides)
    else:
        mapping = overrides_to_mapping(list(overrides))
    setup = load_setup(scenario, overrides=mapping)
    result = run_setup(
        setup,
        controller=controller,
        duration_s=duration_s,
        record_every=record_every,
        state_source=state_source,
    )
    if out is not None:
        result.save(out)
    return result


# ------------------------------------------------------------------------------------- process shell


@dataclass(frozen=True)
class SimulateConfig:
    """`quav simulate`'s options (also readable from ``--config FILE.toml``; ``--set`` keys that are not
    fields here override inside the scenario, e.g. ``--set gains.smc.c1=5``)."""

    scenario: str = "paper-time-varying"
    controller: str = "smc"
    state_source: str = StateSource.ESTIMATE  # realistic mode: fly on the estimator, or on ODOMETRY truth
    out: str | None = None
    duration_s: float | None = None
    record_every: int | None = None
    instance: int = 0
    log_level: str = "INFO"
    scenario_overrides: dict[str, Any] = field(default_factory=dict)


def main(config: SimulateConfig) -> int:
    """Fly one scenario and write the result; 0 on success, 1 if the run diverged, 2 on a bad option."""
    logging.basicConfig(level=config.log_level, format="%(levelname)s %(name)s: %(message)s")
    if config.record_every is not None and config.record_every < 1:
        log.error("record_every must be >= 1, got %d", config.record_every)
        return 2
    with SignalGuard() as guard:
        try:
            return _fly_and_save(config, guard)
        except Interrupted as stop:
            # The run is incomplete: nothing is written (a run file appears only whole, docs/design.md §7).
            where = f"; nothing written to {config.out}" if config.out else ""
            log.info("stopped by %s before the run completed%s", stop, where)
            return 0


def _fly_and_save(config: SimulateConfig, guard: SignalGuard) -> int:
    try:
        result = simulate(
            config.scenario,
            controller=config.controller,
            overrides=config.scenario_overrides,
            duration_s=config.duration_s,
            record_every=config.record_every,
            state_source=config.state_source,
        )
    except (ConfigError, ControllerSpecError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    with guard.deferred(reraise=False):  # the run is complete: a signal now waits until it is written
        code = _report_and_save(config, result)
    if guard.signal_name is not None:
        log.info("stopped by %s after the run completed", guard.signal_name)
        return 0
    return code


def _report_and_save(config: SimulateConfig, result: SimResult) -> int:
    meta = result.metadata
    err = result.err_norm_m if len(result.err_norm_m) else np.array([np.nan])
    log.info(
        "%s/%s: %s, %d ticks in %.2f s wall, RMS error %.4f m, max %.4f m",
        meta["scenario"], meta["controller"], meta["status"], meta["ticks"], meta["wall_s"],
        float(np.sqrt(np.mean(err**2))), float(np.max(err)),
    )  # fmt: skip
    if config.out:
        try:
            path = result.save(config.out)
        except (OSError, ValueError) as exc:
            log.error("cannot write %s: %s", config.out, exc)
            return 2
        log.info("wrote %s", path)
    return 0 if result.status is RunStatus.COMPLETED else 1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``quav simulate`` options (the CLI adds the common ones). Defaults live in `SimulateConfig`."""
    sup = argparse.SUPPRESS
    parser.add_argument("--scenario", default=sup, help="scenario name or path")
    parser.add_argument("--controller", default=sup, help="smc, pid, se3 or package.module:Class")
    parser.add_argument(
        "--state-source", choices=[s.value for s in StateSource], default=sup,
        help="realistic mode: what the controller flies on; paper mode hands over the exact state",
    )  # fmt: skip
    parser.add_argument("--out", default=sup, help="write the run to FILE.npz or FILE.csv")
    parser.add_argument(
        "--record-every", type=int, metavar="N", default=sup,
        help="record every N-th control tick (default: every tick, or fewer to stay at or below 500 Hz)",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    return main(build_config(SimulateConfig, args))
