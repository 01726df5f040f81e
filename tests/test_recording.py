"""CSV recordings (cut at any byte, flushed, appended) and atomic NPZ run files."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from quav_sitl.contracts import schema
from quav_sitl.contracts.recording import CsvRecordingWriter, read_csv_recording, read_npz, write_npz_atomic
from quav_sitl.contracts.schema import Telemetry

EXTRA = ("note", "gain")  # columns no schema knows: strings and numbers
COLUMNS = (*schema.columns(Telemetry), *EXTRA)
METADATA = {"run_id": 7, "scenario": "hover, then gusts", "gains": {"k1": 0.1, "k2": [1, 2]}, "ok": True}


def _telemetry(seq: int, **changes: Any) -> Telemetry:
    fields: dict[str, Any] = dict(
        vehicle=1,
        run_id=7,
        seq=seq,
        t_s=seq * 20_000 / 1e6,
        t_us=seq * 20_000,
        pos_enu_m=(0.1, 0.2, 1.0),
        vel_enu_mps=(0.0, -0.0, 1e-300),
        ref_enu_m=(0.0, 0.0, 1.0),
        err_enu_m=(0.1, 0.2, 0.0),
        err_norm_m=0.223606797749979,
        euler_rad=(5e-324, 1e308, -2.5),
        euler_cmd_rad=(0.0, 0.0, 0.5),
        u1_n=14.715,
        u2_nm=(1.0 / 3.0, 0.0, 0.0),
        mass_hat_kg=1.5,
        d_hat_f_n=(0.0, 0.0, 0.1),
        sigma1=None,
        sigma2=None,
        motor_cmd=(0.5, 0.5, 0.5, 0.5),
        armed=True,
        mode="offboard",
        state_source="estimate",
    )
    return Telemetry(**(fields | changes))


ROWS: list[tuple[Any, ...]] = [
    (*schema.flatten(_telemetry(0)), "plain", 0.1),
    (
        *schema.flatten(_telemetry(1, mass_hat_kg=None, d_hat_f_n=None, motor_cmd=(0.25,))),
        'comma, "quote"',
        None,
    ),
    (
        *schema.flatten(_telemetry(2, armed=False, mode="hold", state_source="truth")),
        "two\nlines\r\n",
        1e-300,
    ),
    (*schema.flatten(_telemetry(3, sigma1=(1.0, 2.0, 3.0), motor_cmd=())), "ünïcödé → ✓", -0.0),
    (*schema.flatten(_telemetry(2**40, vehicle=255, run_id=2**31 - 1)), "", math.inf),
]


def _expected_column(index: int, rows: list[tuple[Any, ...]]) -> list[Any]:
    return [row[index] for row in rows]


def _assert_column_equal(got: np.ndarray, want: list[Any], column: str) -> None:
    """Exactly equal: floats by repr (so -0.0 and the last bit count, NaN equals NaN)."""
    assert len(got) == len(want), column
    if got.dtype.kind == "f":
        want_text = [repr(math.nan if w is None else float(w)) for w in want]
        assert [repr(float(g)) for g in got] == want_text, column
    elif got.dtype.kind == "i":
        assert got.tolist() == [int(w) for w in want], column
    else:
        assert got.dtype.kind == "O" and all(type(v) is str for v in got), column
        assert got.tolist() == ["" if w is None else w for w in want], column


def _write(path: Path, rows: list[tuple[Any, ...]], **options: Any) -> list[int]:
    """Write a recording; return the file size after the header and after each row (flush_every=1)."""
    ends = []
    with CsvRecordingWriter(path, COLUMNS, metadata=METADATA, flush_every=1, **options) as writer:
        ends.append(path.stat().st_size)
        for row in rows:
            writer.write_row(row)
            ends.append(path.stat().st_size)
    return ends


def test_recording_reads_back_exactly_with_typed_columns(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    _write(path, ROWS)
    text = path.read_text(encoding="utf-8")
    assert text.startswith('# quav.recording/1\n# run_id: 7\n# scenario: "hover, then gusts"\n')
    recording = read_csv_recording(path)
    assert recording.metadata == METADATA
    assert recording.columns == COLUMNS
    assert len(recording) == len(ROWS)
    for index, column in enumerate(COLUMNS):
        _assert_column_equal(recording.data[column], _expected_column(index, ROWS), column)
    dtypes = {column: recording.data[column].dtype.kind for column in COLUMNS}
    assert {dtypes[c] for c in ("vehicle", "run_id", "seq", "t_us", "armed")} == {"i"}
    assert recording.data["seq"].dtype == np.int64
    assert {dtypes[c] for c in ("t_s", "pos_enu_m_0", "sigma1_0", "motor_cmd_3", "mass_hat_kg", "gain")} == {
        "f"
    }
    assert {dtypes[c] for c in ("mode", "state_source", "note")} == {"O"}
    assert recording.data["armed"].tolist() == [1, 1, 0, 1, 1]


def test_every_truncation_reads_a_prefix_of_the_rows(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    ends = _write(path, ROWS)
    data = path.read_bytes()
    header_end = ends[0]
    metadata_ends = [i + 1 for i, byte in enumerate(data[:header_end]) if byte == ord("\n")][1:-1]
    cut_path = tmp_path / "cut.csv"
    for cut in range(len(data) + 1):
        cut_path.write_bytes(data[:cut])
        recording = read_csv_recording(cut_path)
        complete_rows = sum(end <= cut for end in ends[1:])
        assert len(recording) == complete_rows, cut
        expected_metadata = dict(list(METADATA.items())[: sum(end <= cut for end in metadata_ends)])
        assert recording.metadata == expected_metadata, cut
        if cut < header_end:
            assert recording.columns == () and recording.data == {}, cut
            continue
        assert recording.columns == COLUMNS, cut
        for index, column in enumerate(COLUMNS):
            _assert_column_equal(
                recording.data[column], _expected_column(index, ROWS[:complete_rows]), column
            )


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.text(), st.floats(allow_nan=False) | st.none()), min_size=1, max_size=5))
@example([("\x00", 1.0)])  # numpy's str dtype drops trailing NULs: found by this test in CI
def test_any_strings_and_floats_round_trip(rows: list[tuple[str, float | None]]) -> None:
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / "strings.csv"
        with CsvRecordingWriter(path, ("message", "x"), metadata={}) as writer:  # message: a str column
            for row in rows:
                writer.write_row(row)
        recording = read_csv_recording(path)
    assert recording.data["message"].tolist() == [text for text, _ in rows]
    _assert_column_equal(recording.data["x"], [x for _, x in rows], "x")


def test_records_round_trip_through_a_recording(tmp_path: Path) -> None:
    records = [_telemetry(seq) for seq in range(3)] + [_telemetry(3, mass_hat_kg=None, motor_cmd=(0.1, 0.2))]
    path = tmp_path / "telemetry.csv"
    with CsvRecordingWriter(path, schema.columns(Telemetry), metadata={}) as writer:
        for record in records:
            writer.write_row(schema.flatten(record))
    recording = read_csv_recording(path)
    back = [
        schema.unflatten(Telemetry, [recording.data[column][i] for column in recording.columns])
        for i in range(len(recording))
    ]
    assert back == records


def test_schema_columns_are_typed_for_every_record_type(tmp_path: Path) -> None:
    columns = (
        *schema.columns(schema.Alert),
        "true_mass_kg",
        "true_vehicle",
        "err_norm_pred_m_0",
        "dt_s",
    )
    path = tmp_path / "alerts.csv"
    with CsvRecordingWriter(path, columns, metadata={}) as writer:
        writer.write_row([1, 0, 0.02, 20_000, "warning", 0.6, 0.5, 1.0, "12", 1.5, 1, 0.25, 0.02])
    data = read_csv_recording(path).data
    assert data["message"].dtype.kind == "O" and data["message"].tolist() == ["12"]  # a str column stays str
    assert data["level"].tolist() == ["warning"]
    assert data["t_us"].dtype == np.int64 and data["true_vehicle"].dtype == np.int64
    assert data["true_mass_kg"].dtype == data["err_norm_pred_m_0"].dtype == data["dt_s"].dtype == np.float64


def test_integer_column_with_empty_cells_reads_as_float_with_nan(tmp_path: Path) -> None:
    path = tmp_path / "joined.csv"
    with CsvRecordingWriter(path, ("t_us", "seq", "true_mass_kg"), metadata={}) as writer:
        writer.write_row([0, 0, 1.5])
        writer.write_row([20_000, None, 1.5])  # a truth-only row: no telemetry sequence number
    data = read_csv_recording(path).data
    assert data["t_us"].dtype == np.int64
    assert data["seq"].dtype == np.float64 and data["seq"][0] == 0.0 and math.isnan(data["seq"][1])


def test_rows_are_flushed_every_flush_every_rows(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    with CsvRecordingWriter(path, COLUMNS, metadata=METADATA, flush_every=3) as writer:
        seen = read_csv_recording(path)
        assert seen.columns == COLUMNS and len(seen) == 0  # the header is flushed at once
        writer.write_row(ROWS[0])
        writer.write_row(ROWS[1])
        assert len(read_csv_recording(path)) == 0
        writer.write_row(ROWS[2])
        assert len(read_csv_recording(path)) == 3
        writer.write_row(ROWS[3])
        assert len(read_csv_recording(path)) == 3
    assert len(read_csv_recording(path)) == 4


def test_a_killed_writer_loses_only_the_unflushed_rows(tmp_path: Path) -> None:
    path = tmp_path / "killed.csv"
    child = textwrap.dedent(
        f"""
        import sys, time
        from quav_sitl.contracts.recording import CsvRecordingWriter
        writer = CsvRecordingWriter({str(path)!r}, ("seq", "x"), metadata={{}}, flush_every=10)
        for seq in range(35):
            writer.write_row((seq, seq / 10))
        print("written", flush=True)
        time.sleep(60)
        """
    )
    process = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None
        assert process.stdout.readline() == "written\n"
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10)
    finally:
        process.kill()
    recording = read_csv_recording(path)
    assert 30 <= len(recording) <= 35
    assert recording.data["seq"].tolist() == list(range(len(recording)))
    assert recording.data["x"].tolist() == [seq / 10 for seq in range(len(recording))]


def test_existing_files_are_not_clobbered_and_append_continues(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    _write(path, ROWS[:2])
    before = path.read_bytes()
    with pytest.raises(FileExistsError):
        CsvRecordingWriter(path, COLUMNS, metadata=METADATA)
    assert path.read_bytes() == before
    path.write_bytes(before + b"1,7,99,0.5")  # a partial row left by a killed writer
    with CsvRecordingWriter(path, COLUMNS, metadata=METADATA, append=True) as writer:
        writer.write_row(ROWS[2])
    recording = read_csv_recording(path)
    assert len(recording) == 3 and recording.data["seq"].tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match="cannot append: the file's columns differ from the writer's"):
        CsvRecordingWriter(path, COLUMNS[:-1], metadata=METADATA, append=True)
    with pytest.raises(ValueError, match=r"cannot append: metadata differs in run_id, scenario$"):
        CsvRecordingWriter(path, COLUMNS, metadata=METADATA | {"run_id": 8, "scenario": "x"}, append=True)
    fresh = tmp_path / "fresh.csv"
    with CsvRecordingWriter(fresh, ("a",), metadata={}, append=True) as writer:  # append creates
        writer.write_row([None])
        writer.write_row([""])
    column = read_csv_recording(fresh).data["a"]
    assert column.dtype == np.float64 and len(column) == 2 and np.isnan(column).all()


def test_writer_rejects_bad_rows_columns_and_metadata(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    with CsvRecordingWriter(path, ("a", "b"), metadata={}) as writer:
        with pytest.raises(ValueError) as caught:
            writer.write_row([1])
        assert str(caught.value) == f"{path}: row has 1 values, expected 2 (one per column)"
        with pytest.raises(TypeError) as type_error:
            writer.write_row([1, [2]])
        assert str(type_error.value) == f"{path}: column 'b': a recording cannot hold a value of type list"
        writer.write_row([np.float64(0.1), np.int64(3)])
    assert read_csv_recording(path).data["a"].tolist() == [0.1]  # the bad rows wrote nothing
    with pytest.raises(ValueError, match="the recording is closed"):
        writer.write_row([1, 2])
    with pytest.raises(ValueError, match=r"column name 'a b' must match"):
        CsvRecordingWriter(tmp_path / "x.csv", ("a b",), metadata={})
    with pytest.raises(ValueError, match="duplicate column names: a"):
        CsvRecordingWriter(tmp_path / "x.csv", ("a", "b", "a"), metadata={})
    with pytest.raises(ValueError, match="metadata 'x' is not JSON-serialisable"):
        CsvRecordingWriter(tmp_path / "x.csv", ("a",), metadata={"x": math.nan})
    with pytest.raises(ValueError, match="metadata key 'bad key' must match"):
        CsvRecordingWriter(tmp_path / "x.csv", ("a",), metadata={"bad key": 1})
    with pytest.raises(ValueError, match="flush_every must be an integer >= 1, got 0"):
        CsvRecordingWriter(tmp_path / "x.csv", ("a",), metadata={}, flush_every=0)
    assert not (tmp_path / "x.csv").exists()  # validated before the file is created


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("# quav.recording/1\na,b,c\n1,2,3\n4,5\n6,7,8\n", "line 4: expected 3 fields, got 2"),
        ("# quav.recording/1\na,b,c\n1,2,3\n\n", "line 4: expected 3 fields, got 0"),
        ("# quav.recording/1\na,t_s\n1,2\n3,x\n", "line 4: column 't_s' must be a number, got 'x'"),
        ("# quav.recording/1\nvehicle\n1\n1.5\n", "line 4: column 'vehicle' must be an integer, got '1.5'"),
        ("# quav.recording/1\n# k: {\na\n", "line 2: metadata 'k' is not a JSON value"),
        ("# quav.recording/1\n# just a comment\na\n", "line 2: not a '# key: <JSON value>' metadata line"),
        ("# quav.recording/1\n# k: 1\n# k: 2\na\n", "line 3: duplicate metadata key 'k'"),
        ("# quav.recording/1\na,a\n", "line 2: column names must be nonempty and unique"),
        ("a,b\n1,2\n", "line 1: not a quav recording (expected '# quav.recording/1', got 'a,b')"),
    ],
)
def test_malformed_complete_files_raise_with_file_and_line(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError) as caught:
        read_csv_recording(path)
    assert str(caught.value) == f"{path}: {message}"


# ---------------------------------------------------------------------------------------------------------
# NPZ run files


def _arrays() -> dict[str, np.ndarray]:
    return {
        "t_s": np.arange(5) * 0.02,
        "seq": np.arange(5, dtype=np.int64),
        "armed": np.array([True, False, True, True, False]),
        "mode": np.array(["hold", "offboard", "", "ü", "x"]),
        "pos_enu_m": np.random.default_rng(0).normal(size=(5, 3)),
        "file": np.zeros(2),  # np.savez would take this name for its own argument
    }


def test_npz_round_trips_arrays_and_metadata(tmp_path: Path) -> None:
    path = tmp_path / "run.npz"
    write_npz_atomic(path, _arrays(), {"run_id": 7, "scenario": "hover", "gains": [0.1, 2]})
    arrays, metadata = read_npz(path)
    assert metadata == {"run_id": 7, "scenario": "hover", "gains": [0.1, 2]}
    assert arrays.keys() == _arrays().keys()
    for key, value in _arrays().items():
        assert arrays[key].dtype == value.dtype and np.array_equal(arrays[key], value), key
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.npz"]
    write_npz_atomic(path, {"x": np.ones(1)}, {})  # replaces the old file
    assert read_npz(path)[0].keys() == {"x"}


def test_npz_failing_mid_write_leaves_no_file_and_the_old_file_untouched(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "run.npz"
    real_write_array = np.lib.format.write_array
    calls = []

    def write_then_fail(fp: Any, array: np.ndarray, **kwargs: Any) -> None:
        calls.append(array.shape)
        if len(calls) == 3:
            fp.write(b"\x93NUMPY partial")
            raise RuntimeError("disk on fire")
        real_write_array(fp, array, **kwargs)

    monkeypatch.setattr(np.lib.format, "write_array", write_then_fail)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_npz_atomic(path, _arrays(), {"run_id": 1})
    assert len(calls) == 3
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()

    write_npz_atomic(path, {"x": np.arange(3)}, {"run_id": 1})
    before = path.read_bytes()
    monkeypatch.setattr(np.lib.format, "write_array", write_then_fail)
    calls.clear()
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_npz_atomic(path, _arrays(), {"run_id": 2})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.npz"]
    assert path.read_bytes() == before


def test_npz_writer_refuses_what_it_cannot_store_without_writing(tmp_path: Path) -> None:
    path = tmp_path / "run.npz"
    with pytest.raises(ValueError, match="array 'x' has dtype object; run files hold no Python objects"):
        write_npz_atomic(path, {"x": np.array([{}, 1], dtype=object)}, {})
    with pytest.raises(ValueError, match="array name '__metadata__' must be"):
        write_npz_atomic(path, {"__metadata__": np.ones(1)}, {})
    with pytest.raises(ValueError, match="metadata is not JSON-serialisable"):
        write_npz_atomic(path, {"x": np.ones(1)}, {"when": object()})
    assert list(tmp_path.iterdir()) == []


def test_read_npz_never_unpickles(tmp_path: Path) -> None:
    path = tmp_path / "evil.npz"
    np.savez(path, __metadata__=np.array("{}"), x=np.array([print, 1], dtype=object))  # pickled inside
    with pytest.raises(ValueError, match="array 'x' cannot be read without unpickling"):
        read_npz(path)
    pickled = tmp_path / "pickle.npz"
    pickled.write_bytes(b"\x80\x04\x95" + b"\x00" * 20)
    with pytest.raises(ValueError, match="pickle"):
        read_npz(pickled)
    plain = tmp_path / "plain.npz"
    np.savez(plain, x=np.ones(2))
    with pytest.raises(ValueError, match="no '__metadata__' JSON string; not a quav run file"):
        read_npz(plain)


def test_npz_writer_killed_mid_write_leaves_no_final_file(tmp_path: Path) -> None:
    path = tmp_path / "big.npz"
    child = textwrap.dedent(
        f"""
        import numpy as np
        from quav_sitl.contracts.recording import write_npz_atomic
        arrays = {{f"a{{i}}": np.full(2_500_000, float(i)) for i in range(10)}}  # 200 MB
        write_npz_atomic({str(path)!r}, arrays, {{"run_id": 1}})
        """
    )
    process = subprocess.Popen([sys.executable, "-c", child])
    temporary = tmp_path / f".big.npz.tmp-{process.pid}"
    try:
        deadline = time.monotonic() + 60
        while max(_size(temporary), _size(path)) < 20_000_000 and process.poll() is None:  # mid-write
            assert time.monotonic() < deadline, "the writer never wrote its temporary file"
            time.sleep(0.001)
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10)
    finally:
        process.kill()
    if path.exists():  # the write won the race: the final file must then be complete
        arrays, metadata = read_npz(path)
        assert metadata == {"run_id": 1} and len(arrays) == 10 and arrays["a9"][-1] == 9.0
    else:
        assert process.returncode == -signal.SIGKILL
        assert temporary.exists()  # killed mid-write: only the temporary name holds the partial file
    temporary.unlink(missing_ok=True)


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return 0
