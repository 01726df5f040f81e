"""Nothing lost (issue 10, deliverable 3; docs/design.md §7), with real processes.

After SIGTERM every recording, dataset and tlog is complete: every row (or packet) the process had
produced is in the file and its last line (record) is whole, and the process exits 0 within 2 s. After
SIGKILL every row up to the last flush reads back through the project's readers, at most a partial last
line dropped. Flush intervals: `quav record` 200 rows; `quav plant --record` and `quav controller
--record` 200 rows (4 s of sim time at 50 Hz); `quav dataset` after every flight; the tlog every second
of wall time. Run files (`quav simulate --out FILE.npz`) appear only whole: after SIGKILL the final name
holds nothing or the previous complete file.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import samples
import zenoh

from quav_sitl.contracts import schema
from quav_sitl.contracts.recording import read_csv_recording, read_npz, write_npz_atomic
from quav_sitl.tools import zenoh_io

ROOT = Path(__file__).resolve().parents[1]
EXIT_S = 2.0  # docs/design.md §9: exit 0 on SIGINT/SIGTERM within 2 s
WAIT_S = 60.0  # readiness timeouts: generous, the machine is shared (a timeout fails the test)
QUAV = [sys.executable, "-m", "quav_sitl.tools.cli"]
TELEMETRY_STEP_US = samples.TELEMETRY_STEP_US  # 50 Hz


# ------------------------------------------------------------------------------------- helpers


_free_port = samples.free_port


def _wait_until(condition: Callable[[], bool], what: str, timeout_s: float = WAIT_S) -> None:
    samples.wait_until(condition, what, timeout_s)


def _port_accepts(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


class _Procs:
    """Processes started by one test, each with its stderr in a file; all killed at the end."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, name: str, argv: list[str]) -> subprocess.Popen[bytes]:
        with open(self.tmp_path / f"{name}.err", "wb") as err:
            proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err, cwd=ROOT)
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.tmp_path / f"{name}.err").read_text(errors="replace")

    def wait_log(self, name: str, pattern: str, timeout_s: float = WAIT_S) -> re.Match[str]:
        found: list[re.Match[str]] = []

        def seen() -> bool:
            assert self.procs[name].poll() is None, f"{name} exited early:\n{self.log(name)[-3000:]}"
            match = re.search(pattern, self.log(name))
            if match:
                found.append(match)
            return match is not None

        _wait_until(seen, f"{pattern!r} in the log of {name}", timeout_s)
        return found[0]

    def stop(self, name: str, sig: signal.Signals) -> float:
        """Send `sig`, wait for the exit; returns the seconds it took (asserts exit 0 after SIGTERM)."""
        proc = self.procs[name]
        assert proc.poll() is None, f"{name} exited before {sig.name}:\n{self.log(name)[-3000:]}"
        sent = time.monotonic()
        proc.send_signal(sig)
        try:
            code = proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise AssertionError(f"{name} did not exit after {sig.name}:\n{self.log(name)[-3000:]}") from None
        took = time.monotonic() - sent
        print(f"{name} exited {code} {took:.2f} s after {sig.name}")  # shown by pytest -rP
        if sig is signal.SIGKILL:
            assert code == -signal.SIGKILL
        else:
            assert code == 0, f"{name} exited {code} after {sig.name}:\n{self.log(name)[-3000:]}"
            assert took < EXIT_S, f"{name} took {took:.2f} s to exit after {sig.name}"
        return took

    def kill_all(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=10)


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[_Procs]:
    started = _Procs(tmp_path)
    try:
        yield started
    finally:
        started.kill_all()


def _router(procs: _Procs) -> str:
    """Start `quav router` on a free loopback port (multicast scouting is off in every session)."""
    port = _free_port()
    procs.start("router", [*QUAV, "router", "--zenoh-listen", f"tcp/127.0.0.1:{port}"])
    _wait_until(lambda: _port_accepts(port), "the router to listen")
    return f"tcp/127.0.0.1:{port}"


def _whole_lines(path: Path) -> tuple[int, bool]:
    """(complete lines, whether the file ends with a whole line)."""
    raw = path.read_bytes()
    return raw.count(b"\n"), raw.endswith(b"\n")


def _assert_contiguous(t_us: np.ndarray, *, first: int = 0) -> None:
    expected = first + TELEMETRY_STEP_US * np.arange(len(t_us))
    assert np.array_equal(t_us.astype(np.int64), expected), "rows missing or out of order"


