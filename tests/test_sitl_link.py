"""SITL over MAVLink: `quav plant` and `quav controller` as two real processes in lockstep over TCP."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import samples

from firmware_bridge.lockstep.loopback import fly_loopback
from firmware_bridge.trajectories import from_params
from quav_sitl.contracts.params import load_setup
from quav_sitl.contracts.recording import read_csv_recording
from quav_sitl.lockstep import tick_profile

SCENARIO = "sitl-time-varying"


_free_port = samples.free_port


class _Watched(subprocess.Popen):
    """A process whose stderr a thread collects line by line, to wait for a log line (readiness)."""

    def __init__(self, cmd: list[str]) -> None:
        super().__init__(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.stderr:  # type: ignore[union-attr]
            self.lines.append(line)

    def err(self) -> str:
        return "".join(self.lines)

    def wait_line(self, text: str, *, after: int = 0, timeout_s: float = 60) -> int:
        """The index of the first line from ``after`` on that holds ``text``; fails if the process exits
        first or after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            for i in range(after, len(self.lines)):
                if text in self.lines[i]:
                    return i
            if self.poll() is not None:
                self.reader.join(timeout=5)
                if any(text in line for line in self.lines[after:]):
                    continue
                raise AssertionError(f"exited with {self.returncode} before {text!r}: {self.err()[-2000:]}")
            if time.monotonic() > deadline:
                raise AssertionError(f"no {text!r} within {timeout_s:.0f} s: {self.err()[-2000:]}")
            time.sleep(0.02)  # (the poll interval of this wait)


def _plant(port: int, *args: str) -> _Watched:
    cmd = [
        sys.executable,
        "-m",
        "quav_sitl",
        "--port",
        str(port),
        "--no-truth",
        "--scenario",
        SCENARIO,
        *args,
    ]
    return _Watched(cmd)


def _controller(port: int, *args: str) -> _Watched:
    cmd = [sys.executable, "-m", "firmware_bridge", "--port", str(port), "--no-telemetry", "--scenario", SCENARIO,
           *args]  # fmt: skip
    return _Watched(cmd)


def _finish(*procs: _Watched, timeout: float = 60) -> list[str]:
    errs = []
    for proc in procs:
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            proc.reader.join(timeout=5)
            raise AssertionError(f"process did not finish: {proc.err()[-2000:]}") from None
        proc.reader.join(timeout=5)
        err = proc.err()
        assert proc.returncode == 0, err[-2000:]
        errs.append(err)
    return errs


def _wait_rows(path: Path, rows: int, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and len(read_csv_recording(path)) >= rows:
            return
        time.sleep(0.05)
    raise AssertionError(f"{path} did not reach {rows} rows")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("order", "state_source"),
    [("plant-first", "truth"), ("controller-first", "truth"), ("plant-first", "estimate")],
)
def test_sitl_equals_the_in_process_run_bit_for_bit(order: str, state_source: str, tmp_path: Path) -> None:
    duration = "4"
    port = _free_port()
    truth = tmp_path / "truth.csv"
    plant_args = ("--duration", duration, "--record", str(truth))
    ctrl_args = ("--duration", duration, "--state-source", state_source)
    if order == "plant-first":
        plant = _plant(port, *plant_args)
        plant.wait_line("plant listening on tcp")
        ctrl = _controller(port, *ctrl_args)
    else:
        ctrl = _controller(port, *ctrl_args)
        ctrl.wait_line("waiting for the plant on tcp")  # it retries until the plant listens
        plant = _plant(port, *plant_args)
    _finish(plant, ctrl)
    sitl = read_csv_recording(truth)
    reference = fly_loopback(load_setup(SCENARIO, overrides={"duration_s": 4.0}), state_source=state_source)
    assert len(sitl) == len(reference.truth["t_us"]) == 201
    assert np.array_equal(sitl.data["t_us"], reference.truth["t_us"])
    for name in ("pos_enu_m", "vel_enu_mps", "euler_rad"):
        for k in range(3):
            assert np.array_equal(sitl.data[f"{name}_{k}"], reference.truth[name][:, k]), (
                f"{name}_{k} differs"
            )


