"""`quav record`: telemetry and truth joined into one CSV per vehicle and run, live over zenoh."""

from __future__ import annotations

import dataclasses
import logging
import math
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, ClassVar

import pytest
import samples

from quav_sitl.contracts import schema
from quav_sitl.contracts.recording import CsvRecordingWriter, read_csv_recording
from quav_sitl.tools import recorder

_telemetry, _truth = samples.telemetry, samples.truth


def test_columns_are_telemetry_then_prefixed_truth_without_repeated_keys() -> None:
    assert recorder.COLUMNS[: len(recorder.TELEMETRY_COLUMNS)] == schema.columns(schema.Telemetry)
    truth_part = recorder.COLUMNS[len(recorder.TELEMETRY_COLUMNS) :]
    assert truth_part[0] == "true_pos_enu_m_0"
    assert all(c.startswith("true_") for c in truth_part)
    assert not {"true_vehicle", "true_run_id", "true_t_s", "true_t_us"} & set(truth_part)


def test_joiner_pairs_by_time_in_any_arrival_order(tmp_path: Path) -> None:
    joiner = recorder.RecordingJoiner(tmp_path, join_window=5)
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
    joiner = recorder.RecordingJoiner(tmp_path, join_window=3, flush_every=1)
    for k in range(6):
        joiner.add(_telemetry(2, 1, k))
    # rows older than the window were written without waiting for truth
    assert len(read_csv_recording(tmp_path / "v2-run1.csv")) == 3
    joiner.close()
    rec = read_csv_recording(tmp_path / "v2-run1.csv")
    assert len(rec) == 6
    assert all(math.isnan(v) for v in rec.data["true_mass_kg"])


def test_each_vehicle_and_run_gets_its_own_file(tmp_path: Path) -> None:
    joiner = recorder.RecordingJoiner(tmp_path)
    for vehicle, run_id in ((1, 5), (2, 5), (1, 6)):
        joiner.add(_telemetry(vehicle, run_id, 0))
    joiner.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v1-run5.csv", "v1-run6.csv", "v2-run5.csv"]


# ------------------------------------------------------------------------------------- late samples


def _t_us(path: Path) -> list[int]:
    return [int(t) for t in read_csv_recording(path).data["t_us"]]


def test_a_partner_after_its_row_was_written_goes_to_the_late_file_in_order(tmp_path: Path) -> None:
    joiner = recorder.RecordingJoiner(tmp_path, join_window=2)
    kinds = [joiner.add(_telemetry(1, 7, k)) for k in range(5)]  # rows 0..2 are written alone
    kinds += [joiner.add(_truth(1, 7, k)) for k in (0, 3, 4)]  # truth 0 after its row was written
    counts = joiner.close()
    assert _t_us(tmp_path / "v1-run7.csv") == [k * 20_000 for k in range(5)]  # increasing, each once
    assert counts == {(1, 7): 5}
    assert kinds == [None] * 5 + ["late partner", None, None]
    assert joiner.late == {"late partner": 1}
    late = read_csv_recording(tmp_path / "v1-run7.late.csv")
    assert list(late.data["t_us"]) == [0] and late.data["true_mass_kg"][0] == 3.5
    assert math.isnan(late.data["seq"][0])  # the telemetry side is in the main file's row
    assert late.metadata == {"vehicle": 1, "run_id": 7, "writer": "quav record", "late": True}


def test_duplicates_and_earlier_t_us_are_counted_by_kind_and_kept_out_of_order(tmp_path: Path) -> None:
    joiner = recorder.RecordingJoiner(tmp_path, join_window=3)
    kinds = [joiner.add(_telemetry(2, 1, 0))]
    kinds.append(joiner.add(dataclasses.replace(_telemetry(2, 1, 0), seq=99)))  # while the first waits
    for k in range(1, 6):
        kinds += [joiner.add(_telemetry(2, 1, k)), joiner.add(_truth(2, 1, k))]
    kinds.append(joiner.add(_truth(2, 1, 2)))  # its row is written, with both sides
    kinds.append(joiner.add(_truth(2, 1, 0)))  # its row is written, without truth
    kinds.append(joiner.add(_truth(2, 1, 0)))  # and its late partner came already
    kinds.append(joiner.add(dataclasses.replace(_telemetry(2, 1, 3), t_us=50_000, t_s=0.05)))  # no such row
    counts = joiner.close()
    rec = read_csv_recording(tmp_path / "v2-run1.csv")
    assert list(rec.data["t_us"]) == [k * 20_000 for k in range(6)]
    assert list(rec.data["seq"]) == list(range(6))  # the first telemetry at t_us 0, not the duplicate
    assert counts == {(2, 1): 6}
    duplicate, partner, earlier = "duplicate t_us", "late partner", "t_us at or before the last written row"
    assert kinds == [None, duplicate] + [None] * 10 + [duplicate, partner, duplicate, earlier]
    assert joiner.late == {duplicate: 3, partner: 1, earlier: 1}
    late = read_csv_recording(tmp_path / "v2-run1.late.csv")  # in arrival order: nothing is lost
    assert list(late.data["t_us"]) == [0, 40_000, 0, 0, 50_000]
    assert list(late.data["seq"][[0, 4]]) == [99, 3]