# ------------------------------------------------------------------------------------- quav record


_telemetry, _truth = samples.telemetry, samples.truth


RECORDED = 437  # vehicle 1's pairs: two flushes (200, 400) and 37 rows since the last one
SENTINEL = 200  # vehicle 2's pairs, published after vehicle 1's


def _publish_pairs(publishers: dict[str, zenoh.Publisher], vehicle: int, run_id: int, ks: range) -> None:
    """Telemetry and truth for each k. Paced at about 2 ms a pair: zenoh-python runs each subscriber's
    callback in its own thread, so the recorder's telemetry and truth subscribers may take a burst in
    different orders, and a sample whose partner's row was written more than `join_window` (50) samples
    earlier goes to the run's late file."""
    for k in ks:
        publishers["telemetry"].put(schema.encode(_telemetry(vehicle, run_id, k)))
        publishers["truth"].put(schema.encode(_truth(vehicle, run_id, k)))
        time.sleep(0.002)  # deliberate: the pacing above, not a wait


def _sides(path: Path) -> tuple[list[int], list[int]]:
    """The k of every telemetry sample and of every truth sample in a `quav record` file and its late
    file (if any), sorted."""
    telemetry: list[int] = []
    truth: list[int] = []
    late = path.with_name(path.stem + ".late.csv")
    for part in (path, late) if late.exists() else (path,):
        rec = read_csv_recording(part)
        k = (rec.data["t_us"] // TELEMETRY_STEP_US).astype(int)
        telemetry += k[~np.isnan(rec.data["seq"].astype(float))].tolist()
        truth += k[~np.isnan(rec.data["true_mass_kg"])].tolist()
    return sorted(telemetry), sorted(truth)


@contextlib.contextmanager
def _recording_fed(procs: _Procs, tmp_path: Path) -> Iterator[Path]:
    """`quav record` running, fed RECORDED pairs for vehicle 1, then SENTINEL pairs for vehicle 2; yields
    the output directory once both sides of vehicle 2's samples read back. Each subscriber takes its
    samples in order (one session and link to the router, one callback thread per subscriber), so by
    then the recorder has taken every sample of vehicle 1."""
    endpoint = _router(procs)
    out = tmp_path / "rec"
    procs.start("record", [*QUAV, "record", "--zenoh-connect", endpoint, "--out-dir", str(out)])
    with zenoh_io.open_session(zenoh_io.ZenohOptions(connect=(endpoint,))) as session:
        assert session.wait_open(timeout_s=WAIT_S)
        zsession = session.zenoh
        assert zsession is not None
        per_vehicle = {}
        for vehicle in (1, 2, 3):  # BLOCK, not the stack's DROP: the test must not lose what it compares
            per_vehicle[vehicle] = {
                "telemetry": zsession.declare_publisher(
                    zenoh_io.telemetry_key(vehicle), congestion_control=zenoh.CongestionControl.BLOCK
                ),
                "truth": zsession.declare_publisher(
                    zenoh_io.truth_key(vehicle), congestion_control=zenoh.CongestionControl.BLOCK
                ),
            }
        # readiness: both of the recorder's subscriptions take samples once vehicle 3's file shows both
        # sides (its first 200 rows are flushed)
        warmup = out / "v3-run9.csv"
        k = 0

        def subscribed() -> bool:
            nonlocal k
            _publish_pairs(per_vehicle[3], 3, 9, range(k, k + 1))
            k += 1
            if not warmup.exists():
                return False
            telemetry, truth = _sides(warmup)
            return bool(telemetry) and bool(truth)

        _wait_until(subscribed, "the recorder to subscribe")
        _publish_pairs(per_vehicle[1], 1, 42, range(RECORDED))
        _publish_pairs(per_vehicle[2], 2, 43, range(SENTINEL))
        sentinel = out / "v2-run43.csv"
        everything = (list(range(SENTINEL)), list(range(SENTINEL)))
        _wait_until(
            lambda: sentinel.exists() and _sides(sentinel) == everything,
            "the recorder to write both sides of vehicle 2's samples",
        )
        yield out
        for publishers in per_vehicle.values():
            for publisher in publishers.values():
                publisher.undeclare()


@pytest.mark.slow
def test_quav_record_after_sigterm_holds_every_published_sample(procs: _Procs, tmp_path: Path) -> None:
    with _recording_fed(procs, tmp_path) as out:
        procs.stop("record", signal.SIGTERM)
    path = out / "v1-run42.csv"
    assert _sides(path) == (list(range(RECORDED)), list(range(RECORDED)))  # every sample published
    rec = read_csv_recording(path)
    assert _whole_lines(path)[1]
    print(f"record SIGTERM: published {RECORDED} pairs, read back {len(rec)} rows")


@pytest.mark.slow
def test_quav_record_after_sigkill_reads_back_to_the_last_flush(procs: _Procs, tmp_path: Path) -> None:
    with _recording_fed(procs, tmp_path) as out:
        procs.stop("record", signal.SIGKILL)
    path = out / "v1-run42.csv"
    rec = read_csv_recording(path)
    assert 400 <= len(rec) <= RECORDED  # flushed at 200 and 400 rows
    telemetry, truth = _sides(path)
    assert telemetry == list(range(len(telemetry))) and truth == list(range(len(truth)))  # a prefix
    assert len(telemetry) >= 400 - 50 and len(truth) >= 400 - 50  # (rows join within 50 samples)
    print(f"record SIGKILL: published {RECORDED} pairs, flushed >= 400 rows, read back {len(rec)} rows")


# ------------------------------------------------------------------------------------- plant, controller, tlog


def _tlog_packets(raw: bytes) -> tuple[list[bytes], int]:
    """Split a tlog (8-byte big-endian µs timestamp, then one MAVLink packet) into packets; also returns
    the bytes of a partial last record (0 if the file ends with a whole one)."""
    packets: list[bytes] = []
    at = 0
    while at + 8 < len(raw):
        magic = raw[at + 8]
        if magic == 0xFD:  # MAVLink 2: 10-byte header, payload, CRC, 13-byte signature if flagged
            if at + 11 > len(raw):
                break
            size = 10 + raw[at + 9] + 2 + (13 if raw[at + 10] & 0x01 else 0)
        elif magic == 0xFE:  # MAVLink 1
            size = 6 + raw[at + 9] + 2
        else:
            raise AssertionError(f"tlog record at byte {at} does not hold a MAVLink packet")
        if at + 8 + size > len(raw):
            break
        packets.append(raw[at + 8 : at + 8 + size])
        at += 8 + size
    return packets, len(raw) - at


class _GroundStation:
    """A UDP socket the controller's ``udpout`` sends to; keeps every datagram with its arrival time."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.datagrams: list[tuple[float, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            self.datagrams.append((time.monotonic(), data))

    def close(self) -> list[tuple[float, bytes]]:
        """Stop listening (after taking what waits in the socket); every datagram received."""
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join(5)
            self.sock.setblocking(False)
            with contextlib.suppress(BlockingIOError):
                while True:
                    self.datagrams.append((time.monotonic(), self.sock.recv(65535)))
            self.sock.close()
        return self.datagrams


@contextlib.contextmanager
def _flight(
    procs: _Procs, tmp_path: Path
) -> Iterator[tuple[Callable[[], None], dict[str, list], _GroundStation]]:
    """A router, a plant (``--record``) and a controller (``--record``, ``--tlog``, one ``udpout`` ground
    station) flying at 5x real time, and a zenoh subscriber on their telemetry and truth. Yields
    (drain, seen, ground station): ``drain()`` moves the samples that arrived into ``seen``."""
    endpoint = _router(procs)
    plant_port = _free_port()
    gcs = _GroundStation()
    seen: dict[str, list] = {"telemetry": [], "truth": []}
    with zenoh_io.open_session(zenoh_io.ZenohOptions(connect=(endpoint,))) as session:
        assert session.wait_open(timeout_s=WAIT_S)
        sub = zenoh_io.declare_subscriber_channels(session, ["quav/1/telemetry", "quav/1/truth"])

        def drain() -> None:
            for sample in sub.drain():
                record = schema.decode(sample.payload.to_bytes())
                seen["telemetry" if isinstance(record, schema.Telemetry) else "truth"].append(record)

        common = ["--zenoh-connect", endpoint, "--port", str(plant_port)]
        procs.start(
            "plant", [*QUAV, "plant", *common, "--speed", "5", "--record", str(tmp_path / "truth.csv")]
        )
        procs.start("controller", [*QUAV, "controller", *common, "--record", str(tmp_path / "telemetry.csv"),
                                   "--tlog", str(tmp_path / "gcs.tlog"), "--gcs", f"udpout:127.0.0.1:{gcs.port}"])  # fmt: skip
        try:
            yield drain, seen, gcs
        finally:
            gcs.close()


def _wait_telemetry(drain: Callable[[], None], seen: dict[str, list], count: int, procs: _Procs) -> None:
    def enough() -> bool:
        drain()
        for name in ("plant", "controller"):
            assert procs.procs[name].poll() is None, procs.log(name)[-3000:]
        return len(seen["telemetry"]) >= count and len(seen["truth"]) >= count

    _wait_until(enough, f"{count} telemetry and truth samples on zenoh")


@pytest.mark.slow
def test_plant_controller_and_tlog_after_sigterm_hold_everything_produced(
    procs: _Procs, tmp_path: Path
) -> None:
    with _flight(procs, tmp_path) as (drain, seen, gcs):
        _wait_telemetry(drain, seen, 450, procs)  # past two flushes, mid-way to the third
        procs.stop("controller", signal.SIGTERM)
        # the plant now waits for an answer that does not come: no more truth, nothing integrated
        procs.stop("plant", signal.SIGTERM)
        # deliberate delay, not synchronisation: both processes have exited (everything is published);
        # zenoh may still deliver some, and more seen only strengthens the assertions below
        time.sleep(0.2)
        drain()
        datagrams = gcs.close()

    telemetry = read_csv_recording(tmp_path / "telemetry.csv")
    assert _whole_lines(tmp_path / "telemetry.csv")[1]
    _assert_contiguous(telemetry.data["t_us"])
    seq = telemetry.data["seq"]
    assert len(set(np.diff(seq))) == 1  # one sample every 5 control ticks, none skipped
    last_seen = max(s.t_us for s in seen["telemetry"])
    assert telemetry.data["t_us"][-1] >= last_seen  # everything published is in the file
    assert {s.t_us for s in seen["telemetry"]} <= set(telemetry.data["t_us"].tolist())

    truth = read_csv_recording(tmp_path / "truth.csv")
    assert _whole_lines(tmp_path / "truth.csv")[1]
    _assert_contiguous(truth.data["t_us"])
    assert truth.data["t_us"][-1] >= max(s.t_us for s in seen["truth"])
    stopped_at = re.search(r"plant stopped at t=([0-9.]+) s", procs.log("plant"))
    assert stopped_at is not None
    assert truth.data["t_us"][-1] <= round(float(stopped_at.group(1)) * 1e6)
    # the controller answered the plant's last tick: the telemetry reaches the truth's last sample
    assert telemetry.data["t_us"][-1] <= truth.data["t_us"][-1]

    packets, partial = _tlog_packets((tmp_path / "gcs.tlog").read_bytes())
    assert partial == 0  # the last record is whole
    sent = [data for _, data in datagrams]
    assert len(sent) > 10
    assert packets == sent  # every packet sent to the ground station, in order, and nothing else
    print(f"SIGTERM: telemetry seen on zenoh {len(seen['telemetry'])}, in file {len(telemetry)}; truth seen "
          f"{len(seen['truth'])}, in file {len(truth)}; tlog packets {len(packets)} of {len(sent)} sent")  # fmt: skip


@pytest.mark.slow
def test_plant_controller_and_tlog_after_sigkill_read_back_to_the_last_flush(
    procs: _Procs, tmp_path: Path
) -> None:
    with _flight(procs, tmp_path) as (drain, seen, gcs):
        _wait_telemetry(drain, seen, 450, procs)
        produced_telemetry = max(s.t_us for s in seen["telemetry"]) // TELEMETRY_STEP_US  # rows before it
        produced_truth = max(s.t_us for s in seen["truth"]) // TELEMETRY_STEP_US
        killed_at = time.monotonic()
        procs.stop("controller", signal.SIGKILL)
        procs.stop("plant", signal.SIGKILL)
        datagrams = gcs.close()

    telemetry = read_csv_recording(tmp_path / "telemetry.csv")
    _assert_contiguous(telemetry.data["t_us"])
    assert len(telemetry) >= 200 * (produced_telemetry // 200)  # every flushed row (flush every 200)
    truth = read_csv_recording(tmp_path / "truth.csv")
    _assert_contiguous(truth.data["t_us"])
    assert len(truth) >= 200 * (produced_truth // 200)

    raw = (tmp_path / "gcs.tlog").read_bytes()
    packets, partial = _tlog_packets(raw)
    sent = [data for _, data in datagrams]
    assert packets == sent[: len(packets)]  # a prefix of what was sent, cut at most in its last record
    assert partial < 8 + 280
    flushed = [data for at, data in datagrams if at < killed_at - 1.5]  # flushed every 1 s of wall time
    assert len(packets) >= len(flushed) > 0

    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "gcs.tlog"), dialect="common")
    read_back = 0
    while log.recv_match() is not None:
        read_back += 1
    assert read_back >= len(flushed)
    print(f"SIGKILL: telemetry produced >= {produced_telemetry}, read back {len(telemetry)}; truth produced >= "
          f"{produced_truth}, read back {len(truth)}; tlog sent {len(sent)}, flushed >= {len(flushed)}, "
          f"read back {len(packets)} (pymavlink {read_back}), partial tail {partial} bytes")  # fmt: skip


# ------------------------------------------------------------------------------------- quav dataset

FLIGHT_S = 20  # hover, 20 s of sim time a flight: 1,000 rows at 50 Hz, about 1 s of wall time
FLIGHT_ROWS = FLIGHT_S * 50


def _start_dataset(procs: _Procs, out: Path) -> None:
    procs.start(
        "dataset",
        [*QUAV, "dataset", "--scenario", "hover", "--duration", str(FLIGHT_S), "--runs", "12", "--out",
         str(out), "--no-progress", "--log-level", "DEBUG"],
    )  # fmt: skip
    procs.wait_log("dataset", r"DEBUG run 2 \(hover #1\): 1000 rows")  # two flights written and flushed


def _flights(path: Path) -> dict[int, np.ndarray]:
    rec = read_csv_recording(path)
    run_ids = rec.data["run_id"].astype(int)
    return {int(r): rec.data["t_us"][run_ids == r] for r in np.unique(run_ids)}


@pytest.mark.slow
def test_quav_dataset_after_sigterm_holds_every_flight_flown_whole(procs: _Procs, tmp_path: Path) -> None:
    out = tmp_path / "dataset.csv"
    _start_dataset(procs, out)
    procs.stop("dataset", signal.SIGTERM)
    logged = len(re.findall(r"DEBUG run \d+ \(hover #\d+\): 1000 rows", procs.log("dataset")))
    assert "stopped by SIGTERM" in procs.log("dataset")
    flights = _flights(out)
    assert sorted(flights) == list(range(1, len(flights) + 1))
    assert logged <= len(flights) <= logged + 1  # a flight written while the signal waited is not logged
    for t_us in flights.values():
        assert len(t_us) == FLIGHT_ROWS  # whole flights only: the one in the air is dropped
        _assert_contiguous(t_us)
    assert _whole_lines(out) == (
        1 + len(read_csv_recording(out).metadata) + 1 + FLIGHT_ROWS * len(flights),
        True,
    )
    print(f"dataset SIGTERM: {logged} flights logged, {len(flights)} whole flights in the file")


@pytest.mark.slow
def test_quav_dataset_after_sigkill_reads_back_every_flushed_flight(procs: _Procs, tmp_path: Path) -> None:
    out = tmp_path / "dataset.csv"
    _start_dataset(procs, out)
    procs.stop("dataset", signal.SIGKILL)
    flights = _flights(out)
    logged = len(re.findall(r"DEBUG run \d+ \(hover #\d+\): 1000 rows", procs.log("dataset")))
    assert logged >= 2
    for run_id in range(1, logged + 1):  # flushed after every flight
        assert len(flights[run_id]) == FLIGHT_ROWS
    for t_us in flights.values():  # a flight being written when killed: a prefix of it
        _assert_contiguous(t_us)
    print(
        f"dataset SIGKILL: {logged} flights flushed, rows per flight read back {[len(t) for t in flights.values()]}"
    )


# ------------------------------------------------------------------------------------- run files (NPZ)


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _simulate_mid_run(procs: _Procs, out: Path) -> None:
    """`quav simulate` of 600 s of sim time (about 20 s of CPU), waited on until it is well into the run.
    (The scenario's own 60 s now fly in about 2 s: a run that short could end before the signal.)"""
    proc = procs.start(
        "simulate",
        [*QUAV, "simulate", "--scenario", "sitl-time-varying", "--duration", "600", "--out", str(out)],
    )
    # no readiness signal exists before the run completes: CPU time past the imports and numba's load
    _wait_until(lambda: proc.poll() is not None or _cpu_seconds(proc.pid) > 2.5, "simulate to be mid-run")
    assert proc.poll() is None, procs.log("simulate")


def _previous_run(path: Path) -> dict[str, np.ndarray]:
    arrays = {"t_s": np.arange(5.0), "pos_enu_m": np.zeros((5, 3))}
    write_npz_atomic(path, arrays, {"status": "previous"})
    return arrays


def _leftovers(directory: Path, name: str) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.startswith(f".{name}"))


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_quav_simulate_killed_mid_run_leaves_the_previous_run_file(
    sig: signal.Signals, procs: _Procs, tmp_path: Path
) -> None:
    out = tmp_path / "run.npz"
    previous = _previous_run(out)
    _simulate_mid_run(procs, out)
    procs.stop("simulate", sig)
    if sig is signal.SIGTERM:
        assert f"stopped by SIGTERM before the run completed; nothing written to {out}" in procs.log(
            "simulate"
        )
    arrays, metadata = read_npz(out)
    assert metadata == {"status": "previous"}
    assert np.array_equal(arrays["t_s"], previous["t_s"])
    assert _leftovers(tmp_path, out.name) == []  # no temporary: the write had not begun


@pytest.mark.slow
def test_quav_simulate_killed_without_a_previous_file_leaves_nothing(procs: _Procs, tmp_path: Path) -> None:
    out = tmp_path / "run.npz"
    _simulate_mid_run(procs, out)
    procs.stop("simulate", signal.SIGKILL)
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(".err")) == []


