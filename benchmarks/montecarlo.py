"""Batched closed-loop benchmark (`quav montecarlo`): prints one JSON object (docs/design.md §10; not a
timed test).

- ``paper_vehicle_steps_per_s``: the compiled closed loop (plant + SMC at 4 kHz, paper mode) flying a
  batch of N = 1024 paper-time-varying variants (phases and masses drawn) for 1 s of sim time on
  ``threads`` threads (one per core): vehicle-ticks / wall s of `CompiledBatch.fly`, the one-time
  compile and the batch's packing excluded (``paper_batch_build_s`` is the packing);
- ``paper_1000_runs_wall_s``: `quav montecarlo --runs 1000 --duration 60 --vary
  disturbance.phase,mass.values_kg` end to end (draws, batches of 256, metrics, the .npz and the plot),
  the compile excluded; with ``--quick`` 100 runs of 10 s (``paper_100_runs_10s_wall_s``);
- ``paper_vehicle_steps_per_cpu_s`` and ``paper_..._runs_cpu_s``: the same per second of this
  process's CPU time (every thread's), a figure that a loaded machine disturbs less;
- ``python``, ``machine``, ``cpus``, ``threads`` and ``load_average`` (1, 5, 15 min, at the start and
  at the end: the wall figures are only as quiet as the machine).

Usage: ``python benchmarks/montecarlo.py [--quick] [--threads T]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

from firmware_bridge.harness import montecarlo as mc
from firmware_bridge.harness.closed_loop import CompiledBatch, ensure_compiled
from firmware_bridge.harness.montecarlo_variants import apply_overrides, draw_runs
from quav_sitl.contracts.params import load_setup

VARY = ("mass.values_kg", "disturbance.phase")


def vehicle_steps_per_s(n: int, seconds: float, threads: int) -> tuple[float, float, float]:
    base = load_setup("paper-time-varying")
    runs = draw_runs(base, VARY, runs=n, seed=0)
    t0 = time.perf_counter()
    batch = CompiledBatch([apply_overrides(base, o) for o in runs], controller="smc")
    build = time.perf_counter() - t0
    ticks = round(seconds * base.scenario.rates.control_hz)
    t0, c0 = time.perf_counter(), time.process_time()
    batch.fly(ticks, threads=threads)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return n * ticks / wall, n * ticks / cpu, build


def runs_wall_s(runs: int, duration_s: float, threads: int) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as tmp:
        config = mc.MonteCarloConfig(
            runs=runs, duration_s=duration_s, vary=VARY, out=str(Path(tmp) / "mc.npz"), threads=threads,
            progress=False, log_level="WARNING",
        )  # fmt: skip
        t0, c0 = time.perf_counter(), time.process_time()
        code = mc.main(config)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if code != 0:
        raise SystemExit(f"quav montecarlo exited {code}")
    return wall, cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (for a smoke test)")
    parser.add_argument("--threads", type=int, default=0, help="threads (0: one per core)")
    args = parser.parse_args()
    threads = args.threads if args.threads > 0 else max(1, os.cpu_count() or 1)
    out: dict[str, object] = {"load_average": [round(x, 2) for x in os.getloadavg()]}
    logging.basicConfig(level=logging.WARNING)
    ensure_compiled("smc")  # the one-time compile (or numba's cache), outside every figure
    rate, rate_cpu, build = vehicle_steps_per_s(1024, 0.25 if args.quick else 1.0, threads)
    out["paper_vehicle_steps_per_s"] = round(rate, 1)
    out["paper_vehicle_steps_per_cpu_s"] = round(rate_cpu, 1)
    out["paper_batch_build_s"] = round(build, 3)
    runs, duration = (100, 10.0) if args.quick else (1000, 60.0)
    key = "paper_1000_runs" if not args.quick else f"paper_{runs}_runs_{duration:g}s"
    wall, cpu = runs_wall_s(runs, duration, threads)
    out[f"{key}_wall_s"], out[f"{key}_cpu_s"] = round(wall, 2), round(cpu, 2)
    out["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    out["python"] = platform.python_version()
    out["machine"] = platform.machine()
    out["cpus"] = os.cpu_count()
    out["threads"] = threads
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
