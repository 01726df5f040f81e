"""Plant speed: one RK4 step, one 250 Hz sensor tick, and the batched plant. Prints one JSON object.

    .venv/bin/python benchmarks/plant_step.py [--quick] [--backend auto|compiled|reference] [--no-jit]

- ``rk4_step_us_median``: one 1 kHz rotor-model physics step of one vehicle (`Plant.step_physics`);
- ``sensor_tick_us_median``: one 250 Hz tick as the SITL plant runs it: `Plant.advance_tick` (four RK4
  steps) plus `Plant.sensors()` (HIL_SENSOR contents, realistic noise), timed inside a closed-loop
  loopback flight (the SMC on the estimator flies the scenario: the plant's real workload);
- ``sensor_tick_us_median_uncontrolled``: the same two calls on a plant held by constant hover voltages,
  which the scenario's disturbances tumble to the ground within seconds (half its ticks are then
  grounded ones — a slower path), kept for comparison with earlier figures;
- ``batched_vehicle_steps_per_s``: vehicle-steps per second of `BatchedPlant.step_physics`, N = 1, 64, 1024;
- ``backend``: the `Plant` implementation measured (``--backend``, else ``$QUAV_PHYSICS``, else auto: the
  numba kernels when numba imports); ``jit`` (compiled only, unless ``--no-jit``): in fresh processes with
  an empty numba cache directory, the seconds to import the plant and to build the first `Plant` (which
  compiles its kernels) — cold — and the same again with the cache that run left — warm.

Measured on ``sitl-time-varying`` (every term active: rotors, eq. 62 force, scaled eq. 63 torque through
W⁻ᵀ, realistic noise) and, for the tick, also on ``hover`` (no disturbance).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from quav_sitl.contracts.params import load_setup
from quav_sitl.physics import BatchedPlant, Plant, rotor_command_for_wrench


def _median_us(fn, n: int) -> float:
    samples = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples) * 1e6


def _in_flight_tick_us(setup, ticks: int) -> float:
    """Median of advance_tick + sensors per tick while the SITL flight software flies the plant."""
    from firmware_bridge.flight import FlightSoftware
    from firmware_bridge.lockstep.loopback import drive
    from quav_sitl.lockstep.core import SimulatorCore

    core = SimulatorCore(setup)
    firmware = FlightSoftware(setup, telemetry=False)
    plant = core.plant
    advance, sensors = plant.advance_tick, plant.sensors
    per_tick: list[float] = []
    pending = [0.0]

    def timed_advance(command):  # instance attributes shadow the methods for this one plant
        t0 = time.perf_counter()
        state = advance(command)
        pending[0] = time.perf_counter() - t0
        return state

    def timed_sensors(rng=None):
        t0 = time.perf_counter()
        sample = sensors(rng)
        if pending[0]:
            per_tick.append(pending[0] + time.perf_counter() - t0)
            pending[0] = 0.0
        return sample

    plant.advance_tick, plant.sensors = timed_advance, timed_sensors
    drive(core, firmware, lambda truth: core.answered >= ticks)
    return statistics.median(per_tick) * 1e6


_FIRST_PLANT = """
import time
t0 = time.perf_counter()
from quav_sitl.contracts.params import load_setup
from quav_sitl.physics import Plant
t1 = time.perf_counter()
plant = Plant(load_setup("sitl-time-varying"), backend="compiled")
plant.advance_tick(plant.last_command)
plant.sensors()
plant.truth()
print(t1 - t0, time.perf_counter() - t1)
"""


def _jit_costs() -> dict[str, float]:
    """Import and first-Plant seconds with an empty numba cache, then with the cache it left."""
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as cache:
        env = os.environ | {"NUMBA_CACHE_DIR": cache}  # consulted before the in-tree __pycache__
        for kind in ("cold", "warm"):
            run = subprocess.run(
                [sys.executable, "-c", _FIRST_PLANT], env=env, capture_output=True, text=True, check=True
            )
            imp, first = (float(v) for v in run.stdout.split())
            out[f"import_s_{kind}_cache"] = round(imp, 3)
            out[f"first_plant_s_{kind}_cache"] = round(first, 3)
    return out


def _hover_cmd(setup):
    mass = setup.scenario.mass.mass_at(0.0)
    return rotor_command_for_wrench(setup.vehicle, mass * setup.vehicle.gravity_mps2, (0.002, -0.001, 0.001))


def main(*, quick: bool = False, backend: str | None = None, jit: bool = True) -> dict[str, object]:
    if backend is not None:
        os.environ["QUAV_PHYSICS"] = backend  # the plant inside the flight harness reads it
    n = 500 if quick else 5000
    out: dict[str, object] = {}
    setup = load_setup("sitl-time-varying")
    plant = Plant(setup)
    out["backend"] = plant.backend
    cmd = _hover_cmd(setup)
    plant.advance_tick(cmd)
    out["rk4_step_us_median"] = round(_median_us(plant.step_physics, n), 2)

    def tick(p: Plant = plant) -> None:
        p.advance_tick(cmd)
        p.sensors()

    out["sensor_tick_us_median"] = round(_in_flight_tick_us(setup, 1500 if quick else 15000), 2)
    out["sensor_tick_us_median_uncontrolled"] = round(_median_us(tick, n), 2)
    hover = load_setup("hover")
    hplant = Plant(hover)
    hcmd = _hover_cmd(hover)

    def htick(p: Plant = hplant) -> None:
        p.advance_tick(hcmd)
        p.sensors()

    out["sensor_tick_us_median_hover"] = round(_median_us(htick, n), 2)
    rates: dict[str, float] = {}
    for count in (1, 64, 1024):
        batch = BatchedPlant(setup, count)
        c = np.tile(np.array(cmd.voltage_v)[:, None], (1, count))
        steps = max(50, (200 if quick else 2000) // max(1, count // 64))
        batch.step_physics(c)
        t0 = time.perf_counter()
        for _ in range(steps):
            batch.step_physics(c)
        rates[str(count)] = round(count * steps / (time.perf_counter() - t0))
    out["batched_vehicle_steps_per_s"] = rates
    if jit and plant.backend == "compiled":
        out["jit"] = _jit_costs()
    out["scenario"] = "sitl-time-varying"
    out["machine"] = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
    }
    out["python"] = {
        "version": sys.version.split()[0],
        "implementation": platform.python_implementation(),
        "numpy": np.__version__,
        "numba": _numba_version(),
    }
    out["load_average_1min"] = round(os.getloadavg()[0], 2)
    return out


def _numba_version() -> str | None:
    try:
        import numba
    except ImportError:
        return None
    return numba.__version__


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--backend", choices=("auto", "compiled", "reference"), help="the Plant to measure")
    parser.add_argument("--no-jit", action="store_true", help="skip the compile-time measurement")
    args = parser.parse_args()
    print(json.dumps(main(quick=args.quick, backend=args.backend, jit=not args.no_jit)))
