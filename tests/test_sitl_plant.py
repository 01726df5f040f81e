"""`quav plant` as a real process, driven by a client that does exactly what PX4's simulator_mavlink does.

The client connects over TCP, sends HEARTBEAT and MAV_CMD_SET_MESSAGE_INTERVAL for #115, and answers each
HIL_SENSOR with exactly one HIL_ACTUATOR_CONTROLS carrying its time_usec (lockstep).
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import samples
from pymavlink.dialects.v20 import common as mavlink

from quav_sitl.contracts.params import load_setup
from quav_sitl.contracts.recording import read_csv_recording
from quav_sitl.lockstep import codec
from quav_sitl.physics import hover_speed, steady_voltage

_free_port = samples.free_port


def _hover_controls(scenario: str) -> tuple[float, ...]:
    """Controls in [0, 1] whose steady rotor speeds carry the scenario's first mass."""
    setup = load_setup(scenario)
    vehicle = setup.vehicle
    w = hover_speed(vehicle, setup.scenario.mass.values_kg[0])
    return (steady_voltage(vehicle, w) / vehicle.motor.voltage_max_v,) * 4


class Px4LikeClient:
    """What PX4's simulator_mavlink does on its side of the TCP link, and no more."""

    def __init__(self, port: int, *, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:  # connect as PX4 does: retry until the simulator listens
            try:
                self.sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(timeout_s)
        self.mav = codec.endpoint("controller")
        self.parser = codec.Parser.create()
        self.queue: list = []

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def recv(self, *, timeout_s: float = 10.0):
        """The next message, or None on timeout."""
        self.sock.settimeout(timeout_s)
        while not self.queue:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                return None
            if not data:
                raise ConnectionError("plant closed the connection")
            self.queue.extend(self.parser.feed(data))
        return self.queue.pop(0)

    def next_of(self, kind: str, *, timeout_s: float = 10.0):
        while (msg := self.recv(timeout_s=timeout_s)) is not None:
            if msg.get_type() == kind:
                return msg
        return None

    def start(self, *, interval_115_us: int) -> None:
        self.send(codec.encode_heartbeat(self.mav))
        self.send(codec.encode_message_interval(self.mav, codec.MSG_HIL_STATE_QUATERNION, interval_115_us))

    def answer(self, sensor, controls: tuple[float, ...], *, armed: bool = True) -> None:
        self.send(codec.encode_actuators(self.mav, sensor.time_usec, controls, armed=armed))

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def plant_process(tmp_path: Path) -> Iterator:
    procs = []

    def start(*args: str) -> tuple[subprocess.Popen, int]:
        port = _free_port()
        cmd = [sys.executable, "-m", "quav_sitl", "--port", str(port), "--no-truth", *args]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(proc)
        return proc, port

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10)


def test_px4_style_client_drives_the_plant_in_lockstep(plant_process, tmp_path: Path) -> None:
    record = tmp_path / "truth.csv"
    proc, port = plant_process("--scenario", "hover", "--duration", "2", "--record", str(record))
    client = Px4LikeClient(port)
    first = client.recv()
    assert first.get_type() == "NAMED_VALUE_INT" and first.name == codec.RUN_ID_NAME
    run_id = first.value
    client.start(interval_115_us=20_000)  # every 5th tick at 250 Hz
    controls = _hover_controls("hover")
    times, gps_times, quat_times = [], [], []
    acked = False
    held: list[int] = []
    t0 = None
    while True:
        msg = client.recv(timeout_s=10)
        assert msg is not None, "the plant stopped sending before the run ended"
        kind = msg.get_type()
        if kind == "NAMED_VALUE_INT" and msg.name == codec.RUN_T0_NAME:
            t0 = codec.decode_run_t0(msg)
        elif kind == "HIL_SENSOR" and t0 is None:  # the hold: sim time passes, nothing is flown
            assert msg.time_usec > 0 and not msg.fields_updated & codec.FIELDS_RESET
            held.append(msg.time_usec)
            if len(held) == 3:  # PX4 answers once some sim time has passed
                client.answer(msg, controls)
        elif kind == "HIL_SENSOR":
            if not times:
                assert msg.fields_updated & codec.FIELDS_RESET  # the run's first flown tick
                assert msg.fields_updated & codec.FIELDS_ALL == codec.FIELDS_ALL
            else:
                assert not msg.fields_updated & codec.FIELDS_RESET
            times.append(msg.time_usec - t0)
            client.answer(msg, controls)
            if msg.time_usec - t0 >= 1_996_000:
                break
        elif kind == "HIL_GPS" and t0 is not None:
            gps_times.append(msg.time_usec - t0)
            assert msg.fix_type == 3 and abs(msg.lat - 473977420) < 1000
        elif kind == "HIL_STATE_QUATERNION" and t0 is not None:
            quat_times.append(msg.time_usec - t0)
        elif kind == "COMMAND_ACK":
            assert msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            assert msg.result == mavlink.MAV_RESULT_ACCEPTED
            acked = True
    assert acked
    assert held[:3] == [4000, 8000, 12000]  # every time_usec > 0, one tick apart
    assert t0 == held[-1] + 4000  # the flight goes on from the tick after the last held one
    assert times == list(range(0, 2_000_000, 4000))  # one tick per answer, no gap, no repeat
    assert gps_times == [t for t in times if t % 100_000 == 0]  # 10 Hz
    # the interval request applies from the tick after the ack; after that every 5th tick
    assert quat_times[-10:] == [t for t in times if t % 20_000 == 0][-10:]
    assert proc.wait(timeout=10) == 0
    truth = read_csv_recording(record)
    assert truth.metadata["run_id"] == run_id
    assert len(truth) == 101 and truth.data["t_us"][-1] == 2_000_000  # 50 Hz, t = 0 … 2 s
    # hover controls at the true mass hold the vehicle: within 1 mm of its start (DESIGN hover check)
    assert abs(truth.data["pos_enu_m_2"] - 2.0).max() < 1e-3


