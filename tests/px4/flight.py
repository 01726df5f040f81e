"""Fly the real PX4 SITL firmware on `quav plant`: arm, take off, hold, land (run by tests/test_px4_sitl.py).

Runs as its own process (the test starts it inside a private network namespace when it can: PX4 v1.14
binds its MAVLink ports to every interface). It starts `quav plant --scenario external --speed 1.0`,
then PX4 (`$PX4_SITL_BIN`, airframe 10016, instance 0: it connects to TCP 4560 and speaks to a ground
station on UDP 14550), flies as a ground station would over PX4's own MAVLink port, and prints one JSON
object: what PX4 said, the altitudes PX4 reported, and the plant's recorded truth.

No PX4 code or build recipe lives here: PX4 is built outside the repository (README "Use with PX4").
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink import mavutil

TARGET_M = 2.5  # the hold's height above home


def _px4(binary: Path, work: Path) -> subprocess.Popen:
    build = binary.resolve().parents[1]  # build/px4_sitl_default
    work.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PX4_SYS_AUTOSTART": "10016", "PX4_SIM_MODEL": "none_iris"}
    cmd = [str(binary), "-i", "0", "-d", "-w", str(work), "-s", "etc/init.d-posix/rcS", str(build / "etc")]
    return subprocess.Popen(
        cmd, cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def _texts(gcs: mavutil.mavfile, seconds: float, until: str | None = None) -> list[str]:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        msg = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
        if msg is not None:
            out.append(msg.text)
            if until and until in msg.text:
                break
    return out


def _command(gcs: mavutil.mavfile, command: int, *params: float) -> int | None:
    p = [*params, *([0.0] * (7 - len(params)))]
    gcs.mav.command_long_send(gcs.target_system, gcs.target_component, command, 0, *p)
    ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
    return None if ack is None else ack.result


def _altitudes(gcs: mavutil.mavfile, seconds: float) -> list[tuple[float, float]]:
    out, start = [], time.monotonic()
    while time.monotonic() - start < seconds:
        msg = gcs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1)
        if msg is not None:
            out.append((round(time.monotonic() - start, 2), round(-msg.z, 3)))
    return out


def main(binary: Path, quav: str) -> dict:
    work = Path(tempfile.mkdtemp(prefix="px4-sitl-"))
    truth = work / "truth.csv"
    plant = subprocess.Popen(
        [quav, "plant", "--scenario", "external", "--speed", "1.0", "--no-truth", "--record", str(truth)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    result: dict = {"work": str(work)}
    px4 = None
    try:
        gcs = mavutil.mavlink_connection("udpin:127.0.0.1:14550", source_system=255)
        px4 = _px4(binary, work / "rootfs")
        hb = gcs.wait_heartbeat(timeout=60)
        result["autopilot"] = None if hb is None else hb.autopilot
        # PX4 refuses to arm until its preflight checks pass (EKF2 aligned, GPS checks): ask once a second
        for attempt in range(60):
            result["arm"] = _command(gcs, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            result["arm_attempts"] = attempt + 1
            if result["arm"] == 0:
                break
            result.setdefault("texts", []).extend(_texts(gcs, 1.0))
        nan = float("nan")
        result["takeoff"] = _command(gcs, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, nan)
        result["climb"] = _altitudes(gcs, 12)
        # PX4 ends AUTO.TAKEOFF within NAV_MC_ALT_RAD (0.8 m) of MIS_TAKEOFF_ALT (2.5 m) and loiters where it
        # is; a reposition to home + 2.5 m, as a ground station's "go to altitude", holds it at 2.5 m
        pos = gcs.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)
        home_amsl_m = (pos.alt - pos.relative_alt) / 1000.0
        result["reposition"] = _command(
            gcs, mavutil.mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, nan, nan, nan, home_amsl_m + TARGET_M
        )
        result["to_target"] = _altitudes(gcs, 10)
        result["hold"] = _altitudes(gcs, 10)
        result["land"] = _command(gcs, mavutil.mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan)
        result["descent"] = _altitudes(gcs, 20)
        hb = gcs.wait_heartbeat(timeout=5)
        result["armed_after"] = bool(hb and hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    finally:  # never leave a PX4 or a plant behind, whatever failed
        px4_out = ""
        if px4 is not None:
            px4.terminate()
            try:
                px4_out, _ = px4.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                px4.kill()
                px4_out, _ = px4.communicate()
        plant.terminate()
        try:
            plant_out, _ = plant.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            plant.kill()
            plant_out, _ = plant.communicate()
    result["px4_log"] = [
        line for line in px4_out.splitlines() if "INFO" in line or "ERROR" in line or "WARN" in line
    ]
    result["plant_log"] = plant_out.splitlines()[-20:]
    result["truth_csv"] = str(truth)
    return result


if __name__ == "__main__":
    if "--in-namespace" in sys.argv:  # a fresh network namespace: bring loopback up first
        subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    print(json.dumps(main(Path(os.environ["PX4_SITL_BIN"]), sys.argv[1])))
