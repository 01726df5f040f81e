"""Soak (issue 10): `quav up --vehicles 3 --speed max --restart always` under a random fault every few s.

Run by hand (10 minutes; not part of the suite):

    QUAV_SOAK=1 .venv/bin/python -m pytest tests/test_soak.py -s
    QUAV_SOAK=1 QUAV_SOAK_MINUTES=2 QUAV_SOAK_OUT=soak.json .venv/bin/python -m pytest tests/test_soak.py -s

Faults, one every 3–7 s of wall time, drawn at random (seeded): SIGKILL of a controller, a plant, the
predictor or the router, SIGTERM of a controller, and a ground-station flood burst on one vehicle's
UDP port. The third vehicle's plant and controller are never killed, so that they live the whole run.

Measured, and asserted at the end:
- every process is up (`quav up` and all 8 children), and `quav up` stops cleanly on SIGINT (exit 0);
- resident memory: every process that lived more than 2 minutes grew by less than 20 MB from its
  value one minute into its life (`quav up` itself included);
- lockstep stalls: each controller also sends its MAVLink streams to udpout:127.0.0.1:14540+i, where
  this process listens; ATTITUDE's ``time_boot_ms`` is sim time, stamped with the kernel's receive
  time. More than 1 s of wall time without the sim time advancing is a stall unless it overlaps a
  deliberate outage: a fault on that vehicle's plant or controller until its sim time advances again
  (their lengths, kill → flying again, are reported per kind). A router or predictor fault excuses
  nothing. The plants' own "lockstep stall" log lines are counted too;
- every vehicle is flying at the end (truth on zenoh, which is also how long a router restart leaves
  a zenoh subscriber blind is measured).
"""

from __future__ import annotations

import itertools
import json
import os
import random
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import samples

MINUTES = float(os.environ.get("QUAV_SOAK_MINUTES", "10"))
pytestmark = [
    pytest.mark.slow,
    pytest.mark.timeout(int(MINUTES * 60 + 300)),
    pytest.mark.skipif(not os.environ.get("QUAV_SOAK"), reason="a 10-minute soak: run by hand, QUAV_SOAK=1"),
]

FIRST = 40  # instances 40-42: plants on TCP 4600-4602, ground stations on UDP 14580-14582
VEHICLES = 3
SPARED = FIRST + 2  # the third vehicle's plant and controller are never killed
STALL_S = 1.0
RSS_LIMIT_MB = 20.0
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux; Python's socket module lacks the name


_free_port = samples.free_port