def test_a_profiled_flight_with_blocking_waits_is_the_same_flight_and_logs_where_each_tick_goes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The wait policy and the tick profile change the wall time of a tick, never the flight."""
    monkeypatch.setenv(tick_profile.ENV_VAR, "1")
    port = _free_port()
    truth = tmp_path / "truth.csv"
    plant = _plant(port, "--duration", "2", "--record", str(truth), "--spin-us", "0")
    plant.wait_line("plant listening on tcp")
    ctrl = _controller(port, "--duration", "2", "--spin-us", "0")
    plant_err, ctrl_err = _finish(plant, ctrl)
    reference = fly_loopback(load_setup(SCENARIO, overrides={"duration_s": 2.0}), state_source="estimate")
    sitl = read_csv_recording(truth)
    assert np.array_equal(sitl.data["pos_enu_m_2"], reference.truth["pos_enu_m"][:, 2])
    profiles = [
        next(p for p in map(tick_profile.parse_summary, err.splitlines()) if p is not None)
        for err in (plant_err, ctrl_err)
    ]
    assert [p["ticks"] for p in profiles] == [500, 500]
    assert {"physics", "sensors", "encode", "send", "parse", "wait"} <= set(profiles[0]["us_per_tick"])
    assert {"decode", "estimator", "commander", "controller", "allocation", "encode", "send", "wait"} <= set(
        profiles[1]["us_per_tick"]
    )


@pytest.mark.slow
@pytest.mark.parametrize("state_source", ["truth", "estimate"])
def test_controller_killed_mid_flight_then_a_new_one_resumes_and_holds(
    state_source: str, tmp_path: Path
) -> None:
    port = _free_port()
    truth = tmp_path / "truth.csv"
    plant = _plant(port, "--duration", "8", "--record", str(truth))
    first = _controller(port, "--state-source", state_source)
    try:
        _wait_rows(truth, 100)  # 2 s of sim time flown
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=10)
        plant.wait_line("controller disconnected; waiting for a controller")
        flown = len(read_csv_recording(truth))
        time.sleep(0.5)  # deliberate: a window of wall time in which the plant must not fly on
        assert len(read_csv_recording(truth)) <= flown + 1  # the plant waits: no sim time without answers
        held_at = read_csv_recording(truth)
        second = _controller(port, "--state-source", state_source, "--duration", "8")
        errs = _finish(plant, second)
    finally:
        for proc in (plant, first):
            if proc.poll() is None:
                proc.kill()
    rec = read_csv_recording(truth)
    assert rec.data["t_us"][-1] == 8_000_000
    join = len(held_at) - 1
    p0 = np.array([held_at.data[f"pos_enu_m_{k}"][join] for k in range(3)])
    p_end = np.array([rec.data[f"pos_enu_m_{k}"][-1] for k in range(3)])
    # AUTO.LOITER where it took over: the hold point follows the fresh estimate for JOIN_SETTLE_S (2 s), so
    # it is the settled estimate, not the first fix (0.3 m horizontal, 0.6 m vertical noise): over 12 runs
    # here 0.23-0.39 m (0.18-1.07 m when the first fix's estimate was kept)
    assert np.linalg.norm(p_end - p0) < (0.3 if state_source == "truth" else 0.75)
    assert rec.data["pos_enu_m_2"][join:].min() > 1.0  # never fell
    assert samples.logged_counts(errs[1], "counters")["joined_in_flight"] == 1


@pytest.mark.slow
def test_plant_killed_then_restarted_controller_reconnects_and_reinitialises(tmp_path: Path) -> None:
    port = _free_port()
    truth1, truth2 = tmp_path / "t1.csv", tmp_path / "t2.csv"
    ctrl = _controller(port, "--state-source", "truth")
    plant = _plant(port, "--record", str(truth1))
    try:
        _wait_rows(truth1, 50)
        connected = ctrl.wait_line("connected to the plant")
        plant.send_signal(signal.SIGKILL)
        plant.wait(timeout=10)
        gone = ctrl.wait_line("the plant went away; reconnecting", after=connected)
        ctrl.wait_line("waiting for the plant on tcp", after=gone)  # it retries: it waits, it does not die
        assert ctrl.poll() is None
        plant = _plant(port, "--duration", "3", "--record", str(truth2))
        _finish(plant)
    finally:
        if plant.poll() is None:
            plant.kill()
    ctrl.send_signal(signal.SIGINT)
    (err,) = _finish(ctrl, timeout=5)
    assert samples.logged_counts(err, "counters")["runs"] == 2  # re-initialised on the new run's reset bit
    rec = read_csv_recording(truth2)
    assert rec.data["t_us"][-1] == 3_000_000
    assert abs(rec.data["pos_enu_m_2"][-1] - 2.3) < 0.1  # flying the spiral's climb again from t = 0


@pytest.mark.slow
def test_estimator_flown_spiral_tracks_within_20_cm() -> None:
    """Issue 5: `sitl-time-varying` on the estimator with realistic noise, truth vs reference, excluding
    the first 5 s and the 5 s after each mass step. (The loopback run is the SITL flight, bit for bit.)"""
    setup = load_setup(SCENARIO)
    run = fly_loopback(setup, state_source="estimate")
    t = run.truth["t_s"]
    traj = from_params(setup.scenario.reference)
    ref = np.array([traj.sample(x).pos_enu_m for x in t])
    err = np.linalg.norm(run.truth["pos_enu_m"] - ref, axis=1)
    steady = (t > 5) & ~((t >= 20) & (t < 25)) & ~((t >= 40) & (t < 45))
    rms = float(np.sqrt(np.mean(err[steady] ** 2)))
    est = np.array([s.pos_enu_m for s in run.telemetry])
    est_rms = float(np.sqrt(np.mean(np.sum((est - run.truth["pos_enu_m"][: len(est)]) ** 2, axis=1))))
    print(f"steady-state tracking RMS {rms:.3f} m; estimator position RMS {est_rms:.3f} m")
    assert rms <= 0.20
    assert est_rms <= 0.20


@pytest.mark.slow
def test_a_slow_first_answer_leaves_the_flight_bit_for_bit_the_in_process_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """docs/design.md §5: the plant holds the vehicle until the first answer; a controller that answers
    late (a cold compile, a loaded machine) flies the same flight as the in-process run."""
    import threading

    from firmware_bridge import controller
    from firmware_bridge.flight import FlightSoftware
    from quav_sitl.lockstep import codec

    original = FlightSoftware.handle
    delayed = []

    def slow_first_answer(self: FlightSoftware, msg):  # type: ignore[no-untyped-def]
        if msg.get_msgId() == codec.MSG_HIL_SENSOR and not delayed:
            delayed.append(msg.time_usec)
            time.sleep(0.5)  # deliberate, the late answer under test: ~125 ticks of the real-time hold go by
        return original(self, msg)

    monkeypatch.setattr(FlightSoftware, "handle", slow_first_answer)
    port = _free_port()
    truth = tmp_path / "truth.csv"
    plant = _plant(port, "--duration", "4", "--record", str(truth))
    config = controller.ControllerConfig(
        scenario=SCENARIO, port=port, duration_s=4.0, publish_telemetry=False, gcs=(), no_gcs=True
    )
    stop = threading.Event()
    flying = threading.Thread(target=controller.fly, args=(config,), kwargs={"stop": stop}, daemon=True)
    flying.start()
    (err,) = _finish(plant)
    stop.set()
    flying.join(timeout=10)
    assert delayed, "the controller never saw a HIL_SENSOR"
    held = int(err.split("the controller answered after ")[1].split()[0])
    assert held >= 50, err[-2000:]  # the hold ran on in real time while the answer was late
    sitl = read_csv_recording(truth)
    reference = fly_loopback(load_setup(SCENARIO, overrides={"duration_s": 4.0}), state_source="estimate")
    assert np.array_equal(sitl.data["t_us"], reference.truth["t_us"])
    for name in ("pos_enu_m", "vel_enu_mps", "euler_rad"):
        for k in range(3):
            assert np.array_equal(sitl.data[f"{name}_{k}"], reference.truth[name][:, k]), (
                f"{name}_{k} differs"
            )
