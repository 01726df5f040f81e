"""Estimator speed: one 250 Hz tick of `NavigationEstimator` (IMU update, GPS when due, estimate()).

    .venv/bin/python benchmarks/estimator.py [--quick]

Sensor samples are recorded first from the `hover` plant with realistic noise (as HIL_SENSOR/HIL_GPS
deliver them: float32-rounded floats, integers), then replayed through the estimator, timing each tick
with `time.perf_counter`. Prints one JSON object: ``update_us_median`` (all ticks), ``update_us_p90``,
``imu_tick_us_median`` (ticks without GPS), ``gps_tick_us_median`` (ticks with a fix), the
`TruthEstimator` tick, and machine info.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

from firmware_bridge.estimation import (
    NavigationEstimator,
    TruthEstimator,
    gps_input_from_sample,
    imu_input_from_sample,
)
from quav_sitl.contracts.frames import ZURICH
from quav_sitl.contracts.params import load_setup
from quav_sitl.physics import Plant, RotorCommand, hover_speed, steady_voltage


def main(*, quick: bool = False) -> dict[str, object]:
    ticks = 2500 if quick else 15000
    setup = load_setup("hover")
    plant = Plant(setup, seed=1)
    volts = steady_voltage(plant.model, hover_speed(setup.vehicle, setup.scenario.mass.mass_at(0.0)))
    command = RotorCommand(voltage_v=(volts,) * 4)
    samples = []
    for _ in range(ticks):
        imu = imu_input_from_sample(plant.sensors(), float32=True)
        gps = gps_input_from_sample(plant.gps()) if plant.gps_due else None
        samples.append((imu, gps))
        plant.advance_tick(command)
    dt = 1.0 / setup.scenario.rates.control_hz
    est = NavigationEstimator(home=ZURICH)
    clock = time.perf_counter
    all_us, imu_us, gps_us = [], [], []
    for imu, gps in samples:
        t0 = clock()
        est.update_imu(imu, dt)
        if gps is not None:
            est.update_gps(gps)
        est.estimate()
        us = (clock() - t0) * 1e6
        all_us.append(us)
        (gps_us if gps is not None else imu_us).append(us)
    truth = TruthEstimator(home=ZURICH)
    truth_us = []
    for imu, _ in samples[: min(len(samples), 5000)]:
        t0 = clock()
        truth.update_imu(imu, dt)
        truth.update_truth((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        truth.estimate()
        truth_us.append((clock() - t0) * 1e6)
    skip = len(all_us) // 10  # the start-up phase
    steady = all_us[skip:]
    return {
        "update_us_median": round(statistics.median(steady), 2),
        "update_us_p90": round(statistics.quantiles(steady, n=10)[-1], 2),
        "imu_tick_us_median": round(statistics.median(imu_us[skip:]), 2),
        "gps_tick_us_median": round(statistics.median(gps_us[len(gps_us) // 10 :]), 2),
        "truth_tick_us_median": round(statistics.median(truth_us), 2),
        "ticks": len(steady),
        "scenario": "hover",
        "noise": setup.noise.name,
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "load_avg_1min": round(os.getloadavg()[0], 2),
        },
        "python": {"version": sys.version.split()[0], "implementation": platform.python_implementation()},
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer ticks")
    args = parser.parse_args()
    print(json.dumps(main(quick=args.quick)))
