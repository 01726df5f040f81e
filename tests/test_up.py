"""`quav up` (issue 9 item 1, first slice): the whole stack as processes, ready, flying, stopped cleanly."""

from __future__ import annotations

import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import samples

from quav_sitl.contracts import frames
from quav_sitl.tools import cli, up
from quav_sitl.tools.options import build_config
from quav_sitl.tools.zenoh_io import ZenohOptions

_free_port = samples.free_port


def _port_is_free(port: int) -> bool:
    """Free to listen on as the plant does (SO_REUSEADDR: a closed run's TIME_WAIT does not count)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(("127.0.0.1", port))
            sock.listen(1)
        except OSError:
            return False
    return True


def _parse(argv: list[str]) -> up.UpConfig:
    return build_config(up.UpConfig, cli.subcommand_parser("up").parse_args(argv))


def test_config_from_flags() -> None:
    config = _parse(["--vehicles", "2", "--instance", "3", "--zenoh-listen", "tcp/127.0.0.1:17000",
                     "--no-predictor", "--speed", "2", "--duration", "5"])  # fmt: skip
    assert config.instances == (3, 4)
    assert config.connect_endpoints == ("tcp/127.0.0.1:17000",)
    names = [c.name for c in up.plan(config)]
    assert names == ["router", "plant-4", "plant-5", "controller-4", "controller-5"]
    plant = up.plan(config)[1].argv
    assert plant[plant.index("--instance") + 1] == "3" and plant[plant.index("--speed") + 1] == "2.0"
    assert plant[plant.index("--zenoh-connect") + 1] == "tcp/127.0.0.1:17000"
    no_router = _parse(["--no-router", "--zenoh-connect", "tcp/10.0.0.1:7447"])
    assert [c.kind for c in up.plan(no_router)] == ["plant", "controller", "predictor"]
    assert no_router.connect_endpoints == ("tcp/10.0.0.1:7447",)


@pytest.mark.parametrize("argv", [["--vehicles", "0"], ["--ready-timeout", "0"]])
def test_bad_options_are_config_errors(argv: list[str]) -> None:
    from quav_sitl.contracts.config import ConfigError

    with pytest.raises(ConfigError):
        _parse(argv)


def _lines(proc: subprocess.Popen[str], deadline: float) -> Iterator[str]:
    """Lines of ``proc``'s stdout until EOF or ``deadline`` (a reader thread: no buffering surprises)."""
    assert proc.stdout is not None
    lines: queue.Queue[str | None] = queue.Queue()
    stdout = proc.stdout

    def read() -> None:
        for line in stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=read, daemon=True).start()
    while (remaining := deadline - time.monotonic()) > 0:
        try:
            line = lines.get(timeout=remaining)
        except queue.Empty:
            return
        if line is None:
            return
        yield line


