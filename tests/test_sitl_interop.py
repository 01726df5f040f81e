"""The controller flies a simulator that follows PX4's conventions without knowing ours (issue 5, item 4).

The test simulator listens on a TCP port as PX4 simulators do, sends HIL_SENSOR with only the accel and gyro
groups set plus HIL_STATE_QUATERNION every tick (no RUN_ID, no GPS, no reset bit, no ODOMETRY), maps
``controls[i]`` to rotor speed as ``controls[i] · ω_max`` on PX4's quad-x motor order, and steps in lockstep.
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
from pathlib import Path

from quav_sitl.contracts import frames, params
from quav_sitl.contracts.params import load_setup
from quav_sitl.lockstep import codec
from quav_sitl.physics import Plant, RotorCommand, steady_voltage

SETPOINT = (1.0, -0.5, 2.0)


def _foreign_simulator(server: socket.socket, ticks: int, result: dict) -> None:
    setup = load_setup(
        "hover",
        overrides={
            "vehicle": "px4-quadx",
            "noise": "none",
            "initial": {"pos_enu_m": [0.0, 0.0, 0.0], "on_ground": True},
        },
    )
    plant = Plant(setup, seed=3)
    vehicle = setup.vehicle
    mav = codec.endpoint("plant")
    parser = codec.Parser.create()
    conn, _ = server.accept()
    conn.settimeout(10)
    for _ in range(ticks):
        imu = plant.sensors()
        truth = plant.truth()
        out = codec.encode_sensor(mav, imu, fields=codec.FIELDS_ACCEL | codec.FIELDS_GYRO)
        out += codec.encode_state_quaternion(mav, truth, frames.ZURICH, gravity_mps2=vehicle.gravity_mps2)
        conn.sendall(out)
        answer = None
        while answer is None:
            data = conn.recv(65536)
            if not data:
                result["error"] = "controller hung up"
                return
            for msg in parser.feed(data):
                if msg.get_msgId() == codec.MSG_HIL_ACTUATOR_CONTROLS and msg.time_usec == imu.t_us:
                    answer = msg
        # PX4's convention: rotor speed = controls[i] · ω_max, quad-x motor order (the vehicle file's order)
        speeds = [answer.controls[i] * vehicle.motor.speed_max_rad_s for i in range(4)]
        plant.advance_tick(RotorCommand(voltage_v=tuple(steady_voltage(vehicle, w) for w in speeds)))
    result["final"] = plant.truth().pos_enu_m
    result["mode"] = answer.mode
    conn.close()


def test_controller_flies_a_px4_convention_simulator_to_a_hover_setpoint(tmp_path: Path) -> None:
    # the controller is told the simulator's conventions by its vehicle file: quad-x order, speed commands
    quadx = (Path(params.__file__).parents[1] / "data" / "vehicles" / "px4-quadx.toml").read_text()
    vehicle_file = tmp_path / "px4-quadx-speed.toml"
    vehicle_file.write_text(quadx.replace('command = "voltage"', 'command = "speed"'))
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(60)
    port = server.getsockname()[1]
    result: dict = {}
    ticks = 250 * 20  # 20 s of sim time
    sim = threading.Thread(target=_foreign_simulator, args=(server, ticks, result), daemon=True)
    sim.start()
    cmd = [
        sys.executable, "-m", "firmware_bridge", "--port", str(port), "--no-telemetry", "--scenario", "hover",
        "--state-source", "truth", "--set", f"vehicle={vehicle_file}",
        "--set", f"reference.pos_enu_m={list(SETPOINT)}", "--set", "noise=none",
    ]  # fmt: skip
    ctrl = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    try:
        sim.join(timeout=240)
        assert not sim.is_alive(), "the lockstep exchange did not finish"
    finally:
        ctrl.terminate()
        _, err = ctrl.communicate(timeout=10)
        server.close()
    assert "error" not in result, result
    assert result["mode"] == codec.MODE_ARMED
    distance = math.dist(result["final"], SETPOINT)
    assert distance < 0.1, (result["final"], err[-1500:])
    assert "'truth_after_sensor': 1" in err  # it noticed the truth comes after HIL_SENSOR and waited for it