SLOW_WRITER = """
import sys, time
import numpy as np
from quav_sitl.contracts import recording

write_array = np.lib.format.write_array

paused = []

def slow_write_array(member, array, **kwargs):  # the first member written, then one pause
    write_array(member, array, **kwargs)
    if not paused:
        paused.append(True)
        print("writing", flush=True)
        time.sleep(float(sys.argv[2]))  # deliberate: the pause mid-write under test

np.lib.format.write_array = slow_write_array
"""

SLOW_WRITE_NPZ = (
    SLOW_WRITER
    + """
recording.write_npz_atomic(sys.argv[1], {"t_s": np.arange(1e5), "x": np.ones((1000, 3))}, {"status": "new"})
"""
)

SLOW_SIMULATE = (
    SLOW_WRITER
    + """
from firmware_bridge.harness import simulate
sys.exit(simulate.main(simulate.SimulateConfig(scenario="hover", duration_s=2.0, out=sys.argv[1])))
"""
)


def _start_writer(procs: _Procs, name: str, code: str, out: Path, pause_s: float) -> None:
    """A Python process running `code`, waited on until it has written the first array of `out`."""
    said = procs.tmp_path / f"{name}.out"
    with open(said, "wb") as stdout, open(procs.tmp_path / f"{name}.err", "wb") as stderr:
        proc = subprocess.Popen(
            [sys.executable, "-c", code, str(out), str(pause_s)], stdout=stdout, stderr=stderr, cwd=ROOT
        )
    procs.procs[name] = proc
    _wait_until(lambda: proc.poll() is not None or said.read_text() == "writing\n", f"{name} to write")
    assert proc.poll() is None, procs.log(name)