@pytest.mark.slow
def test_up_two_vehicles_fly_and_stop_cleanly(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import common as mavlink

    from quav_sitl.tools import zenoh_io
    from quav_sitl.tools.zenoh_io import ZenohOptions

    first = 20  # instances 20 and 21: plants on TCP 4580/4581, ground stations on UDP 14560/14561
    for port in (4560 + first, 4561 + first):
        if not _port_is_free(port):
            pytest.fail(
                f"TCP port {port} (the plant of instance {port - 4560}) is in use; free it to run this test"
            )
    gcs_socks = {}
    for name, port in (("shared", 0), (first, 14540 + first), (first + 1, 14541 + first)):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", port))
        s.setblocking(False)
        gcs_socks[name] = s
    shared_url = f"udpout:127.0.0.1:{gcs_socks['shared'].getsockname()[1]}"
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    argv = ["--vehicles", "2", "--instance", str(first), "--speed", "max", "--duration", "20",
            "--zenoh-listen", endpoint, "--gcs", shared_url]  # fmt: skip
    stderr_path = tmp_path / "up.stderr"
    pids: dict[str, int] = {}
    seen: set[int] = set()
    with stderr_path.open("w") as stderr:
        proc = subprocess.Popen(
            [sys.executable, "-m", "quav_sitl.tools.cli", "up", *argv],
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
        )
    try:
        # Subscribe as soon as the router accepts (the predictor starts before the vehicles), so that
        # no sample of a fast (--speed max) flight is missed.
        router = ("127.0.0.1", int(endpoint.rsplit(":", 1)[1]))
        deadline = time.monotonic() + 30.0
        while not up._port_accepts(router):
            assert time.monotonic() < deadline, f"router never listened:\n{stderr_path.read_text()}"
            assert proc.poll() is None, f"quav up exited early:\n{stderr_path.read_text()}"
            time.sleep(0.05)
        with zenoh_io.open_session(ZenohOptions(connect=(endpoint,))) as session:
            sub = zenoh_io.declare_subscriber_channels(session, ["quav/21/telemetry", "quav/22/telemetry"])
            table = ""
            for line in _lines(proc, time.monotonic() + 45.0):
                table += line
                match = re.match(r"^\s+((?:router|plant|controller|predictor)\S*)\s+(\d+)\s", line)
                if match:
                    pids[match[1]] = int(match[2])
                if line.startswith("  alerts:"):
                    break
            assert "alerts:" in table, (
                f"no status table; stdout {table!r}; stderr:\n{stderr_path.read_text()}"
            )
            assert set(pids) == {
                "router",
                "plant-21",
                "plant-22",
                "controller-21",
                "controller-22",
                "predictor",
            }
            assert f"quav alerts --zenoh-connect {endpoint}" in table
            assert f"MAVLink sysid 21 to {shared_url}, udpout:127.0.0.1:14560" in table
            assert f"MAVLink sysid 22 to {shared_url}, udpout:127.0.0.1:14561" in table

            # heartbeats: both sysids on the shared endpoint, each on its own 14540 + i
            heartbeats: dict[object, set[int]] = {name: set() for name in gcs_socks}
            positions: dict[int, tuple[float, float]] = {}
            parsers = {name: mavlink.MAVLink(None) for name in gcs_socks}
            want = {"shared": {21, 22}, first: {21}, first + 1: {22}}
            deadline = time.monotonic() + 15.0
            while (heartbeats != want or len(positions) < 2) and time.monotonic() < deadline:
                for name, s in gcs_socks.items():
                    try:
                        data = s.recv(65535)
                    except BlockingIOError:
                        continue
                    for m in parsers[name].parse_buffer(data) or []:
                        if m.get_type() == "HEARTBEAT":
                            heartbeats[name].add(m.get_srcSystem())
                        elif m.get_type() == "GLOBAL_POSITION_INT":
                            positions[m.get_srcSystem()] = (m.lat / 1e7, m.lon / 1e7)
                time.sleep(0.01)
            assert heartbeats == want, f"heartbeats {heartbeats}; stderr:\n{stderr_path.read_text()}"
            # distinct spawn points: 5 m apart on the map
            home = frames.ZURICH
            east = {
                v: frames.geodetic_to_enu(home, frames.GeoPoint(lat, lon, home.alt_m))[0]
                for v, (lat, lon) in positions.items()
            }
            assert east[22] - east[21] == pytest.approx(5.0, abs=0.5)

            deadline = time.monotonic() + 15.0
            while seen != {21, 22} and time.monotonic() < deadline:
                sample = sub.recv(timeout_s=0.5)
                if sample is not None:
                    vehicle = zenoh_io.vehicle_from_key(str(sample.key_expr))
                    if vehicle is not None:
                        seen.add(vehicle)
            assert seen == {21, 22}, f"telemetry seen from {seen}; stderr:\n{stderr_path.read_text()}"
            assert proc.poll() is None, "the stack stopped before SIGINT"

            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=5.0) == 0, stderr_path.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for s in gcs_socks.values():
            s.close()
    for name, pid in pids.items():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
            pytest.fail(f"{name} (pid {pid}) is still alive")
    log = stderr_path.read_text()
    assert "[plant-21] " in log and "[controller-22] " in log and "[router] " in log and "[predictor] " in log