def test_each_kind_of_late_sample_is_logged_once(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    joiner = recorder.RecordingJoiner(tmp_path, join_window=1)
    for k in range(4):
        joiner.add(_telemetry(3, 2, k))
    with caplog.at_level(logging.WARNING, logger="quav.record"):
        for k in range(3):
            joiner.add(_truth(3, 2, k))
            joiner.add(_truth(3, 2, k))
    joiner.close()
    assert joiner.late == {"late partner": 3, "duplicate t_us": 3}
    assert [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING] == [
        "vehicle 3 run 2: a late partner at t_us 0 (its row was written without it; a longer join window,"
        " e.g. --set join_window=200, avoids this): kept in v3-run2.late.csv (further samples of this"
        " kind are only counted)",
        "vehicle 3 run 2: a duplicate t_us at t_us 0 (the run has a truth sample at this t_us already):"
        " kept in v3-run2.late.csv (further samples of this kind are only counted)",
    ]


def test_a_restarted_recorder_continues_the_run_in_a_numbered_file_and_touches_the_old_one_not(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """`quav record` restarted during a flight meets its run's file from before (it raised
    FileExistsError and the recorder died)."""
    first = recorder.RecordingJoiner(tmp_path, join_window=1)
    for k in range(3):
        first.add(_telemetry(1, 5, k))
    first.add(_truth(1, 4, 0))  # a late file of another run
    first.add(_truth(1, 4, 0))
    first.close()
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.name != "v1-run4.csv"}
    for session, ks in ((2, range(3, 6)), (3, range(6, 8))):
        joiner = recorder.RecordingJoiner(tmp_path)
        with caplog.at_level(logging.WARNING, logger="quav.record"):
            for k in ks:
                joiner.add(_telemetry(1, 5, k))
                joiner.add(_truth(1, 5, k))
        assert joiner.close() == {(1, 5): len(ks)}
        assert joiner.path_for(1, 5) == tmp_path / f"v1-run5.{session}.csv"
        assert _t_us(joiner.path_for(1, 5)) == [k * 20_000 for k in ks]
    joiner = recorder.RecordingJoiner(tmp_path)
    (tmp_path / "v1-run4.csv").rename(tmp_path / "moved.csv")  # run 4 now has only its late file
    joiner.add(_telemetry(1, 4, 1))  # whose name the plain pair shares: taken too
    joiner.close()
    assert joiner.path_for(1, 4).name == "v1-run4.2.csv"
    assert {name: (tmp_path / name).read_bytes() for name in before} == before
    assert "v1-run5.csv exists (an earlier quav record): continuing in v1-run5.2.csv" in caplog.text


# ------------------------------------------------------------------------------------- open-file cap


class _TrackedWriter(CsvRecordingWriter):
    """A CsvRecordingWriter that keeps the set of writers open now and the most ever open at once."""

    open_now: ClassVar[set[int]] = set()
    most: ClassVar[int] = 0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        _TrackedWriter.open_now.add(id(self))
        _TrackedWriter.most = max(_TrackedWriter.most, len(_TrackedWriter.open_now))

    def close(self) -> None:
        super().close()
        _TrackedWriter.open_now.discard(id(self))


@pytest.fixture
def tracked(monkeypatch: pytest.MonkeyPatch) -> type[_TrackedWriter]:
    monkeypatch.setattr(_TrackedWriter, "open_now", set())
    monkeypatch.setattr(_TrackedWriter, "most", 0)
    monkeypatch.setattr(recorder, "CsvRecordingWriter", _TrackedWriter)
    return _TrackedWriter


def test_many_runs_stay_within_the_open_file_cap_and_lose_no_row(
    tmp_path: Path, tracked: type[_TrackedWriter]
) -> None:
    joiner = recorder.RecordingJoiner(tmp_path, max_open_files=3, flush_every=2)
    runs = range(10)
    for part in range(3):  # every run comes back after the cap closed its file
        for run_id in runs:
            for k in range(5 * part, 5 * part + 5):
                joiner.add(_telemetry(1, run_id, k))
                joiner.add(_truth(1, run_id, k))
                assert len(tracked.open_now) <= 3 and joiner.open_files <= 3
    assert tracked.most == 3
    assert joiner.close() == {(1, run_id): 15 for run_id in runs}
    assert not tracked.open_now
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"v1-run{r}.csv" for r in runs)
    for run_id in runs:
        rec = read_csv_recording(tmp_path / f"v1-run{run_id}.csv")  # one header: appended, not restarted
        assert rec.metadata == {"vehicle": 1, "run_id": run_id, "writer": "quav record"}
        assert list(rec.data["seq"]) == list(range(15))
        assert rec.data["true_pos_enu_m_0"] == pytest.approx([0.1 * k + 0.01 for k in range(15)])


