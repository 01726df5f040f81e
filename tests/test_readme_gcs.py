"""The README's ground-station section, run as written (issue 23): its command lines are read from
README.md ("### Connect a ground station" up to "From Python:"), so the README and this test cannot drift.

- The stack: the section's first ``sh`` block (`quav plant`, `quav controller`), run from the repository's
  root with only what keeps this run off everybody else's ports appended (and `--speed SPEED`, below):
  an instance of its own
  (`--instance`), a zenoh endpoint nobody listens on, and the controller's ground-station endpoints (the
  client's port, and one for this test's observer). PX4_HOME_* put the vehicle's home at instance 0's
  (PX4's Zürich), where the README's user flies and where `examples/missions/square.waypoints` lies.
- MAVProxy: the section's second ``sh`` block (its port changed to the instance's), then every line of
  the ``text`` block typed at its prompt, in order; after each, what the README's table says the vehicle
  does is checked, on MAVProxy's own output and on a pymavlink observer (`mavlink_gcs.Gcs`). The
  README's account of MAVProxy's mode commands (an upstream bug) is held too.
- MAVSDK 4.x: the ``python`` block, its port changed to the instance's, run as a script.

Every wait has a deadline and ends on what it waits for, never a fixed sleep.
"""

from __future__ import annotations

import math
import os
import queue
import re
import shlex
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from mavlink_gcs import Gcs
from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge import commander as cm
from firmware_bridge.gcs import px4
from quav_sitl.contracts import frames

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
VENV_BIN = Path(sys.executable).parent
ZURICH_ENV = {"PX4_HOME_LAT": "47.397742", "PX4_HOME_LON": "8.545594", "PX4_HOME_ALT": "488"}
MAVPROXY_INSTANCE, MAVSDK_INSTANCE = 31, 32  # UDP 14571 / 14572 (14540 + i), TCP 4591 / 4592
# the one change to the README's own pace: sim time runs 3x wall time, so that the flights take a third of
# the suite's time (the clients keep their wall-clock timers; every check waits on what it checks)
SPEED = "3"

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


# ------------------------------------------------------------------ the README


def section() -> str:
    text = README.read_text()
    start = text.index("### Connect a ground station\n")
    return text[start : text.index("\nFrom Python:\n", start)]


def blocks(lang: str) -> list[list[str]]:
    """The section's fenced blocks in ``lang``, as lists of their non-empty lines."""
    found = re.findall(rf"^```{lang}\n(.*?)^```$", section(), flags=re.S | re.M)
    return [[line for line in block.splitlines() if line.strip()] for block in found]


def test_the_readme_section_has_the_blocks_this_test_runs() -> None:
    stack, client = blocks("sh")
    assert [shlex.split(line)[:2] for line in stack] == [
        [".venv/bin/quav", "plant"],
        [".venv/bin/quav", "controller"],
    ]
    assert "--speed" in stack[0] and "1.0" in shlex.split(stack[0])
    assert client == [".venv/bin/mavproxy.py --master=udpin:127.0.0.1:14550"]
    (typed,) = blocks("text")
    assert typed and set(typed) <= set(CHECKS), set(typed) - set(CHECKS)  # every line has its check
    (script,) = blocks("python")
    assert '"udpin://127.0.0.1:14540"' in "\n".join(script)
    assert (ROOT / "examples/missions/square.waypoints").read_text().startswith("QGC WPL 110\n")


# ------------------------------------------------------------------ the stack, as the README starts it


