"""Lockstep SITL throughput: `quav plant` + `quav controller` over TCP, and the bare transport beside it.

Prints one JSON object:
- ``ticks_per_s``: the two real processes (physics, estimator or truth, controller) at 250 Hz of sim time;
- ``raw_transport_ticks_per_s``: two processes exchanging the same messages (HIL_SENSOR every tick, HIL_GPS
  at 10 Hz, HIL_ACTUATOR_CONTROLS answers) through the same codec and the same wait
  (`quav_sitl.lockstep.wait`), with physics, estimation and control replaced by nothing;
- ``real_time_factor`` = ticks_per_s / 250; ``ratio`` = ticks_per_s / raw_transport_ticks_per_s;
- ``breakdown_us_per_tick``: where each process's tick goes, measured in the real processes
  (``QUAV_TICK_PROFILE=1``, `quav_sitl.lockstep.tick_profile`): the plant's physics, sensors, encode,
  send, truth, parse and its ``wait`` for the controller; the controller's decode, estimator, commander,
  controller, allocation, encode, send, parse, ground_station, telemetry and its ``wait`` for the plant;
  ``transport`` is the plant's wait less the controller's busy time (the kernel and the wake-ups);
- ``spin_us``: the wait's spin (both sides, ``--spin-us``); ``blocking``: the same three figures with
  ``--spin-us 0`` (every wait blocks), unless ``--spin-us 0`` was given.

Usage: ``python benchmarks/lockstep.py [--duration 20] [--state-source estimate|truth] [--spin-us US]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import re
import socket
import subprocess
import sys
import time

from quav_sitl.lockstep import tick_profile
from quav_sitl.lockstep.wait import DEFAULT_SPIN_US, SpinReceiver

TICK_US = 4000


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _profile(err: str, who: str) -> dict[str, float]:
    for line in err.splitlines():
        summary = tick_profile.parse_summary(line)
        if summary is not None:
            return summary["us_per_tick"]  # type: ignore[return-value]
    raise SystemExit(f"the {who} logged no tick profile:\n{err[-2000:]}")


def _stack(duration: float, state_source: str, spin_us: int) -> tuple[float, dict[str, object]]:
    port = _free_port()
    py = sys.executable
    env = {**os.environ, tick_profile.ENV_VAR: "1"}
    spin = ["--spin-us", str(spin_us)]
    plant = subprocess.Popen(
        [py, "-m", "quav_sitl", "--port", str(port), "--no-truth", "--duration", str(duration), *spin],
        stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    ctrl = subprocess.Popen(
        [py, "-m", "firmware_bridge", "--port", str(port), "--no-telemetry", "--state-source", state_source,
         "--duration", str(duration), *spin],
        stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    _, err = plant.communicate(timeout=600)
    _, ctrl_err = ctrl.communicate(timeout=60)
    match = re.search(r"flew (\d+) ticks in ([0-9.]+) s", err)
    if not match:
        raise SystemExit(f"the plant did not report its ticks:\n{err[-2000:]}")
    plant_us, ctrl_us = _profile(err, "plant"), _profile(ctrl_err, "controller")
    busy = sum(v for k, v in ctrl_us.items() if k != "wait")
    breakdown: dict[str, object] = {
        "plant": plant_us,
        "controller": ctrl_us,
        "transport": round(plant_us.get("wait", 0.0) - busy, 2),
    }
    return int(match.group(1)) / float(match.group(2)), breakdown


def _raw_plant(port: int, ticks: int, spin_us: int) -> None:
    from quav_sitl.lockstep import codec
    from quav_sitl.physics.sensors import GpsSample, ImuSample

    mav = codec.endpoint("plant")
    parser = codec.Parser.create()
    server = socket.create_server(("127.0.0.1", port))
    print("ready", flush=True)
    conn, _ = server.accept()
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    receiver = SpinReceiver(conn, spin_us=spin_us)
    imu = ImuSample(0, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0), (0.2, 0.0, 0.4), 955.0, 0.0, 490.0, 15.0)
    gps = GpsSample(0, 473977420, 85455940, 490000, (0, 0, 0), 0, 65535, 30, 60)
    start = time.perf_counter()
    for k in range(ticks):
        t_us = k * TICK_US
        out = b""
        if k % 25 == 0:
            out += codec.encode_gps(mav, dataclasses.replace(gps, t_us=t_us))
        out += codec.encode_sensor(mav, imu._replace(t_us=t_us))
        conn.sendall(out)
        answered = False
        while not answered:
            for msg in parser.feed(receiver.recv()):
                answered = answered or (
                    msg.get_msgId() == codec.MSG_HIL_ACTUATOR_CONTROLS and msg.time_usec == t_us
                )
    wall = time.perf_counter() - start
    conn.close()
    print(f"raw {ticks / wall}", flush=True)


def _raw_controller(port: int, spin_us: int) -> None:
    from quav_sitl.lockstep import codec

    mav = codec.endpoint("controller")
    parser = codec.Parser.create()
    sock = socket.create_connection(("127.0.0.1", port))
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    receiver = SpinReceiver(sock, spin_us=spin_us)
    controls = (0.5, 0.5, 0.5, 0.5)
    while data := receiver.recv():
        out = b""
        for msg in parser.feed(data):
            if msg.get_msgId() == codec.MSG_HIL_SENSOR:
                out += codec.encode_actuators(mav, msg.time_usec, controls, armed=True)
        if out:
            sock.sendall(out)


def _raw(ticks: int, spin_us: int) -> float:
    port = _free_port()
    me = os.path.abspath(__file__)
    role = [sys.executable, me, "--port", str(port), "--spin-us", str(spin_us), "--role"]
    plant = subprocess.Popen([*role, "raw-plant", "--ticks", str(ticks)], stdout=subprocess.PIPE, text=True)
    assert plant.stdout is not None
    assert plant.stdout.readline().strip() == "ready"
    ctrl = subprocess.Popen([*role, "raw-controller"])
    out, _ = plant.communicate(timeout=600)
    ctrl.wait(timeout=30)
    return float(out.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="sim seconds per measurement (20)")
    parser.add_argument("--state-source", choices=("estimate", "truth"), default="estimate")
    parser.add_argument(
        "--spin-us", type=int, default=DEFAULT_SPIN_US, help=f"the spin, both sides ({DEFAULT_SPIN_US})"
    )
    parser.add_argument("--role", choices=("raw-plant", "raw-controller"), help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--ticks", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "raw-plant":
        return _raw_plant(args.port, args.ticks, args.spin_us)
    if args.role == "raw-controller":
        return _raw_controller(args.port, args.spin_us)
    ticks = round(args.duration * 1_000_000 / TICK_US)
    raw = _raw(ticks, args.spin_us)
    stack, breakdown = _stack(args.duration, args.state_source, args.spin_us)
    out: dict[str, object] = {
        "ticks_per_s": round(stack, 1),
        "raw_transport_ticks_per_s": round(raw, 1),
        "ratio": round(stack / raw, 3),
        "real_time_factor": round(stack * TICK_US / 1e6, 2),
        "spin_us": args.spin_us,
        "breakdown_us_per_tick": breakdown,
    }
    if args.spin_us:
        raw0 = _raw(ticks, 0)
        stack0, breakdown0 = _stack(args.duration, args.state_source, 0)
        out["blocking"] = {
            "ticks_per_s": round(stack0, 1),
            "raw_transport_ticks_per_s": round(raw0, 1),
            "ratio": round(stack0 / raw0, 3),
            "breakdown_us_per_tick": breakdown0,
        }
    print(json.dumps({
        **out,
        "state_source": args.state_source,
        "sim_seconds": args.duration,
        "python": platform.python_version(),
        "machine": f"{platform.platform()} ({os.cpu_count()} cpus)",
        "load_average_1min": round(os.getloadavg()[0], 2),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
