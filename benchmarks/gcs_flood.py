"""The lockstep loop's speed while a ground station floods the vehicle with commands.

Starts `quav plant` and `quav controller` (`sitl-time-varying`, `--speed max`) with the controller's
ground-station link on ``udpin:127.0.0.1:PORT``, and measures the loop's ticks per wall second from the
sim time the vehicle reports (ATTITUDE.time_boot_ms at 250 Hz of control): first quiet, then while a
second process sends COMMAND_LONG as fast as it can. The controller rate-limits commands (50/s per link)
and reads at most 200 datagrams per endpoint per service call, so the flood costs little.

Prints one JSON object: ``quiet_ticks_per_s``, ``flood_ticks_per_s``, ``flood_commands_sent``,
``flood_commands_per_s``, ``ratio`` and the machine.

Usage: ``python benchmarks/gcs_flood.py [--seconds 8]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import time

from pymavlink.dialects.v20 import common as mavlink

CONTROL_HZ = 250


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _blaster(port: int, seconds: float) -> subprocess.Popen[str]:
    code = f"""
import socket, time
from pymavlink.dialects.v20 import common as m
mav = m.MAVLink(None, srcSystem=255, srcComponent=190)
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
end, n = time.monotonic() + {seconds}, 0
while time.monotonic() < end:
    s.sendto(m.MAVLink_command_long_message(1, 1, m.MAV_CMD_GET_HOME_POSITION, 0, 0,0,0,0,0,0,0).pack(mav),
             ("127.0.0.1", {port}))
    n += 1
print(n)
"""
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)


def _sim_rate(sock: socket.socket, parser: mavlink.MAVLink, seconds: float) -> float:
    """Ticks per wall second from the first and last ATTITUDE.time_boot_ms seen in ``seconds``."""
    first = last = None
    sim_ms = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            data = sock.recv(65535)
        except TimeoutError:
            continue
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "ATTITUDE":
                if last is not None and m.time_boot_ms > last[1]:
                    sim_ms += m.time_boot_ms - last[1]  # (a new run restarts sim time: skipped)
                last = (time.monotonic(), m.time_boot_ms)
                first = first or last
    if first is None or last is None or last[0] <= first[0]:
        return 0.0
    return sim_ms / 1000 * CONTROL_HZ / (last[0] - first[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="wall seconds of each phase")
    args = ap.parse_args()
    plant_port, gcs_port = _free_port(socket.SOCK_STREAM), _free_port(socket.SOCK_DGRAM)
    py = sys.executable
    plant = subprocess.Popen(
        [py, "-m", "quav_sitl", "--port", str(plant_port), "--no-truth", "--speed", "max",
         "--duration", "3600"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    controller = subprocess.Popen(
        [py, "-m", "firmware_bridge", "--port", str(plant_port), "--no-telemetry", "--gcs",
         f"udpin:127.0.0.1:{gcs_port}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.settimeout(0.1)
    parser = mavlink.MAVLink(None, srcSystem=254, srcComponent=190)
    try:
        # a udpin endpoint answers whoever sent to it: say hello until the vehicle streams back
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            gcs.sendto(
                mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(parser), ("127.0.0.1", gcs_port)
            )
            try:
                if any(m.get_type() == "ATTITUDE" for m in parser.parse_buffer(gcs.recv(65535)) or []):
                    break
            except TimeoutError:
                continue
        quiet = _sim_rate(gcs, parser, args.seconds)
        blaster = _blaster(gcs_port, args.seconds)
        flood = _sim_rate(gcs, parser, args.seconds)
        sent = int((blaster.communicate(timeout=30)[0] or "0").strip() or 0)
        alive = controller.poll() is None
    finally:
        controller.terminate()
        plant.terminate()
        _, err = controller.communicate(timeout=10)
        plant.wait(timeout=10)
        gcs.close()
    print(json.dumps({
        "quiet_ticks_per_s": round(quiet, 1),
        "flood_ticks_per_s": round(flood, 1),
        "ratio": round(flood / quiet, 3) if quiet else None,
        "flood_commands_sent": sent,
        "flood_commands_per_s": round(sent / args.seconds),
        "controller_alive_after_flood": alive,
        "rate_limited_logged": "beyond the rate limit" in err,
        "seconds_per_phase": args.seconds,
        "python": platform.python_version(),
        "machine": f"{platform.platform()} ({os.cpu_count()} cpus)",
        "load_average_1min": round(os.getloadavg()[0], 2),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