def test_stall_then_reconnect_resumes_the_same_run(plant_process) -> None:
    proc, port = plant_process("--scenario", "hover", "--duration", "5", "--set", "stall_log_s=0.3")
    client = Px4LikeClient(port)
    run_id = client.recv().value
    controls = _hover_controls("hover")
    client.answer(client.next_of("HIL_SENSOR"), controls)  # the first held tick: the hold ends
    t0 = codec.decode_run_t0(client.next_of("NAMED_VALUE_INT"))
    for _ in range(50):
        client.answer(client.next_of("HIL_SENSOR"), controls)
    pending = client.next_of("HIL_SENSOR")  # t = 50 ticks: do not answer it
    assert pending.time_usec == t0 + 50 * 4000
    # after the first answer no sim time passes without an answer
    assert client.next_of("HIL_SENSOR", timeout_s=1.0) is None
    client.close()
    again = Px4LikeClient(port)
    hello = again.recv()
    assert hello.get_type() == "NAMED_VALUE_INT" and hello.value == run_id  # the same run
    assert again.next_of("NAMED_VALUE_INT").name == codec.HOLD_NAME  # held until it answers
    held = again.next_of("HIL_SENSOR")
    assert held.time_usec > pending.time_usec  # time never goes back
    again.answer(held, controls)
    t0_again = codec.decode_run_t0(again.next_of("NAMED_VALUE_INT"))
    resent = again.next_of("HIL_SENSOR")
    assert resent.time_usec == t0_again + 50 * 4000 > held.time_usec
    assert not resent.fields_updated & codec.FIELDS_RESET
    # the same pending tick: the same readings (the hold drew from its own generator)
    assert (resent.xacc, resent.ygyro, resent.abs_pressure) == (
        pending.xacc,
        pending.ygyro,
        pending.abs_pressure,
    )
    again.answer(resent, controls)
    assert again.next_of("HIL_SENSOR").time_usec == resent.time_usec + 4000
    again.close()
    proc.terminate()
    _, err = proc.communicate(timeout=5)
    assert proc.returncode == 0
    assert "lockstep stall: no answer to t=0.200 s" in err
    assert samples.logged_counts(err, "counters")["connections"] == 2


