"""Closed-loop benchmark: prints one JSON object (docs/design.md §10; not a timed test).

- ``controller_update_us_median``: SMC ``update`` (differentiator included) at 4 kHz (paper mode),
  median over 4,000 ticks of a closed-loop paper-time-varying run; ``..._realistic_us_median`` the same
  at 250 Hz with the realistic gains (16 differentiator sub-steps per tick);
- ``paper_steps_per_s``: plant + SMC at 4 kHz in one process, over 10 s of sim time: the path
  `simulate("paper-time-varying", controller="smc")` takes (``paper_loop``: ``compiled``, the closed loop
  of `firmware_bridge.harness.closed_loop`, when numba is there and ``QUAV_PHYSICS`` is not
  ``reference``; else ``python``), recording at 500 Hz; ticks / the run's ``wall_s`` (the one-time
  compile excluded);
- ``realistic_60s_wall_s``: the 60 s sitl-time-varying run in process (1 kHz physics, 250 Hz control,
  allocation, truth state — the loopback MAVLink link is a later issue);
- ``pid_update_us_median``, ``se3_update_us_median``: the baselines at 4 kHz.

Usage: ``python benchmarks/closed_loop.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time

from firmware_bridge.control import make_controller
from firmware_bridge.harness.closed_loop import why_not_compiled
from firmware_bridge.harness.simulate import simulate, state_from_plant
from firmware_bridge.trajectories import from_params
from quav_sitl.contracts.params import load_setup
from quav_sitl.physics import Plant, WrenchCommand, rotor_command_from_controls


def update_us_median(spec: str, scenario: str, *, ticks: int = 4000) -> float:
    setup = load_setup(scenario)
    rate = setup.scenario.rates.control_hz
    ctrl = make_controller(
        spec, gains=setup.gains, vehicle=setup.vehicle, rate_hz=rate, mode=setup.scenario.mode
    )
    plant = Plant(setup)
    traj = from_params(setup.scenario.reference)
    allocator = None
    if setup.scenario.mode == "realistic":
        from firmware_bridge.control.allocation import Allocator

        allocator = Allocator(setup.vehicle)
    times = []
    st = plant.state
    clock = time.perf_counter
    for k in range(ticks):
        est = state_from_plant(k / rate, st)
        ref = traj.sample(k / rate)
        t0 = clock()
        cmd = ctrl.update(est, ref)
        times.append(clock() - t0)
        if allocator is None:
            st = plant.advance_tick(WrenchCommand(cmd.u1_n, cmd.torque_flu_nm))
        else:
            controls = allocator.allocate(cmd.u1_n, cmd.torque_flu_nm).controls
            st = plant.advance_tick(rotor_command_from_controls(setup.vehicle, controls))
    return statistics.median(times) * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (for a smoke test)")
    args = parser.parse_args()
    paper_s = 2.0 if args.quick else 10.0
    realistic_s = 10.0 if args.quick else 60.0
    out: dict[str, object] = {}
    out["controller_update_us_median"] = round(update_us_median("smc", "paper-time-varying"), 2)
    out["controller_update_realistic_us_median"] = round(
        update_us_median("smc", "sitl-time-varying", ticks=2000), 2
    )
    out["pid_update_us_median"] = round(update_us_median("pid", "paper-time-varying"), 2)
    out["se3_update_us_median"] = round(update_us_median("se3", "paper-time-varying"), 2)
    r = simulate("paper-time-varying", controller="smc", duration_s=paper_s)
    out["paper_steps_per_s"] = round(r.metadata["ticks"] / r.metadata["wall_s"], 1)
    out["paper_loop"] = "python" if why_not_compiled(load_setup("paper-time-varying"), "smc") else "compiled"
    t0 = time.perf_counter()
    r = simulate("sitl-time-varying", controller="smc", duration_s=realistic_s)
    key = "realistic_60s_wall_s" if realistic_s == 60.0 else f"realistic_{realistic_s:g}s_wall_s"
    out[key] = round(time.perf_counter() - t0, 3)
    out["python"] = platform.python_version()
    out["machine"] = platform.machine()
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
