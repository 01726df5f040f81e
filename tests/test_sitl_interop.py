"""The controller flies a simulator that follows PX4's conventions without knowing ours (issue 5, item 4).

The test simulator listens on a TCP port as PX4 simulators do, sends HIL_SENSOR with only the accel and gyro
groups set plus HIL_STATE_QUATERNION every tick (no RUN_ID, no GPS, no reset bit, no ODOMETRY), maps
``controls[i]`` to rotor speed as ``controls[i] · ω_max`` on PX4's quad-x motor order, and steps in lockstep.

Issue 18 adds the foreign simulator double (`tests/foreign_sim.py`: another home, another airframe, its own
physics, IMU-only HIL_SENSOR, truth before the sensors with FLU rates, zero thrust after 10 ms without an
answer) served on a TCP port and flown by our firmware's real socket loop.
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import samples
from foreign_sim import ForeignSim, serve_tcp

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
    assert (
        samples.logged_counts(err, "counters")["truth_after_sensor"] == 1
    )  # it noticed the truth comes after HIL_SENSOR and waited for it


# ------------------------------------------------------------------ the foreign simulator double (issue 18)


def test_the_foreign_double_flies_zero_thrust_when_no_answer_comes_within_10_ms() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(10)
    result: dict = {}
    sim = threading.Thread(target=serve_tcp, args=(server, 0.1, result), daemon=True)
    sim.start()
    silent = socket.create_connection(server.getsockname())  # reads nothing, answers nothing
    try:
        sim.join(timeout=20)
    finally:
        silent.close()
        server.close()
    assert not sim.is_alive() and "error" not in result, result
    assert result["sim"].zero_thrust_ticks == 25 and result["sim"].truth_enu()[2] == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("state_source", ["truth", "estimate"])
def test_our_firmware_flies_the_foreign_double_over_tcp(state_source: str) -> None:
    """The double on a TCP port (its 10 ms rule live), our FlightSoftware on the real socket loop: the
    references anchored at the start point, the double's home (40°, −74.3°) unknown to the scenario."""
    import logging

    from test_frame import foreign_setup

    from firmware_bridge.flight import FlightSoftware
    from firmware_bridge.lockstep import link

    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(30)
    result: dict = {}
    seconds = 15.0
    heights: list[float] = []
    double = ForeignSim()
    advance = double.advance

    def recording_advance(controls):  # the double's truth after every tick
        advance(controls)
        heights.append(double.truth_enu()[2])

    double.advance = recording_advance  # type: ignore[method-assign]
    sim = threading.Thread(
        target=serve_tcp, args=(server, seconds, result), kwargs={"sim": double}, daemon=True
    )
    sim.start()
    firmware = FlightSoftware(foreign_setup(duration_s=seconds), state_source=state_source, anchor="start")
    stop = threading.Event()
    sock = link.connect("127.0.0.1", server.getsockname()[1], stop, logging.getLogger("test"))
    assert sock is not None

    class Sink:
        def emit(self, samples) -> None:  # telemetry: not looked at here
            pass

    try:
        link.serve_connection(
            sock,
            firmware,
            codec.Parser.create(),
            Sink(),
            duration_s=None,
            stop=stop,
            log=logging.getLogger("test"),
        )
    finally:
        sock.close()
        sim.join(timeout=60)
        server.close()
    assert "error" not in result, result
    ticks = len(heights)
    assert ticks == round(seconds * 250)
    last = np.array(heights[-5 * 250 :])
    assert max(heights) < 1.5 + 0.5
    assert np.sqrt(np.mean((last - 1.5) ** 2)) < (0.1 if state_source == "truth" else 0.25), last[-10:]
    assert double.zero_thrust_ticks < 0.02 * ticks, double.zero_thrust_ticks  # late answers are rare