class Stack:
    """The README's plant and controller on ``instance``, and an observer on a second endpoint."""

    def __init__(self, tmp: Path, instance: int) -> None:
        self.instance = instance
        self.client_port = 14540 + instance
        self.observer = Gcs()  # a free loopback port of its own
        zenoh = f"tcp/127.0.0.1:{45700 + instance}"  # nobody listens: the processes publish into nothing
        common = ["--instance", str(instance), "--zenoh-connect", zenoh]
        plant_line, controller_line = blocks("sh")[0]
        env = {**os.environ, **ZURICH_ENV}
        self.logs = (tmp / "plant.log", tmp / "controller.log")
        self.procs = [
            subprocess.Popen(
                [*shlex.split(plant_line), *common, "--speed", SPEED], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                stderr=self.logs[0].open("w"),
            ),
            subprocess.Popen(
                [*shlex.split(controller_line), *common, "--gcs", f"udpout:127.0.0.1:{self.client_port}",
                 "--gcs", self.observer.url],
                cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=self.logs[1].open("w"),
            ),
        ]  # fmt: skip
        self.sysid = instance + 1
        self.observer.wait(
            "HEARTBEAT",
            lambda m: m.get_srcSystem() == self.sysid and m.system_status != mavlink.MAV_STATE_BOOT,
            timeout_s=90,
        )
        self.home = frames.ZURICH

    def stop(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                proc.send_signal(2)  # SIGINT, as Ctrl-C
        for proc in reversed(self.procs):
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self.observer.close()

    # what the observer sees

    def wait_for(self, what: str, condition: Callable[[Any], bool], msg_type: str, timeout_s: float) -> Any:
        try:
            return self.observer.wait(msg_type, condition, timeout_s=timeout_s)
        except AssertionError:
            raise AssertionError(f"{what}: not within {timeout_s:.0f} s\n{self.log_tail()}") from None

    def mode(self, name: str, *, armed: bool | None = None, timeout_s: float = 20.0) -> Any:
        def ok(hb: Any) -> bool:
            is_armed = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            mode = px4.mode_name(*px4.decode(hb.custom_mode))
            return hb.get_srcSystem() == self.sysid and mode == name and (armed is None or is_armed == armed)

        return self.wait_for(f"{name} (armed={armed})", ok, "HEARTBEAT", timeout_s)

    def height(self, condition: Callable[[float], bool], what: str, timeout_s: float) -> Any:
        return self.wait_for(
            what, lambda m: condition(m.relative_alt / 1000.0), "GLOBAL_POSITION_INT", timeout_s
        )

    def latest(self, msg_type: str) -> Any:
        """The next ``msg_type`` sent from now on: what the observer's socket holds from before (while
        the test waited on MAVProxy) is read and dropped first."""
        while self.observer.poll():
            pass
        return self.observer.fresh(msg_type)

    def local_enu_m(self, msg: Any) -> tuple[float, float, float]:
        """A GLOBAL_POSITION_INT in metres east, north, up of instance 0's home (the mission file's)."""
        e, n, _ = frames.geodetic_to_enu(
            self.home, frames.GeoPoint(msg.lat / 1e7, msg.lon / 1e7, self.home.alt_m)
        )
        return e, n, msg.relative_alt / 1000.0

    def log_tail(self) -> str:
        return "controller log (tail):\n" + "\n".join(self.logs[1].read_text().splitlines()[-15:])


@pytest.fixture
def mavproxy_stack(tmp_path: Path) -> Iterator[Stack]:
    s = Stack(tmp_path, MAVPROXY_INSTANCE)
    try:
        yield s
    finally:
        s.stop()


# ------------------------------------------------------------------ MAVProxy at its prompt


class MavProxy:
    """The README's MAVProxy line (its port the instance's) with a prompt the test types at."""

    def __init__(self, line: str, port: int, state_dir: Path) -> None:
        args = shlex.split(line.replace("udpin:127.0.0.1:14550", f"udpin:127.0.0.1:{port}"))
        self.proc = subprocess.Popen(
            [*args, "--state-basedir", str(state_dir)], cwd=ROOT, stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
        )  # fmt: skip
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def type(self, command: str) -> None:
        """Type ``command``; what MAVProxy printed before it is no answer to it (MAVProxy may print a
        STATUSTEXT twice), so it is set aside."""
        assert self.proc.stdin is not None
        while not self.lines.empty():
            self.seen.append(self.lines.get())
        self.seen.append(f">>> {command}")
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, text: str, timeout_s: float = 15.0) -> str:
        """The next output line containing ``text`` (MAVProxy may print its prompt before it)."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(
                    f"MAVProxy never printed {text!r}; it printed:\n" + "\n".join(self.seen[-40:])
                )
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                continue
            self.seen.append(line)
            if text in line:
                return line

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


def _near(p: tuple[float, float, float], east: float, north: float, tol_m: float) -> bool:
    return math.hypot(p[0] - east, p[1] - north) < tol_m


def _arm(s: Stack, mp: MavProxy) -> None:
    mp.expect("Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED")
    s.mode(cm.MODE_LOITER, armed=True)


def _takeoff(s: Stack, mp: MavProxy) -> None:
    mp.expect("Got COMMAND_ACK: NAV_TAKEOFF: ACCEPTED")
    s.height(lambda h: h > 2.8, "climbed to 3 m", 30)
    s.mode(cm.MODE_LOITER, armed=True, timeout_s=30)
    s.height(lambda h: abs(h - 3.0) < 0.3, "holds 3 m", 10)


def _loiter(s: Stack, mp: MavProxy) -> None:
    mp.expect("Got COMMAND_ACK: DO_SET_MODE: ACCEPTED")
    s.mode(cm.MODE_LOITER, armed=True)
    s.height(lambda h: abs(h - 3.0) < 0.3, "holds 3 m", 10)


def _land(s: Stack, mp: MavProxy) -> None:
    mp.expect("Got COMMAND_ACK: DO_LAND_START: ACCEPTED")
    s.mode(cm.MODE_LAND, armed=True)
    mp.expect("Disarmed (landed)", timeout_s=60)
    s.mode(cm.MODE_LAND, armed=False)
    s.height(lambda h: h < 0.2, "on the ground", 10)


def _wp_load(s: Stack, mp: MavProxy) -> None:
    mp.expect("Got MISSION_ACK: TYPE_MISSION: ACCEPTED")
    mp.expect("Mission item 0 is a home placeholder (a QGC WPL file's home line): it is not flown")


def _mission_start(s: Stack, mp: MavProxy) -> None:
    mp.expect("Got COMMAND_ACK: MISSION_START: ACCEPTED")
    s.mode(cm.MODE_MISSION, armed=True)
    for seq, (east, north) in ((2, (0.0, 10.0)), (3, (10.0, 10.0))):  # the file's corners, metres
        s.wait_for(f"item {seq} reached", lambda m, q=seq: m.seq == q, "MISSION_ITEM_REACHED", 60)
        p = s.local_enu_m(s.latest("GLOBAL_POSITION_INT"))
        assert _near(p, east, north, 1.0) and abs(p[2] - 3.0) < 0.5, (seq, p)


def _rtl(s: Stack, mp: MavProxy) -> None:
    mp.expect("Got COMMAND_ACK: DO_SET_MODE: ACCEPTED")
    s.mode(cm.MODE_RTL, armed=True)
    mp.expect("Disarmed (landed)", timeout_s=120)
    last = s.local_enu_m(s.latest("GLOBAL_POSITION_INT"))
    assert _near(last, 0.0, 0.0, 1.0) and last[2] < 0.2, last  # home: where it armed for the mission


CHECKS: dict[str, Callable[[Stack, MavProxy], None]] = {
    "arm throttle": _arm,
    "takeoff 3": _takeoff,
    "long DO_SET_MODE 1 4 3": _loiter,
    "land": _land,
    "wp load examples/missions/square.waypoints": _wp_load,
    "long MISSION_START": _mission_start,
    "long DO_SET_MODE 1 4 5": _rtl,
}


@pytest.mark.skipif(not (VENV_BIN / "mavproxy.py").exists(), reason="MAVProxy is not installed (dev extra)")
def test_the_readme_mavproxy_flight_runs_as_written(mavproxy_stack: Stack, tmp_path: Path) -> None:
    s = mavproxy_stack
    (line,) = blocks("sh")[1]
    mp = MavProxy(line, s.client_port, tmp_path / "mavproxy")
    try:
        mp.expect(f"Detected vehicle {s.sysid}:1 on link 0", timeout_s=60)
        mp.expect("Mode LOITER", timeout_s=30)
        # the README's account of MAVProxy 1.8.75's mode commands: they fail in MAVProxy itself
        mp.type("mode LOITER")
        mp.expect("ERROR in command ['LOITER']: required argument is not a float")
        mp.type("rtl")
        mp.expect("Unknown command 'rtl'")
        mp.expect("parameters", timeout_s=60)  # "Received 107 parameters"
        mp.type("param show SMC_C1")
        mp.expect("SMC_C1")
        for command in blocks("text")[0]:
            mp.type(command)
            CHECKS[command](s, mp)
    finally:
        mp.stop()


# ------------------------------------------------------------------ MAVSDK 4.x


@pytest.fixture
def mavsdk_stack(tmp_path: Path) -> Iterator[Stack]:
    s = Stack(tmp_path, MAVSDK_INSTANCE)
    try:
        yield s
    finally:
        s.stop()


def test_the_readme_mavsdk_script_runs_as_written(mavsdk_stack: Stack, tmp_path: Path) -> None:
    mavsdk = pytest.importorskip("mavsdk", minversion="4")
    assert mavsdk.__version__.startswith("4.")
    s = mavsdk_stack
    (script,) = blocks("python")
    source = "\n".join(script).replace("udpin://127.0.0.1:14540", f"udpin://127.0.0.1:{s.client_port}")
    path = tmp_path / "readme_mavsdk.py"
    path.write_text(source + "\n")
    proc = subprocess.Popen(
        [sys.executable, str(path)], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    reached: set[int] = set()
    top = 0.0
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline:
        for m in s.observer.poll():
            if m.get_type() == "MISSION_ITEM_REACHED":
                reached.add(m.seq)
            elif m.get_type() == "GLOBAL_POSITION_INT":
                top = max(top, m.relative_alt / 1000.0)
    if proc.poll() is None:
        proc.kill()
    out = proc.communicate(timeout=10)[0]
    assert proc.returncode == 0, out + "\n" + s.log_tail()
    assert "mission item 4 of 4" in out and out.rstrip().endswith("landed"), out
    assert reached == {0, 1, 2, 3}, (reached, out)
    assert 2.5 < top < 4.0, top
    s.mode(cm.MODE_LAND, armed=False, timeout_s=30)  # it landed, and disarmed by itself
    last = s.local_enu_m(s.latest("GLOBAL_POSITION_INT"))
    assert _near(last, 0.0, 0.0, 1.0) and last[2] < 0.2, last  # the square closes where it started