def test_stop_all_kills_what_ignores_sigint() -> None:
    child = up.Child("stubborn", "plant", [sys.executable, "-c",
                     "import signal, sys, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                     "print('up', flush=True); time.sleep(60)"], ready_line="up")  # fmt: skip
    sink = _Sink()
    up._start(child, out=sink)
    assert child.ready.wait(10.0)
    started = time.monotonic()
    up.stop_all([child], grace_s=0.5)
    assert time.monotonic() - started < 3.0
    assert child.process is not None and child.process.returncode == -signal.SIGKILL
    assert "[stubborn] up" in sink.text


class _Sink:
    def __init__(self) -> None:
        self.text = ""
        self._lock = threading.Lock()

    def write(self, text: str) -> int:
        with self._lock:
            self.text += text
        return len(text)

    def flush(self) -> None:
        pass


@pytest.mark.slow
def test_up_reports_a_child_that_dies_and_stops_the_stack(tmp_path: Path) -> None:
    if not _port_is_free(4560):
        pytest.fail("TCP port 4560 (the plant of instance 0) is in use; free it to run this test")
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    argv = ["--no-predictor", "--speed", "1", "--duration", "60", "--zenoh-listen", endpoint]
    stderr_path = tmp_path / "up.stderr"
    with stderr_path.open("w") as stderr:
        proc = subprocess.Popen(
            [sys.executable, "-m", "quav_sitl.tools.cli", "up", *argv],
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
        )
    pids: dict[str, int] = {}
    try:
        for line in _lines(proc, time.monotonic() + 45.0):
            match = re.match(r"^\s+((?:router|plant|controller)\S*)\s+(\d+)\s", line)
            if match:
                pids[match[1]] = int(match[2])
            if line.startswith("  alerts:"):
                break
        assert set(pids) == {"router", "plant-1", "controller-1"}, stderr_path.read_text()
        os.kill(pids["controller-1"], signal.SIGKILL)
        assert proc.wait(timeout=5.0) == 1, stderr_path.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert f"quav up: controller-1 exited with code {-signal.SIGKILL}" in stderr_path.read_text()
    for name, pid in pids.items():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
            pytest.fail(f"{name} (pid {pid}) is still alive")


def _gone(pid: int) -> bool:
    """Not running: no such process, or a zombie waiting for its new parent to reap it."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


def _start_up(argv: list[str], stderr_path: Path) -> tuple[subprocess.Popen[str], dict[str, int]]:
    with stderr_path.open("w") as stderr:
        proc = subprocess.Popen(
            [sys.executable, "-m", "quav_sitl.tools.cli", "up", *argv],
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
        )
    pids: dict[str, int] = {}
    for line in _lines(proc, time.monotonic() + 45.0):
        match = re.match(r"^\s+((?:router|plant|controller|predictor)\S*)\s+(\d+)\s", line)
        if match:
            pids[match[1]] = int(match[2])
        if line.startswith("  alerts:"):
            break
    return proc, pids


@pytest.mark.slow
def test_up_restarts_a_dead_controller_which_rejoins_the_flight_in_loiter(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import common as mavlink

    from firmware_bridge.gcs import px4

    instance = 30
    if not _port_is_free(4560 + instance):
        pytest.fail(f"TCP port {4560 + instance} is in use; free it to run this test")
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    argv = ["--no-predictor", "--speed", "1", "--duration", "60", "--instance", str(instance), "--restart",
            "always", "--zenoh-listen", endpoint, "--gcs", f"udpout:127.0.0.1:{gcs.getsockname()[1]}"]  # fmt: skip
    stderr_path = tmp_path / "up.stderr"
    proc, pids = _start_up(argv, stderr_path)
    parser = mavlink.MAVLink(None)

    def heartbeat(predicate: object, timeout_s: float) -> object:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data = gcs.recv(65535)
            except TimeoutError:
                continue
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and predicate(m):  # type: ignore[operator]
                    return m
        raise AssertionError(f"no such heartbeat in {timeout_s} s:\n{stderr_path.read_text()}")

    try:
        assert "controller-31" in pids, stderr_path.read_text()
        heartbeat(lambda m: px4.mode_name(*px4.decode(m.custom_mode)) == "AUTO.MISSION", 15)
        os.kill(pids["controller-31"], signal.SIGKILL)
        # the new controller's first heartbeats come before it has joined (MAV_STATE_BOOT); then it holds
        resumed = heartbeat(
            lambda m: (
                px4.mode_name(*px4.decode(m.custom_mode)) == "AUTO.LOITER"
                and m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            ),
            30,
        )
        assert resumed.system_status == mavlink.MAV_STATE_ACTIVE  # type: ignore[attr-defined]
        assert proc.poll() is None, stderr_path.read_text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=5.0) == 0, stderr_path.read_text()
    finally:
        gcs.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    log = stderr_path.read_text()
    assert f"quav up: controller-31 exited with code {-signal.SIGKILL}" in log
    assert "quav up: restarting controller-31 (restart 1;" in log


def test_sigkill_of_up_leaves_no_orphans(tmp_path: Path) -> None:
    instance = 40
    if not _port_is_free(4560 + instance):
        pytest.fail(f"TCP port {4560 + instance} is in use; free it to run this test")
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    argv = [
        "--no-predictor",
        "--no-gcs",
        "--speed",
        "1",
        "--instance",
        str(instance),
        "--zenoh-listen",
        endpoint,
    ]
    proc, pids = _start_up(argv, tmp_path / "up.stderr")
    try:
        assert set(pids) == {"router", "plant-41", "controller-41"}, (tmp_path / "up.stderr").read_text()
        proc.kill()
        proc.wait()
        # no orphans is the promise here (the 2 s stop is tested elsewhere): the router once took
        # longer than 5 s to go after its SIGTERM in CI, cause not found; since then a stop signal
        # arms a 5 s SIGALRM in every child (quav_sitl.tools.process.EXIT_DEADLINE_S)
        deadline = time.monotonic() + 10.0
        while not all(_gone(pid) for pid in pids.values()) and time.monotonic() < deadline:
            time.sleep(0.05)
        alive = [name for name, pid in pids.items() if not _gone(pid)]
        assert not alive, f"orphans left running: {alive}"
    finally:
        for pid in pids.values():
            if not _gone(pid):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.slow
def test_a_killed_router_is_restarted_and_telemetry_resumes(tmp_path: Path) -> None:
    from quav_sitl.tools import zenoh_io

    instance = 45
    if not _port_is_free(4560 + instance):
        pytest.fail(f"TCP port {4560 + instance} is in use; free it to run this test")
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    argv = ["--no-predictor", "--no-gcs", "--speed", "1", "--instance", str(instance), "--restart", "always",
            "--duration", "120", "--zenoh-listen", endpoint]  # fmt: skip
    stderr_path = tmp_path / "up.stderr"
    proc, pids = _start_up(argv, stderr_path)
    try:
        assert "router" in pids, stderr_path.read_text()
        with zenoh_io.open_session(zenoh_io.ZenohOptions(connect=(endpoint,))) as session:
            sub = zenoh_io.declare_subscriber_channel(session, zenoh_io.telemetry_key(instance + 1))
            assert sub.recv(timeout_s=20) is not None, stderr_path.read_text()
            os.kill(pids["router"], signal.SIGKILL)
            sub.drain()
            resumed = 0
            deadline = time.monotonic() + 30
            while resumed < 50 and time.monotonic() < deadline:
                if sub.recv(timeout_s=0.5) is not None:
                    resumed += 1
            assert resumed >= 50, f"telemetry did not resume:\n{stderr_path.read_text()}"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=5.0) == 0, stderr_path.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    log = stderr_path.read_text()
    assert "quav up: router exited with code -9" in log and "quav up: restarting router" in log


def _crashing_predictor() -> up.Child:
    """A child that is ready at once and dies 0.2 s later, every time it is started."""
    code = "print('serving', flush=True); import time; time.sleep(0.2); raise SystemExit(3)"
    return up.Child("predictor", "predictor", [sys.executable, "-c", code], ready_line="serving")


def _supervise(config: up.UpConfig, child: up.Child, stop: threading.Event) -> int:
    """Supervise `child` beside a plant that flies on (the stack ends when every plant has flown)."""
    import io

    code = "print('plant listening on tcp', flush=True); import time; time.sleep(60)"
    plant = up.Child("plant-1", "plant", [sys.executable, "-c", code], ready_line="plant listening on tcp")
    try:
        return up._supervise_with(
            config, [child, plant], stop=stop, out=io.StringIO(), log_out=io.StringIO(), tokens=set
        )
    finally:
        up.stop_all([child, plant])


def test_a_crash_loop_stops_the_stack_after_max_restarts_within_the_window(monkeypatch) -> None:
    monkeypatch.setattr(up, "RESTART_BACKOFF_S", 0.01)
    config = _parse(["--restart", "always", "--no-router"])
    child = _crashing_predictor()
    assert _supervise(config, child, threading.Event()) == 1
    assert child.restarts == up.MAX_RESTARTS - 1  # the 5th death within 60 s stops the stack


@pytest.mark.slow
def test_deaths_spread_beyond_the_window_are_restarted_without_end(monkeypatch) -> None:
    """A long run survives many faults: only deaths within RESTART_WINDOW_S count against the budget."""
    monkeypatch.setattr(up, "RESTART_BACKOFF_S", 0.3)
    monkeypatch.setattr(up, "RESTART_WINDOW_S", 0.4)  # each death is > 0.5 s after the last one
    config = _parse(["--restart", "always", "--no-router"])
    child = _crashing_predictor()
    stop = threading.Event()

    def stop_after_many() -> None:
        deadline = time.monotonic() + 30
        while child.restarts < 2 * up.MAX_RESTARTS and time.monotonic() < deadline:
            time.sleep(0.02)
        stop.set()

    watcher = threading.Thread(target=stop_after_many, daemon=True)
    watcher.start()
    assert _supervise(config, child, stop) == 0
    assert child.restarts >= 2 * up.MAX_RESTARTS


@pytest.mark.slow
def test_a_controller_that_exits_0_mid_run_is_restarted(monkeypatch) -> None:
    """A SIGTERM'd controller exits 0, but its plant still waits in lockstep: that is a death, not the
    end of the run (found by the soak: the vehicle was left waiting for good)."""
    import io

    monkeypatch.setattr(up, "RESTART_BACKOFF_S", 0.01)
    config = _parse(["--restart", "always", "--no-router"])
    plant_code = "print('plant listening on tcp', flush=True); import time; time.sleep(60)"
    plant = up.Child(
        "plant-1", "plant", [sys.executable, "-c", plant_code], ready_line="plant listening on tcp"
    )
    ctrl_code = "print('connected to the plant', flush=True); import time; time.sleep(0.3)"  # then exit 0
    ctrl = up.Child("controller-1", "controller", [sys.executable, "-c", ctrl_code],
                    ready_line="connected to the plant")  # fmt: skip
    stop = threading.Event()

    def stop_after_restarts() -> None:
        deadline = time.monotonic() + 30
        while ctrl.restarts < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        stop.set()

    threading.Thread(target=stop_after_restarts, daemon=True).start()
    try:
        code = up._supervise_with(
            config, [plant, ctrl], stop=stop, out=io.StringIO(), log_out=io.StringIO(), tokens=set
        )
    finally:
        up.stop_all([plant, ctrl])
    assert code == 0 and ctrl.restarts >= 2


ROOT = Path(__file__).resolve().parents[1]
ACL = ROOT / "examples" / "zenoh" / "acl"


def _config(argv: list[str]) -> up.UpConfig:
    """`quav up`'s config as `run` builds it (the role flags first, then `build_config`)."""
    return up.config_from_args(cli.subcommand_parser("up").parse_args(argv))


def _zenoh_of(child: up.Child) -> ZenohOptions:
    """The zenoh options the child builds from its own argv, with its own parser and config class."""
    from firmware_bridge.controller import ControllerConfig
    from predictor_service.service import PredictorConfig
    from quav_sitl.lockstep.server import PlantConfig

    cls = {"plant": PlantConfig, "controller": ControllerConfig, "predictor": PredictorConfig}[child.kind]
    args = cli.subcommand_parser(child.kind).parse_args(
        child.argv[4:]
    )  # after python -m quav_sitl.tools.cli KIND
    options: ZenohOptions = build_config(cls, args).zenoh  # type: ignore[attr-defined]
    return options


def test_each_kind_of_child_gets_its_role_config_file(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)  # the example's paths are relative to the repository root
    endpoint = "tcp/127.0.0.1:17001"
    flags = [a for kind in up.CHILD_KINDS for a in ("--zenoh-role-config", f"{kind}={ACL / kind}.json5")]
    by_flags = _config([*flags, "--zenoh-listen", endpoint])
    by_toml = _config(["--config", str(ACL / "up.toml"), "--zenoh-listen", endpoint])
    for config, prefix in ((by_flags, f"{ACL}/"), (by_toml, "examples/zenoh/acl/")):
        children = {c.kind: c for c in up.plan(config)}
        assert children["router"].argv[3:] == ["router", "--zenoh-config", f"{prefix}router.json5",
                                               "--zenoh-listen", endpoint, "--log-level", "INFO"]  # fmt: skip
        for kind in ("plant", "controller", "predictor"):
            # its credentials, and still the stack's router (the file names no connect endpoints)
            assert _zenoh_of(children[kind]) == ZenohOptions(
                connect=(endpoint,), config_file=f"{prefix}{kind}.json5"
            )
    assert by_toml.zenoh.config_file == "examples/zenoh/acl/up.json5"  # quav up's own session
    # a flag replaces the TOML's file of its kind only
    mixed = _config(
        ["--config", str(ACL / "up.toml"), "--zenoh-role-config", f"plant={ACL / 'recorder.json5'}"]
    )
    assert mixed.zenoh_role_config.plant == str(ACL / "recorder.json5")
    assert mixed.zenoh_role_config.controller == "examples/zenoh/acl/controller.json5"
    # without role files, nothing changes: every child connects to the stack's router, no config file
    plain = {c.kind: c for c in up.plan(_config(["--zenoh-listen", endpoint]))}
    assert "--zenoh-config" not in plain["router"].argv
    assert _zenoh_of(plain["plant"]) == ZenohOptions(connect=(endpoint,))


def test_the_status_table_tells_an_acl_stack_that_quav_alerts_needs_credentials(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(ROOT)
    endpoint = "tcp/127.0.0.1:17002"
    acl = _config(["--config", str(ACL / "up.toml"), "--zenoh-listen", endpoint])
    plain = _config(["--zenoh-listen", endpoint])
    line = {
        name: next(x for x in up.status_table(config, []).splitlines() if x.lstrip().startswith("alerts:"))
        for name, config in (("acl", acl), ("plain", plain))
    }
    assert line["plain"].split(maxsplit=1)[1] == f"quav alerts --zenoh-connect {endpoint}"
    assert f"quav alerts --zenoh-connect {endpoint} --zenoh-config FILE" in line["acl"]
    assert "observer.json5" in line["acl"]


def test_a_role_file_that_names_its_endpoints_keeps_them(tmp_path: Path) -> None:
    from quav_sitl.tools import zenoh_io

    plant = tmp_path / "plant.json5"
    plant.write_text('{ connect: { endpoints: ["tcp/127.0.0.1:17002"] } }')
    router = tmp_path / "router.json5"
    router.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:17003"] } }')
    config = _config(["--zenoh-role-config", f"plant={plant}", "--zenoh-role-config", f"router={router}"])
    # the router listens where its file says, and the other children connect there
    assert config.router_endpoints == config.connect_endpoints == ("tcp/127.0.0.1:17003",)
    children = {c.kind: c for c in up.plan(config)}
    assert children["router"].argv[-4:-2] == ["--zenoh-listen", "tcp/127.0.0.1:17003"]
    assert children["router"].ready_port == ("127.0.0.1", 17003)
    assert _zenoh_of(children["controller"]).connect == ("tcp/127.0.0.1:17003",)
    # the plant keeps its file's endpoints: no --zenoh-connect, and an empty connect leaves the file's
    assert "--zenoh-connect" not in children["plant"].argv
    options = _zenoh_of(children["plant"])
    assert options == ZenohOptions(connect=(), config_file=str(plant))
    effective = zenoh_io.build_config(options)
    assert effective.get_json("connect/endpoints") == '["tcp/127.0.0.1:17002"]'
    # --zenoh-listen still wins over the router's file
    flagged = _config(["--zenoh-role-config", f"router={router}", "--zenoh-listen", "tcp/127.0.0.1:17004"])
    assert flagged.router_endpoints == ("tcp/127.0.0.1:17004",)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("observer=x.json5",
         "--zenoh-role-config 'observer=x.json5': unknown kind 'observer' (expected router, plant, "
         "controller or predictor)"),
        ("plant", "--zenoh-role-config 'plant': expected KIND=FILE"),
        ("plant=", "--zenoh-role-config 'plant=': expected KIND=FILE"),
        ("plant=missing.json5", "--zenoh-role-config 'plant=missing.json5': no such file"),
        ("plant=.", "--zenoh-role-config 'plant=.': is a directory, not a zenoh config file"),
        ("plant=bad.json5",
         "--zenoh-role-config 'plant=bad.json5': does not load: line 1, column 22: expected array, "
         "boolean, null, number, object, or string"),
        ("plant=plant.toml",
         "--zenoh-role-config 'plant=plant.toml': does not load: unknown field `zenoh`, expected one of "),
    ],
)  # fmt: skip
def test_a_bad_role_config_is_one_line_naming_the_flag_before_any_child_starts(
    value: str,
    message: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.json5").write_text("{ transport: { auth: ")
    (tmp_path / "plant.toml").write_text((ACL / "plant.toml").read_text())
    started: list[up.UpConfig] = []
    monkeypatch.setattr(up, "main", lambda config, **_: started.append(config) or 0)
    assert cli.main(["up", "--no-gcs", "--zenoh-role-config", value]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"quav up: error: {message}") and err.count("\n") == 1, err
    assert started == []


def test_a_bad_role_config_in_the_toml_names_its_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "up.toml"
    path.write_text(f'[zenoh_role_config]\ncontroller = "{tmp_path}/none.json5"\n')
    assert cli.main(["up", "--config", str(path)]) == 2
    assert capsys.readouterr().err == (
        f"quav up: error: up.toml and command line: key 'zenoh_role_config.controller': "
        f"'{tmp_path}/none.json5': no such file\n"
    )
    assert cli.main(["up", "--set", "zenoh_role_config.observer=x"]) == 2
    assert capsys.readouterr().err == (
        "quav up: error: command line: unknown key 'zenoh_role_config.observer' (expected one of: router, "
        "plant, controller, predictor)\n"
    )


@pytest.mark.slow
def test_up_runs_the_access_control_example_each_child_in_its_role(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`quav up --config examples/zenoh/acl/up.toml` (the acl README's command, on private ports): the
    stack is ready (so `quav up` itself joined as "up" and saw the controller's liveliness token), and
    what reaches a recorder and an observer shows each child authenticated in its role: under the
    router's default deny, only the plant may publish truth, the controller telemetry, the predictor
    forecasts. The observer's subscription to telemetry is denied; a client without credentials
    cannot even connect."""
    from quav_sitl.contracts import schema
    from quav_sitl.tools import zenoh_io

    instance = 47
    vehicle = instance + 1
    if not _port_is_free(4560 + instance):
        pytest.fail(f"TCP port {4560 + instance} is in use; free it to run this test")
    monkeypatch.chdir(ROOT)  # the example's paths are relative to the repository root; children inherit it
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    argv = ["--config", str(ACL / "up.toml"), "--no-gcs", "--speed", "1", "--duration", "60",
            "--instance", str(instance), "--zenoh-listen", endpoint]  # fmt: skip
    stderr_path = tmp_path / "up.stderr"
    proc, pids = _start_up(argv, stderr_path)

    def as_role(role: str | None) -> zenoh_io.ZenohOptions:
        config_file = None if role is None else str(ACL / f"{role}.json5")
        return zenoh_io.ZenohOptions(connect=(endpoint,), config_file=config_file)

    try:
        assert set(pids) == {"router", f"plant-{vehicle}", f"controller-{vehicle}", "predictor"}, (
            stderr_path.read_text()
        )
        with (
            zenoh_io.open_session(as_role("recorder")) as recorder,
            zenoh_io.open_session(as_role("observer")) as observer,
            zenoh_io.open_session(as_role(None)) as anonymous,
        ):
            assert recorder.wait_open(timeout_s=20) and observer.wait_open(timeout_s=20)
            telemetry = zenoh_io.declare_subscriber_channel(recorder, zenoh_io.telemetry_key(vehicle))
            truth = zenoh_io.declare_subscriber_channel(recorder, zenoh_io.truth_key(vehicle))
            forecasts = zenoh_io.declare_subscriber_channel(observer, zenoh_io.forecast_key(vehicle))
            denied = zenoh_io.declare_subscriber_channel(observer, zenoh_io.telemetry_key(vehicle))
            refused = zenoh_io.declare_subscriber_channel(anonymous, zenoh_io.telemetry_key(vehicle))
            got = {}
            for name, sub, cls in (("truth", truth, schema.Truth), ("telemetry", telemetry, schema.Telemetry),
                                   ("forecast", forecasts, schema.Forecast)):  # fmt: skip
                sample = sub.recv(timeout_s=30)
                assert sample is not None, f"no {name} reached its subscriber:\n{stderr_path.read_text()}"
                got[name] = schema.decode(sample.payload.to_bytes(), cls)
            assert got["telemetry"].vehicle == got["truth"].vehicle == got["forecast"].vehicle == vehicle
            flowing = 0  # another second of telemetry, which neither the observer nor the anonymous hears
            deadline = time.monotonic() + 10
            while flowing < 50 and time.monotonic() < deadline:
                flowing += telemetry.recv(timeout_s=0.5) is not None
            assert flowing >= 50, stderr_path.read_text()
            assert denied.drain() == [] and refused.drain() == []
            assert not anonymous.wait_open(timeout_s=0.5)
        assert proc.poll() is None, stderr_path.read_text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=5.0) == 0, stderr_path.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    for name, pid in pids.items():
        assert _gone(pid), f"{name} (pid {pid}) is still alive"


# Scale-out (docs/scale-out.md): the combinations that clash are refused in one line, before any child.


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--zenoh-connect", "tcp/10.0.0.1:7447"],
         "key 'zenoh.connect': the children connect to the stack's own router; to join another router give "
         "--no-router too, to mesh this stack's router with another give --router-connect"),
        (["--no-router", "--router-connect", "tcp/10.0.0.2:7447"],
         "key 'router_connect': needs a router of its own: with --no-router the children connect to "
         "--zenoh-connect"),
        (["--router-connect", "tcp/127.0.0.1:7447"],
         "key 'router_connect': 'tcp/127.0.0.1:7447' is where this stack's own router listens"),
        (["--router-connect", "10.0.0.2:7447"],
         "key 'router_connect': zenoh endpoint '10.0.0.2:7447' must look like tcp/127.0.0.1:7447"),
        (["--instance", "250", "--vehicles", "6"],
         "key 'vehicles': instances 250..255 are vehicle ids 251..256, past 255 (the last MAVLink sysid)"),
        (["--set", "predictor_vehicles='mine'"],
         "key 'predictor_vehicles': must be 'own' or 'all', got 'mine'"),
    ],
)  # fmt: skip
def test_a_clashing_scale_out_option_is_one_line_before_any_child_starts(
    argv: list[str], message: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    started: list[up.UpConfig] = []
    monkeypatch.setattr(up, "main", lambda config, **_: started.append(config) or 0)
    assert cli.main(["up", *argv]) == 2
    assert capsys.readouterr().err == f"quav up: error: command line: {message}\n"
    assert started == []


def test_quav_router_meshes_with_another_but_never_with_itself(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from quav_sitl.tools import router

    args = cli.subcommand_parser("router").parse_args(
        ["--zenoh-listen", "tcp/127.0.0.1:17030", "--zenoh-connect", "tcp/10.0.0.2:7447"]
    )
    seen: list[router.RouterConfig] = []
    monkeypatch.setattr(router, "main", lambda config, **_: seen.append(config) or 0)
    assert router.run(args) == 0
    assert seen[0].zenoh_options() == ZenohOptions(
        mode="router", connect=("tcp/10.0.0.2:7447",), listen=("tcp/127.0.0.1:17030",)
    )
    # without --zenoh-connect a router connects to nobody (a client's default router is not its own)
    alone = cli.subcommand_parser("router").parse_args(["--zenoh-listen", "tcp/127.0.0.1:17030"])
    assert build_config(router.RouterOptions, alone).connect == ()
    assert cli.main(["router", "--zenoh-connect", "tcp/127.0.0.1:7447"]) == 2
    assert capsys.readouterr().err == (
        "quav router: error: router connect endpoint 'tcp/127.0.0.1:7447' is one of its own listen endpoints "
        "(connect names the other routers to mesh with)\n"
    )


def test_taken_vehicles_are_named_by_their_plant_and_controller_tokens() -> None:
    config = _parse(["--vehicles", "3", "--instance", "10", "--no-router", "--zenoh-connect",
                     "tcp/127.0.0.1:17031"])  # fmt: skip
    # another stack's predictor (it may serve every vehicle) and other vehicles do not count
    assert (
        up.taken_message(
            {"quav/11/alive/predictor", "quav/14/alive/plant", "quav/1/alive/controller"}, config
        )
        is None
    )
    assert up.taken_message({"quav/12/alive/plant", "quav/12/alive/controller"}, config) == (
        "vehicle 12 already flies on the zenoh network at tcp/127.0.0.1:17031 (quav/12/alive/controller, "
        "quav/12/alive/plant): another stack has these instances; give this one others (--instance)"
    )


def test_a_stack_on_instances_another_stack_flies_stops_before_its_first_plant(tmp_path: Path) -> None:
    """Another stack's vehicles 11 and 12 (their liveliness tokens, held here) on the router: `quav up
    --instance 10` refuses to start rather than fly a second vehicle 11 (on another host no plant port
    would clash: only the network shows it)."""
    from quav_sitl.tools import zenoh_io

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    router = subprocess.Popen(
        [sys.executable, "-m", "quav_sitl.tools.cli", "router", "--zenoh-listen", endpoint, "--max-runtime", "60"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        with zenoh_io.open_session(ZenohOptions(connect=(endpoint,))) as session:
            assert session.wait_open(timeout_s=20.0), "the router never accepted"
            zenoh_io.declare_liveliness_token(session, "quav/11/alive/controller")
            zenoh_io.declare_liveliness_token(session, "quav/12/alive/plant")
            samples.wait_until(lambda: len(zenoh_io.alive_keys(session, timeout_s=0.5)) == 2, "tokens", 10.0)
            result = subprocess.run(
                [sys.executable, "-m", "quav_sitl.tools.cli", "up", "--vehicles", "3", "--instance", "10",
                 "--no-router", "--zenoh-connect", endpoint, "--no-predictor", "--no-gcs", "--duration", "5"],
                capture_output=True, text=True, timeout=40.0,
            )  # fmt: skip
    finally:
        router.terminate()
        router.wait(timeout=10.0)
    assert result.returncode == 1, result.stderr
    assert (
        f"quav up: vehicles 11, 12 already fly on the zenoh network at {endpoint} (quav/11/alive/controller, "
        "quav/12/alive/plant): another stack has these instances; give this one others (--instance)"
    ) in result.stderr
    assert "started plant" not in result.stderr and result.stdout == ""


def test_a_stack_whose_router_is_absent_says_so_before_its_first_plant() -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"  # nobody listens there
    result = subprocess.run(
        [sys.executable, "-m", "quav_sitl.tools.cli", "up", "--no-router", "--zenoh-connect", endpoint,
         "--instance", "30", "--no-predictor", "--no-gcs", "--ready-timeout", "2", "--duration", "5"],
        capture_output=True, text=True, timeout=30.0,
    )  # fmt: skip
    assert result.returncode == 1, result.stderr
    assert (
        f"quav up: quav up's own zenoh session did not join {endpoint} within 2 s (is a router listening "
        "there? a router with access control needs quav up's credentials too: --zenoh-config)"
    ) in result.stderr
    assert "started plant" not in result.stderr