def test_npz_writer_killed_mid_write_leaves_the_previous_file_and_a_temporary_the_next_write_removes(
    procs: _Procs, tmp_path: Path
) -> None:
    out = tmp_path / "run.npz"
    _previous_run(out)
    _start_writer(procs, "writer", SLOW_WRITE_NPZ, out, 30.0)
    pid = procs.procs["writer"].pid
    procs.stop("writer", signal.SIGKILL)
    assert read_npz(out)[1] == {"status": "previous"}
    # SIGKILL lets no process clean up: its temporary stays until the next write of the same name
    assert _leftovers(tmp_path, out.name) == [f".{out.name}.tmp-{pid}"]
    write_npz_atomic(out, {"t_s": np.arange(3.0)}, {"status": "next"})
    assert read_npz(out)[1] == {"status": "next"}
    assert _leftovers(tmp_path, out.name) == []


@pytest.mark.slow
def test_quav_simulate_sigterm_while_writing_finishes_the_run_file(procs: _Procs, tmp_path: Path) -> None:
    out = tmp_path / "run.npz"
    _previous_run(out)
    _start_writer(procs, "simulate", SLOW_SIMULATE, out, 1.0)
    procs.stop("simulate", signal.SIGTERM)  # the write is held in the signal's way: it completes first
    arrays, metadata = read_npz(out)
    assert metadata["status"] == "completed" and len(arrays["t_s"]) > 0
    assert _leftovers(tmp_path, out.name) == []
    assert "stopped by SIGTERM after the run completed" in procs.log("simulate")