def _children(parent: int) -> dict[str, int]:
    """`quav up`'s live children by name (``plant-41``, ``router``…), from /proc."""
    out: dict[str, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except (OSError, IndexError, ValueError):
            continue
        if ppid != parent or b"quav_sitl.tools.cli" not in argv:
            continue
        args = [a.decode() for a in argv if a]
        kind = args[args.index("quav_sitl.tools.cli") + 1]
        name = kind
        if "--instance" in args:
            name = f"{kind}-{int(args[args.index('--instance') + 1]) + 1}"
        if stat.split()[2] != "Z":
            out[name] = int(entry.name)
    return out


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


@dataclass
class _Truth:
    """Each vehicle's truth samples as (arrival wall time, run_id, sim time), and its last position."""

    samples: dict[int, list[tuple[float, int, float]]] = field(default_factory=dict)  # wall: time.time()
    last_pos: dict[int, list[float]] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_sample(self, sample: object, now: float) -> None:
        try:
            payload = json.loads(sample.payload.to_bytes())  # type: ignore[attr-defined]
            vehicle, run, t_s = int(payload["vehicle"]), int(payload["run_id"]), float(payload["t_s"])
        except (ValueError, KeyError, TypeError):
            return
        with self.lock:
            self.samples.setdefault(vehicle, []).append((now, run, t_s))
            self.last_pos[vehicle] = payload["pos_enu_m"]


class _MavWatch:
    """The vehicles' MAVLink streams (each controller also sends to udpout:127.0.0.1:14540+i; this
    process listens there): per vehicle, ATTITUDE's ``time_boot_ms`` (sim time) with the kernel's
    receive timestamp (SO_TIMESTAMPNS, so this process being starved of CPU delays no timestamp), and
    the vehicle's address for the flood. Independent of zenoh: a router outage leaves it untouched."""

    def __init__(self, ports: dict[int, int]) -> None:
        import selectors

        from pymavlink.dialects.v20 import common as mavlink

        self.socks: dict[int, socket.socket] = {}
        self.parsers = {}
        self.selector = selectors.DefaultSelector()
        for vehicle, port in ports.items():
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", port))
            sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            sock.setblocking(False)
            self.socks[vehicle] = sock
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            self.parsers[vehicle] = parser
            self.selector.register(sock, selectors.EVENT_READ, vehicle)
        self.series: dict[int, list[tuple[float, float]]] = {v: [] for v in ports}  # (wall, sim s)
        self.address: dict[int, tuple[str, int]] = {}
        self.lock = threading.Lock()
        self.done = threading.Event()
        self.t0 = time.time()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        import struct

        while not self.done.is_set():
            for key, _ in self.selector.select(timeout=0.05):
                vehicle, sock = key.data, key.fileobj
                while True:
                    try:
                        data, ancdata, _, address = sock.recvmsg(65536, 64)  # type: ignore[union-attr]
                    except (BlockingIOError, OSError):
                        break
                    stamp = time.time()
                    for level, kind, cdata in ancdata:
                        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                            sec, nsec = struct.unpack("qq", cdata[:16])
                            stamp = sec + nsec * 1e-9
                    with self.lock:
                        self.address[vehicle] = address
                        for msg in self.parsers[vehicle].parse_buffer(data) or []:
                            if msg.get_type() == "ATTITUDE":
                                self.series[vehicle].append((stamp, msg.time_boot_ms / 1000.0))

    def close(self) -> None:
        self.done.set()
        self.thread.join(timeout=2.0)
        for sock in self.socks.values():
            sock.close()


def _flood(watch: _MavWatch, vehicle: int, seconds: float) -> int:
    """A ground station sending COMMAND_LONG to the vehicle as fast as it can, from the port the vehicle
    sends to, at the address it sent from last."""
    from pymavlink.dialects.v20 import common as mavlink

    with watch.lock:
        address = watch.address.get(vehicle)
    sock = watch.socks[vehicle]
    if address is None:
        return 0
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = mav.command_long_encode(0, 0, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    sent = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            sock.sendto(frame, address)
            sent += 1
        except OSError:
            time.sleep(0.001)  # deliberate: a back-off while the socket's buffer is full, no wait
    return sent


def test_soak(tmp_path: Path) -> None:
    from quav_sitl.tools import zenoh_io
    from quav_sitl.tools.zenoh_io import ZenohOptions

    rng = random.Random(int(os.environ.get("QUAV_SOAK_SEED", "1")))
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    watch = _MavWatch({FIRST + k + 1: 14540 + FIRST + k for k in range(VEHICLES)})
    argv = ["--vehicles", str(VEHICLES), "--instance", str(FIRST), "--speed", "max", "--restart", "always",
            "--duration", "1000000", "--zenoh-listen", endpoint]  # fmt: skip
    stderr_path = tmp_path / "up.stderr"
    stall_lines: list[str] = []
    truth = _Truth()
    faults: list[dict[str, object]] = []
    rss: dict[tuple[str, int], list[tuple[float, float]]] = {}
    with stderr_path.open("w") as stderr:
        proc = subprocess.Popen(
            [sys.executable, "-m", "quav_sitl.tools.cli", "up", *argv],
            stdout=subprocess.PIPE, stderr=stderr, text=True, start_new_session=True,
        )  # fmt: skip
        try:
            assert proc.stdout is not None
            ready = threading.Event()

            def read_stdout() -> None:  # the status table comes once everything is ready; then drain
                for line in proc.stdout or ():
                    if line.startswith("  stop:"):
                        ready.set()

            threading.Thread(target=read_stdout, daemon=True).start()
            assert ready.wait(timeout=120), (
                f"quav up not ready within 120 s: {stderr_path.read_text()[-3000:]}"
            )
            children = _children(proc.pid)
            assert len(children) == 2 * VEHICLES + 2, children
            with zenoh_io.open_session(ZenohOptions(connect=(endpoint,))) as session:
                assert session.wait_open(timeout_s=20)
                sub = zenoh_io.declare_subscriber_channel(session, "quav/*/truth", capacity=1_000_000)
                done = threading.Event()

                def read_truth() -> None:
                    while not done.is_set():
                        first = sub.recv(timeout_s=0.05)
                        now = time.time()
                        for sample in [first, *sub.drain()] if first is not None else []:
                            truth.on_sample(sample, now)

                reader = threading.Thread(target=read_truth, daemon=True)
                reader.start()
                start = time.time()  # wall clock, as the kernel's receive timestamps
                end = start + MINUTES * 60.0
                next_fault = start + 20.0  # a quiet first 20 s
                next_rss = start
                while (now := time.time()) < end:
                    assert proc.poll() is None, "quav up died"
                    if now >= next_rss:
                        live = _children(proc.pid) | {"up": proc.pid}
                        for name, pid in live.items():
                            mb = _rss_mb(pid)
                            if mb is not None:
                                rss.setdefault((name, pid), []).append((now, mb))
                        next_rss = now + 5.0
                    if now >= next_fault:
                        faults.append(_inject(rng, proc.pid, watch, time.time()))
                        next_fault = time.time() + rng.uniform(3.0, 7.0)
                    time.sleep(0.05)  # deliberate: the pace of this loop (memory samples, faults), no wait
                last_fault = max((float(f["t"]) for f in faults), default=start)  # type: ignore[arg-type]
                recovery_s = _wait_recovered(proc.pid, watch, truth, last_fault, timeout_s=90.0)
                final_children = _children(proc.pid)
                final_pos = dict(truth.last_pos)
                done.set()
                reader.join(timeout=2.0)
                sub.undeclare()
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            try:
                code = proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                code = proc.wait()
            watch.close()
    log = stderr_path.read_text(errors="replace")
    stall_lines = [line for line in log.splitlines() if "lockstep stall" in line]
    summary = _summarise(faults, truth, watch, rss, stall_lines, final_children, final_pos, code, log)
    summary["recovery_s_after_last_fault"] = None if recovery_s is None else round(recovery_s, 2)
    text = json.dumps(summary, indent=1)
    print(text)
    if os.environ.get("QUAV_SOAK_OUT"):
        Path(os.environ["QUAV_SOAK_OUT"]).write_text(text + "\n")
    assert code == 0, log[-3000:]
    assert recovery_s is not None, "the stack did not recover from the last fault within 90 s"
    assert len(final_children) == 2 * VEHICLES + 2, final_children
    assert summary["stalls_outside_outages"] == [], summary["stalls_outside_outages"]
    assert summary["rss_over_limit"] == [], summary["rss_over_limit"]
    assert not [v for v, pos in final_pos.items() if not pos[2] > 0.5], final_pos  # every vehicle flying
    lags = summary["s_since_last_attitude_at_summary"]
    assert all(lag is not None and lag < 15.0 for lag in lags.values()), lags  # no vehicle stuck at the end


def _wait_recovered(
    up_pid: int, watch: _MavWatch, truth: _Truth, since: float, *, timeout_s: float
) -> float | None:
    """Wait until the stack is back after a fault at wall time ``since`` (time.time()): all children up,
    every vehicle's sim time advancing on MAVLink after ``since`` and its truth arriving on zenoh after
    ``since``, above 0.5 m. The seconds that took from ``since``, or None after ``timeout_s``."""
    vehicles = [FIRST + k + 1 for k in range(VEHICLES)]

    def recovered() -> bool:
        if len(_children(up_pid)) != 2 * VEHICLES + 2:
            return False
        with watch.lock:
            sims = {v: [sim for wall, sim in watch.series[v] if wall > since] for v in vehicles}
        if not all(len(set(s)) >= 2 for s in sims.values()):  # flying: the sim time advances
            return False
        with truth.lock:
            fresh = all(truth.samples.get(v) and truth.samples[v][-1][0] > since for v in vehicles)
            high = all(truth.last_pos.get(v, [0.0, 0.0, 0.0])[2] > 0.5 for v in vehicles)
        return bool(fresh and high)

    deadline = time.monotonic() + timeout_s
    while not recovered():
        if time.monotonic() > deadline:
            return None
        time.sleep(0.1)  # (the poll interval of this wait)
    return time.time() - since


def _inject(rng: random.Random, up_pid: int, watch: _MavWatch, now: float) -> dict[str, object]:
    children = _children(up_pid)
    spared = {f"plant-{SPARED + 1}", f"controller-{SPARED + 1}"}
    kinds = ["kill-controller", "kill-controller", "term-controller", "kill-plant", "kill-predictor",
             "kill-router", "flood"]  # fmt: skip
    kind = rng.choice(kinds)
    fault: dict[str, object] = {"t": now, "kind": kind}
    if kind == "flood":
        vehicle = rng.choice(sorted(watch.socks))
        fault["vehicle"] = vehicle
        fault["sent"] = _flood(watch, vehicle, 2.0)
        return fault
    role = kind.split("-", 1)[1]
    names = sorted(n for n in children if n.startswith(role) and n not in spared)
    if not names:
        fault["skipped"] = "no live target"
        return fault
    name = rng.choice(names)
    fault["target"] = name
    fault["vehicle"] = int(name.split("-")[1]) if "-" in name else None
    sig = signal.SIGTERM if kind.startswith("term") else signal.SIGKILL
    try:
        os.kill(children[name], sig)
    except ProcessLookupError:
        fault["skipped"] = "gone"
    fault["t"] = time.time()  # the signal's time (finding the target took a while under load)
    return fault


def _summarise(
    faults, truth, watch, rss, stall_lines, final_children, final_pos, code, log
) -> dict[str, object]:
    """The soak's figures. Lockstep progress is read from each vehicle's MAVLink ATTITUDE stream
    (``time_boot_ms`` is sim time; kernel receive timestamps): a stall is more than `STALL_S` of wall
    time in which the sim time did not advance (or nothing arrived). It is excused when it overlaps an
    outage: a fault on that vehicle's plant or controller, until its sim time advances again. A router
    or predictor fault excuses nothing: zenoh must never hold up flight."""
    vehicles = [FIRST + k + 1 for k in range(VEHICLES)]
    with watch.lock:
        series = {v: list(watch.series[v]) for v in vehicles}
    with truth.lock:
        samples = {v: list(truth.samples.get(v, [])) for v in vehicles}
    changes = {v: _changes(series[v]) for v in vehicles}
    holds = {  # the wall intervals in which a vehicle's sim time stood still for more than STALL_S
        v: [
            (a, b, sim_a, sim_b)
            for (a, sim_a), (b, sim_b) in itertools.pairwise(changes[v])
            if b - a > STALL_S
        ]
        for v in vehicles
    }
    outages: dict[int, list[tuple[float, float]]] = {v: [] for v in vehicles}
    outage_s: dict[str, list[float]] = {}
    for f in faults:
        kind = str(f["kind"])
        if "skipped" in f or kind in ("flood", "kill-predictor", "kill-router"):
            continue
        v, t0 = int(f["vehicle"]), float(f["t"])  # type: ignore[arg-type]
        back = _flying_again(holds[v], t0)
        outages[v].append((t0, back))
        outage_s.setdefault(kind, []).append(back - t0)
    blind_s = []  # router kills: how long this process saw no truth on zenoh
    for f in faults:
        if f["kind"] == "kill-router":
            t0 = float(f["t"])  # type: ignore[arg-type]
            firsts = [next((a for a, _, _ in samples[v] if a > t0 + 0.3), None) for v in vehicles]
            blind_s.append(max((x - t0 for x in firsts if x is not None), default=float("nan")))
    stalls = []
    longest_held: dict[int, float] = {}
    for v in vehicles:
        for a, b, sim_a, sim_b in holds[v]:
            if any(t0 - 0.5 <= b and a <= t1 for t0, t1 in outages[v]):
                continue
            stalls.append({"vehicle": v, "from_s": round(a - watch.t0, 2), "held_s": round(b - a, 3),
                           "sim_s": round(sim_a, 3), "new_run": sim_b < sim_a})  # fmt: skip
        longest_held[v] = round(max((b - a for a, b, _, _ in holds[v]), default=0.0), 3)
    ends = {v: round(time.time() - series[v][-1][0], 1) if series[v] else None for v in vehicles}
    growth = []
    over = []
    for (name, pid), points in sorted(rss.items()):
        t_first = points[0][0]
        if points[-1][0] - t_first < 120.0:
            continue
        at_minute = next(mb for t, mb in points if t - t_first >= 60.0)
        grown = points[-1][1] - at_minute
        growth.append({"process": name, "pid": pid, "rss_mb_at_1min": round(at_minute, 1),
                       "rss_mb_end": round(points[-1][1], 1), "growth_mb": round(grown, 1),
                       "lived_s": round(points[-1][0] - t_first)})  # fmt: skip
        if grown >= RSS_LIMIT_MB:
            over.append(growth[-1])
    counts: dict[str, int] = {}
    for f in faults:
        counts[str(f["kind"])] = counts.get(str(f["kind"]), 0) + 1
    return {
        "faults": len(faults),
        "fault_counts": counts,
        "skipped_faults": sum("skipped" in f for f in faults),
        "flood_commands_sent": sum(int(f.get("sent", 0)) for f in faults),  # type: ignore[arg-type]
        "outage_s": {
            k: {"n": len(v), "median": round(sorted(v)[len(v) // 2], 2), "max": round(max(v), 2)}
            for k, v in outage_s.items()
        },
        "router_kill_zenoh_blind_s": [round(x, 2) for x in blind_s],
        "attitude_samples": {v: len(series[v]) for v in vehicles},
        "truth_samples": {v: len(samples[v]) for v in vehicles},
        "truth_sim_s_seen": {v: round(sum(_runs_sim_s(samples[v])), 1) for v in vehicles},
        "s_since_last_attitude_at_summary": ends,
        "longest_sim_hold_s_incl_outages": longest_held,
        "stalls_outside_outages": stalls,
        "plant_stall_log_lines": len(stall_lines),
        "restarts_logged": len(re.findall(r"quav up: restarting", log)),
        "rss": growth,
        "rss_over_limit": over,
        "final_children": sorted(final_children),
        "final_pos_enu_m": {v: [round(x, 2) for x in p] for v, p in final_pos.items()},
        "up_exit_code": code,
        "load_average": os.getloadavg(),
    }


def _changes(series: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The (wall, sim) points at which the sim time changed, plus the last point."""
    out: list[tuple[float, float]] = []
    for wall, sim in series:
        if not out or sim != out[-1][1]:
            out.append((wall, sim))
    if series and out[-1] != series[-1]:
        out.append(series[-1])
    return out


def _flying_again(holds: list[tuple[float, float, float, float]], t0: float) -> float:
    """The end of the outage a fault at `t0` caused: the end of the first hold of the vehicle's sim time
    that began within 2 s of the fault (a restart takes seconds; the hold begins at the kill), or `t0`
    if none did (the fault stopped nothing)."""
    for a, b, _, _ in holds:
        if t0 - 0.5 <= a <= t0 + 2.0:
            return b
    return t0


def _runs_sim_s(samples: list[tuple[float, int, float]]) -> list[float]:
    """Sim seconds flown per run, as seen."""
    spans: dict[int, tuple[float, float]] = {}
    for _, run, ts in samples:
        lo, hi = spans.get(run, (ts, ts))
        spans[run] = (min(lo, ts), max(hi, ts))
    return [hi - lo for lo, hi in spans.values()]
