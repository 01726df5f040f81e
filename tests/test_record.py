"""`quav record`: telemetry and truth joined into one CSV per vehicle and run, live over zenoh."""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import samples

from quav_sitl import record, schema
from quav_sitl.recording import read_csv_recording

_telemetry, _truth = samples.telemetry, samples.truth


def test_columns_are_telemetry_then_prefixed_truth_without_repeated_keys() -> None:
    assert record.COLUMNS[: len(record.TELEMETRY_COLUMNS)] == schema.columns(schema.Telemetry)
    truth_part = record.COLUMNS[len(record.TELEMETRY_COLUMNS) :]
    assert truth_part[0] == "true_pos_enu_m_0"
    assert all(c.startswith("true_") for c in truth_part)
    assert not {"true_vehicle", "true_run_id", "true_t_s", "true_t_us"} & set(truth_part)


def test_joiner_pairs_by_time_in_any_arrival_order(tmp_path: Path) -> None:
    joiner = record.RecordingJoiner(tmp_path, join_window=5)
    for k in range(10):  # truth runs two samples ahead of telemetry
        joiner.add(_truth(1, 7, k))
        if k >= 2:
            joiner.add(_telemetry(1, 7, k - 2))
    for k in range(8, 10):
        joiner.add(_telemetry(1, 7, k))
    assert joiner.close() == {(1, 7): 10}
    rec = read_csv_recording(tmp_path / "v1-run7.csv")
    assert list(rec.data["t_us"]) == [k * 20_000 for k in range(10)]
    assert list(rec.data["seq"]) == list(range(10))
    assert rec.data["true_pos_enu_m_0"] == pytest.approx([0.1 * k + 0.01 for k in range(10)])
    assert rec.metadata["run_id"] == 7


def test_a_side_that_never_comes_leaves_empty_cells_after_the_window(tmp_path: Path) -> None:
    joiner = record.RecordingJoiner(tmp_path, join_window=3, flush_every=1)
    for k in range(6):
        joiner.add(_telemetry(2, 1, k))
    # rows older than the window were written without waiting for truth
    assert len(read_csv_recording(tmp_path / "v2-run1.csv")) == 3
    joiner.close()
    rec = read_csv_recording(tmp_path / "v2-run1.csv")
    assert len(rec) == 6
    assert all(math.isnan(v) for v in rec.data["true_mass_kg"])


def test_each_vehicle_and_run_gets_its_own_file(tmp_path: Path) -> None:
    joiner = record.RecordingJoiner(tmp_path)
    for vehicle, run_id in ((1, 5), (2, 5), (1, 6)):
        joiner.add(_telemetry(vehicle, run_id, 0))
    joiner.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v1-run5.csv", "v1-run6.csv", "v2-run5.csv"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, deadline: float) -> None:
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise AssertionError(f"nothing listens on {port}")


PUBLISHER = """
import sys, time
from quav_sitl import zenoh_io, schema
sys.path.insert(0, {tests!r})
from test_record import _telemetry, _truth
opts = zenoh_io.ZenohOptions(connect=({endpoint!r},))
with zenoh_io.open_session(opts) as s:
    tel = zenoh_io.declare_publisher(s, zenoh_io.telemetry_key(1))
    tru = zenoh_io.declare_publisher(s, zenoh_io.truth_key(1))
    junk = zenoh_io.declare_publisher(s, "quav/1/telemetry")
    k = 0
    while True:  # until killed: the test stops it
        junk.put(b"{{not json")
        tel.put(schema.encode(_telemetry(1, 42, k)))
        tru.put(schema.encode(_truth(1, 42, k)))
        k += 1
        time.sleep(0.005)
"""


@pytest.mark.slow
def test_quav_record_writes_live_zenoh_samples(tmp_path: Path) -> None:
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs = []
    try:
        router = subprocess.Popen(
            [sys.executable, "-m", "quav_sitl.cli", "router", "--zenoh-listen", endpoint],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        )  # fmt: skip
        procs.append(router)
        _wait_port(port, time.monotonic() + 20)
        out = tmp_path / "rec"
        recorder = subprocess.Popen(
            [sys.executable, "-m", "quav_sitl.cli", "record", "--zenoh-connect", endpoint, "--out-dir", str(out)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        procs.append(recorder)
        code = PUBLISHER.format(tests=str(Path(__file__).parent), endpoint=endpoint)
        publisher = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE)
        procs.append(publisher)
        path = out / "v1-run42.csv"
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if path.exists() and len(read_csv_recording(path)) >= 400:  # flushed twice at 200 rows
                break
            time.sleep(0.1)
        else:
            pytest.fail("the recording did not grow to 400 rows in 30 s")
        publisher.kill()
        recorder.send_signal(signal.SIGINT)
        _, err = recorder.communicate(timeout=10)
        assert recorder.returncode == 0, err
        rec = read_csv_recording(path)
        seq = list(rec.data["seq"])
        assert seq == sorted(seq) and len(rec) >= 400
        joined = ~(rec.data["true_mass_kg"] != rec.data["true_mass_kg"])  # not NaN: both sides present
        assert joined.mean() > 0.95
        assert "rejected a sample" in err and err.count("rejected a sample") == 1  # logged once per kind
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=10)