def test_a_run_closed_for_the_cap_writes_its_waiting_rows_and_keeps_order_after(
    tmp_path: Path, tracked: type[_TrackedWriter]
) -> None:
    joiner = recorder.RecordingJoiner(tmp_path, max_open_files=2)
    for k in range(3):
        joiner.add(_telemetry(1, 1, k))  # waiting for truth
    joiner.add(_telemetry(1, 2, 0))
    joiner.add(_telemetry(1, 3, 0))  # closes run 1's file: its three rows are written without truth
    assert _t_us(tmp_path / "v1-run1.csv") == [0, 20_000, 40_000]
    assert joiner.add(_truth(1, 1, 2)) == "late partner"  # opens only the late file
    assert joiner.add(_telemetry(1, 1, 3)) is None  # reopens the run's file to append
    assert len(tracked.open_now) <= 2
    assert joiner.close() == {(1, 1): 4, (1, 2): 1, (1, 3): 1}
    assert _t_us(tmp_path / "v1-run1.csv") == [0, 20_000, 40_000, 60_000]
    assert _t_us(tmp_path / "v1-run1.late.csv") == [40_000]


def test_a_flood_of_run_ids_is_forgotten_oldest_first_and_a_returning_run_loses_nothing(
    tmp_path: Path,
) -> None:
    joiner = recorder.RecordingJoiner(tmp_path, max_open_files=2, max_runs=4)
    for run_id in range(50):
        joiner.add(_telemetry(1, run_id, 0))
        joiner.add(_truth(1, run_id, 0))
        assert len(joiner.runs) <= 4
    assert joiner.forgotten_runs == 46 and joiner.forgotten_rows == 46
    joiner.add(_telemetry(1, 0, 1))  # run 0 again, long forgotten
    joiner.add(_truth(1, 0, 1))
    counts = joiner.close()
    assert counts == {(1, 47): 1, (1, 48): 1, (1, 49): 1, (1, 0): 1}
    assert joiner.path_for(1, 0).name == "v1-run0.2.csv"
    assert _t_us(tmp_path / "v1-run0.csv") == [0] and _t_us(tmp_path / "v1-run0.2.csv") == [20_000]
    assert sum(len(read_csv_recording(f)) for f in tmp_path.iterdir()) == 51  # every row, once


def test_the_open_file_cap_holds_a_run_and_its_late_file(tmp_path: Path) -> None:
    message = r"^max_open_files must be >= 2 \(a run's file and its late file\), got 1$"
    with pytest.raises(ValueError, match=message):
        recorder.RecordingJoiner(tmp_path, max_open_files=1)


_free_port = samples.free_port


def _wait_port(port: int, deadline: float) -> None:
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise AssertionError(f"nothing listens on {port}")


PUBLISHER = """
import sys, time
from quav_sitl.tools import zenoh_io
from quav_sitl.contracts import schema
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
            [sys.executable, "-m", "quav_sitl.tools.cli", "router", "--zenoh-listen", endpoint],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        )  # fmt: skip
        procs.append(router)
        _wait_port(port, time.monotonic() + 20)
        out = tmp_path / "rec"
        recorder = subprocess.Popen(
            [sys.executable, "-m", "quav_sitl.tools.cli", "record", "--zenoh-connect", endpoint, "--out-dir", str(out)],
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