def test_bad_input_on_the_plant_port_is_counted_and_ignored(plant_process) -> None:
    proc, port = plant_process("--scenario", "hover", "--duration", "5")
    client = Px4LikeClient(port)
    client.recv()  # RUN_ID
    controls = _hover_controls("hover")
    client.answer(client.next_of("HIL_SENSOR"), controls)  # a held tick: the hold ends
    assert client.next_of("NAMED_VALUE_INT").name == codec.RUN_T0_NAME
    sensor = client.next_of("HIL_SENSOR")
    t0 = sensor.time_usec
    client.send(b"\x00garbage\xff" * 20)  # random bytes
    frame = bytearray(codec.encode_actuators(client.mav, sensor.time_usec, controls, armed=True))
    frame[-1] ^= 0xFF  # bad CRC
    client.send(bytes(frame))
    client.send(codec.encode_actuators(client.mav, sensor.time_usec + 999, controls, armed=True))  # stale
    assert client.next_of("HIL_SENSOR", timeout_s=0.5) is None  # none of these was an answer
    client.send(codec.encode_actuators(client.mav, sensor.time_usec, (math.nan, 0.5, 2.0, 0.5), armed=True))
    sensor = client.next_of("HIL_SENSOR")  # NaN/out-of-range answer: counted, last command held
    assert sensor.time_usec == t0 + 4000
    client.send(client.mav.system_time_encode(0, 0).pack(client.mav))  # a valid but unexpected message
    for _ in range(100):
        client.answer(sensor, controls)
        sensor = client.next_of("HIL_SENSOR")
    assert sensor.time_usec == t0 + 101 * 4000
    assert all(math.isfinite(v) for v in (sensor.xacc, sensor.yacc, sensor.zacc, sensor.xgyro))
    assert abs(sensor.zacc + 9.81) < 1.0  # still hovering: specific force ≈ −g in FRD
    client.close()
    proc.terminate()
    _, err = proc.communicate(timeout=5)
    assert proc.returncode == 0, err
    for kind in ("bad_data", "stale_answers", "invalid_controls", "ignored_messages"):
        assert err.count(f"rejected input from the controller: {kind}") == 1  # logged once per kind
    counts = samples.logged_counts(err, "counters")
    assert counts["stale_answers"] == 1 and counts["invalid_controls"] == 1


def test_plant_exits_zero_on_sigint_while_waiting(plant_process) -> None:
    proc, port = plant_process("--scenario", "hover")
    client = Px4LikeClient(port)
    client.recv()
    start = time.monotonic()
    proc.send_signal(2)
    assert proc.wait(timeout=2) == 0
    assert time.monotonic() - start < 2.0
    client.close()


def _plant_on_a_taken_port() -> tuple[subprocess.CompletedProcess[str], int]:
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen(1)
        port = held.getsockname()[1]
        run = subprocess.run(
            [sys.executable, "-m", "quav_sitl", "--port", str(port), "--no-truth"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    return run, port


def test_second_plant_on_a_taken_port_fails_cleanly() -> None:
    run, port = _plant_on_a_taken_port()
    assert run.returncode == 1
    assert f"cannot listen on tcp 127.0.0.1:{port}: Address already in use" in run.stderr


def test_the_plant_says_it_loads_its_kernels_before_it_listens() -> None:
    """A first start compiles for seconds: the log says so before anything else can look stuck."""
    err = _plant_on_a_taken_port()[0].stderr  # it stops at once after its kernels: the port is taken
    loading = err.index("loading the plant's kernels (a first start compiles them: several seconds)")
    ready = err.index("plant's kernels ready in ")
    assert loading < ready < err.index("cannot listen on tcp"), err
    ready_line = err[ready:].splitlines()[0]
    assert ready_line.endswith(("s (compiled)", "s (from numba's cache)")), ready_line


def test_a_runaway_vehicle_faster_than_hil_gps_can_say_is_encoded_saturated() -> None:
    """HIL_GPS velocities are int16 cm/s: 400 m/s saturates at 327.67 m/s instead of failing to encode."""
    from quav_sitl.lockstep import codec
    from quav_sitl.physics.sensors import GpsSample

    fast = GpsSample(
        t_us=1_000_000, lat_deg_e7=473977420, lon_deg_e7=85455940, alt_mm=490_000,
        vel_ned_cm_s=(40000, -40000, 40000), ground_speed_cm_s=70000, cog_cdeg=31500, eph_cm=30, epv_cm=40,
    )  # fmt: skip
    msg = codec.Parser.create().feed(codec.encode_gps(codec.endpoint("plant"), fast))[0]
    assert (msg.vn, msg.ve, msg.vd, msg.vel) == (32767, -32768, 32767, 65534)


@pytest.mark.parametrize("command", ["plant", "controller"])
def test_an_existing_record_file_is_refused_in_one_line_not_overwritten(command: str, tmp_path: Path) -> None:
    record = tmp_path / "flight.csv"
    record.write_text("earlier data\n")
    run = subprocess.run(
        [sys.executable, "-m", "quav_sitl.tools.cli", command, "--scenario", "hover", "--record", str(record),
         "--no-truth" if command == "plant" else "--no-telemetry", "--port", str(samples.free_port())],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert run.returncode == 1
    assert f"cannot record to {record}: the file exists (remove it or name another)" in run.stderr
    assert "Traceback" not in run.stderr
    assert record.read_text() == "earlier data\n"
