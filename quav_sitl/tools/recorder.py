"""`quav record`: live zenoh telemetry and truth to CSV recordings (docs/design.md §7).

One file per vehicle and run, ``<out_dir>/v<vehicle>-run<run_id>.csv``, in the shared column schema:
the telemetry columns, then the truth columns prefixed ``true_`` (the join keys vehicle, run_id,
t_s and t_us are shared). A row joins the telemetry and truth samples of the same ``t_us``. The two
arrive on separate topics, so rows wait in a short buffer for their partner; a row whose partner has
not come within ``join_window`` later samples is written with that side empty (as when only the
controller or only the plant is running). Rows are written in time order, each ``t_us`` once, and
flushed every ``flush_every`` rows; after a crash the file reads back up to the last flush.

Late samples. A file is append-only, so a sample whose ``t_us`` is at or before the run's last written
row cannot go into it without breaking the time order. Such a sample is not lost: it is written, as a
row of its side alone and in arrival order, to the run's late file ``v<vehicle>-run<run_id>.late.csv``
(same columns, the run's metadata plus ``late: true``; created only when needed). It is counted by kind
in `RecordingJoiner.late`, the first of each kind is logged as a warning, and `main` reports the counts
at exit. The kinds:

- ``late partner``: its row was written without it because the other topic ran more than
  ``join_window`` samples ahead. A longer window avoids it: ``--set join_window=N`` (or ``join_window``
  in the ``--config`` TOML; there is no ``--join-window`` flag), at the cost of rows waiting longer.
- ``duplicate t_us``: the run has a sample of this side at this ``t_us`` already, waiting or written;
  the first one stays in the run's file (a duplicate never overwrites it).
- ``t_us at or before the last written row``: neither of the above as far as the run remembers (the
  sides of its last `REMEMBERED_ROWS` rows, or of its last ``join_window`` rows while its files are
  closed): a clock that went back, or a partner later than that memory.

Open files. At most ``max_open_files`` (`MAX_OPEN_FILES`, 32; ``--set max_open_files=N``) writers are
open at once, a run's file and its late file counting one each, so a flood of run_ids (a plant restarted
many times, or schema-valid junk) cannot exhaust file handles. Opening one more closes the least
recently used run's files, after writing its waiting rows (with a side empty: a partner that comes after
them is a late partner). When that run's samples come back, its files are reopened to append: the
metadata and header are not repeated, and the row counts `RecordingJoiner.close` returns are totals over
every opening. The cap should exceed the number of runs recording at once, or their rows are written
before their partners come.

Runs remembered. The joiner remembers at most ``max_runs`` (`MAX_RUNS`, 1024) runs (their row counts and
the memory that tells a late partner); beyond that the least recently used run whose files are closed is
forgotten, and counted in `RecordingJoiner.forgotten_runs`. Its file is whole; should its samples come
again, it continues in a numbered file, as after a restart (below).

A restarted recorder. A file left by an earlier `quav record` (the same run, recorded before a restart
of the recorder during the flight) is neither clobbered nor appended to: the run continues in the first
free ``v<vehicle>-run<run_id>.<n>.csv`` (n = 2, 3, …; its late file ``….<n>.late.csv``), with a warning.

The joining (`RecordingJoiner`) is separate from the zenoh I/O (`main`), so it is tested on its own.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from quav_sitl.contracts import schema
from quav_sitl.contracts.config import InvalidValue
from quav_sitl.contracts.recording import CsvRecordingWriter
from quav_sitl.tools.options import build_config
from quav_sitl.tools.zenoh_io import ZenohOptions

_JOIN_KEYS = ("vehicle", "run_id", "t_s", "t_us")
_TRUTH_COLUMNS = schema.columns(schema.Truth, prefix="true_")
_TRUTH_KEEP = tuple(i for i, c in enumerate(_TRUTH_COLUMNS) if c.removeprefix("true_") not in _JOIN_KEYS)
TELEMETRY_COLUMNS = schema.columns(schema.Telemetry)
COLUMNS = TELEMETRY_COLUMNS + tuple(_TRUTH_COLUMNS[i] for i in _TRUTH_KEEP)
_T_US = TELEMETRY_COLUMNS.index("t_us")

MAX_OPEN_FILES = 32  # CSV writers open at once, at most: a run's file and its late file count one each
MAX_RUNS = 1024  # runs remembered (row counts, late-partner memory); the least recently used is forgotten
REMEMBERED_ROWS = 1024  # per open run: the sides of its last rows written, to tell a late partner apart
LATE_PARTNER = "late partner"
DUPLICATE_T_US = "duplicate t_us"
EARLIER_T_US = "t_us at or before the last written row"


@dataclass(frozen=True)
class RecordConfig:
    out_dir: str = "recordings"
    vehicles: tuple[int, ...] = ()  # empty: every vehicle
    duration_s: float | None = None  # stop after the first sample at or past this sim time
    max_samples: int | None = None  # stop after this many accepted samples
    idle_timeout_s: float | None = None  # stop when nothing arrives for this long (wall time)
    max_runtime_s: float | None = None  # stop after this long in all (wall time)
    flush_every: int = 200
    join_window: int = 50
    max_open_files: int = MAX_OPEN_FILES
    max_runs: int = MAX_RUNS
    log_level: str = "INFO"
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)

    def __post_init__(self) -> None:
        for i, v in enumerate(self.vehicles):
            if v < 1:
                raise InvalidValue(f"vehicles[{i}]", f"must be >= 1, got {v}")
        for name in ("flush_every", "join_window"):
            if getattr(self, name) < 1:
                raise InvalidValue(name, f"must be >= 1, got {getattr(self, name)}")
        for name in ("max_open_files", "max_runs"):
            if (value := getattr(self, name)) < 2:
                raise InvalidValue(name, f"must be >= 2 (a run's file and its late file), got {value}")


def joined_row(telemetry: schema.Telemetry | None, truth: schema.Truth | None) -> list[Any]:
    """One row of `COLUMNS` from a telemetry and a truth sample of the same ``t_us`` (either may be None).

    The one row builder of the shared format: `quav record` and `quav dataset` both write through it.
    """
    if telemetry is not None:
        left = list(schema.flatten(telemetry))
    else:
        assert truth is not None
        left = [None] * len(TELEMETRY_COLUMNS)
        for key in _JOIN_KEYS:
            left[TELEMETRY_COLUMNS.index(key)] = getattr(truth, key)
    if truth is None:
        return left + [None] * len(_TRUTH_KEEP)
    cells = schema.flatten(truth)
    return left + [cells[i] for i in _TRUTH_KEEP]


class _RunFile:
    """One vehicle's run: its file, its late file, and the rows waiting for their partner, keyed by t_us.

    Its writers may be closed (`close`, to stay within the open-file cap) and reopen to append on its
    next sample; `rows`, `late_rows` and `last_t_us` are kept across that. ``make_room`` is called
    before each writer opens.
    """

    def __init__(
        self,
        key: tuple[int, int],
        paths: tuple[Path, Path],
        metadata: dict[str, Any],
        *,
        join_window: int,
        flush_every: int,
        make_room: Callable[[], None],
    ) -> None:
        self.key = key
        self.path, self.late_path = paths
        self.metadata = metadata
        self.join_window = join_window
        self.flush_every = flush_every
        self.make_room = make_room
        self.writer: CsvRecordingWriter | None = None
        self.late_writer: CsvRecordingWriter | None = None
        self.created: set[Path] = set()  # the files this run has written: a reopening appends to them
        self.pending: dict[int, list[Any]] = {}  # t_us -> [telemetry, truth]; every t_us > last_t_us
        self.written: dict[int, list[bool]] = {}  # t_us -> sides present, of the last rows written
        self.last_t_us: int | None = None
        self.rows = 0
        self.late_rows = 0

    @property
    def open_writers(self) -> int:
        return (self.writer is not None) + (self.late_writer is not None)

    def add(self, record: schema.Telemetry | schema.Truth) -> str | None:
        """Take a sample; returns None, or the kind of a late sample (written to the late file)."""
        side = 0 if isinstance(record, schema.Telemetry) else 1
        kind = self._lateness(record.t_us, side)
        if kind is not None:
            self._write_late(record, side)
            return kind
        if self.writer is None:
            self.writer = self._open(self.path, self.metadata)
        self.pending.setdefault(record.t_us, [None, None])[side] = record
        self._emit(final=False)
        return None

    def _lateness(self, t_us: int, side: int) -> str | None:
        slot = self.pending.get(t_us)
        if slot is not None:
            return DUPLICATE_T_US if slot[side] is not None else None
        if self.last_t_us is None or t_us > self.last_t_us:
            return None
        sides = self.written.get(t_us)
        if sides is None:
            return EARLIER_T_US
        return DUPLICATE_T_US if sides[side] else LATE_PARTNER

    def _write_late(self, record: schema.Telemetry | schema.Truth, side: int) -> None:
        if self.late_writer is None:
            metadata = {**self.metadata, "late": True}
            self.late_writer = self._open(self.late_path, metadata)
        row = joined_row(record, None) if isinstance(record, schema.Telemetry) else joined_row(None, record)
        self.late_writer.write_row(row)
        self.late_rows += 1
        sides = self.written.get(record.t_us)
        if sides is not None:
            sides[side] = True  # the next one of this side is a duplicate

    def _open(self, path: Path, metadata: dict[str, Any]) -> CsvRecordingWriter:
        """A writer for `path`: appending if this run created it, else creating it (never clobbering)."""
        reopen = path in self.created
        self.make_room()
        writer = CsvRecordingWriter(
            path, COLUMNS, metadata=metadata, flush_every=self.flush_every, append=reopen
        )
        self.created.add(path)
        how = "appending" if reopen else "recording"
        logging.getLogger("quav.record").info("%s vehicle %d run %d to %s", how, *self.key, path)
        return writer

    def _emit(self, *, final: bool) -> None:
        while self.pending:
            oldest = min(self.pending)
            telemetry, truth = self.pending[oldest]
            complete = telemetry is not None and truth is not None
            if not (complete or final or len(self.pending) > self.join_window):
                return
            del self.pending[oldest]
            assert self.writer is not None  # open while rows wait
            self.writer.write_row(joined_row(telemetry, truth))
            self.rows += 1
            self.last_t_us = oldest
            self.written[oldest] = [telemetry is not None, truth is not None]
            if len(self.written) > REMEMBERED_ROWS:
                del self.written[next(iter(self.written))]  # the oldest: rows are written in time order

    def close(self) -> None:
        """Write every waiting row and close the writers; the run reopens on its next sample."""
        self._emit(final=True)
        for writer in (self.writer, self.late_writer):
            if writer is not None:
                writer.close()
        self.writer = self.late_writer = None
        # a closed run remembers only as many rows as the close may just have written without a partner
        self.written = dict(list(self.written.items())[-self.join_window :])


def _late_message(kind: str, record: schema.Telemetry | schema.Truth, run: _RunFile) -> str:
    if kind == LATE_PARTNER:
        why = "its row was written without it; a longer join window, e.g. --set join_window=200, avoids this"
    elif kind == DUPLICATE_T_US:
        side = "telemetry" if isinstance(record, schema.Telemetry) else "truth"
        why = f"the run has a {side} sample at this t_us already"
    else:
        why = f"the run's rows are written up to t_us {run.last_t_us}"
    return (
        f"vehicle {record.vehicle} run {record.run_id}: a {kind} at t_us {record.t_us} ({why}): kept in"
        f" {run.late_path.name} (further samples of this kind are only counted)"
    )


class RecordingJoiner:
    """Routes decoded telemetry and truth records into one CSV file per (vehicle, run_id).

    `runs` holds every run seen (its row counts), `late` the late samples by kind; at most
    ``max_open_files`` writers are open at once (see the module docstring).
    """

    def __init__(
        self,
        out_dir: Path,
        *,
        flush_every: int = 200,
        join_window: int = 50,
        max_open_files: int = MAX_OPEN_FILES,
        max_runs: int = MAX_RUNS,
        source: str = "",
    ) -> None:
        if max_open_files < 2:
            raise ValueError(
                f"max_open_files must be >= 2 (a run's file and its late file), got {max_open_files}"
            )
        self.out_dir = out_dir
        self.flush_every = flush_every
        self.join_window = join_window
        self.max_open_files = max_open_files
        self.max_runs = max(max_runs, max_open_files)
        self.source = source
        self.runs: dict[tuple[int, int], _RunFile] = {}  # least recently used first
        self.forgotten_runs = 0  # runs dropped from `runs` (their files are closed and whole)
        self.forgotten_rows = 0
        self.late: Counter[str] = Counter()
        self._used: dict[tuple[int, int], _RunFile] = {}  # runs that may have a writer open, LRU first

    def path_for(self, vehicle: int, run_id: int) -> Path:
        """The run's file: ``v<vehicle>-run<run_id>.csv``, or the numbered name it took (`_free_paths`)."""
        run = self.runs.get((vehicle, run_id))
        return run.path if run is not None else self.out_dir / f"v{vehicle}-run{run_id}.csv"

    def late_path_for(self, vehicle: int, run_id: int) -> Path:
        run = self.runs.get((vehicle, run_id))
        return run.late_path if run is not None else self.out_dir / f"v{vehicle}-run{run_id}.late.csv"

    def _free_paths(self, vehicle: int, run_id: int) -> tuple[Path, Path]:
        """The run's file and late file: the plain names, or, when an earlier `quav record` left either
        (a recorder restarted during a flight), the first free ``v<V>-run<R>.<n>.csv`` / ``….<n>.late.csv``
        with n = 2, 3, …: a file is never clobbered, and never appended to from another session."""
        stem = self.out_dir / f"v{vehicle}-run{run_id}"
        n = 1
        while True:
            base = stem if n == 1 else stem.with_name(f"{stem.name}.{n}")
            paths = (base.with_name(base.name + ".csv"), base.with_name(base.name + ".late.csv"))
            if not any(path.exists() for path in paths):
                return paths
            n += 1

    @property
    def open_files(self) -> int:
        """The writers open now."""
        return sum(run.open_writers for run in self._used.values())

    def add(self, record: schema.Telemetry | schema.Truth) -> str | None:
        """Take a sample; returns None, or the kind of a late sample (see the module docstring)."""
        key = (record.vehicle, record.run_id)
        run = self.runs.get(key)
        if run is None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            metadata = {"vehicle": record.vehicle, "run_id": record.run_id, "writer": "quav record"}
            if self.source:
                metadata["source"] = self.source
            paths = self._free_paths(*key)
            if paths[0].name != f"v{key[0]}-run{key[1]}.csv":
                logging.getLogger("quav.record").warning(
                    "vehicle %d run %d: %s exists (an earlier quav record): continuing in %s",
                    *key, self.path_for(*key).name, paths[0].name,
                )  # fmt: skip
            run = self.runs[key] = _RunFile(
                key,
                paths,
                metadata,
                join_window=self.join_window,
                flush_every=self.flush_every,
                make_room=partial(self._make_room, key),
            )
        self.runs[key] = self.runs.pop(key)  # the most recently used
        self._used.pop(key, None)
        self._used[key] = run
        if len(self.runs) > self.max_runs:
            self._forget_one()
        kind = run.add(record)
        if kind is not None:
            self.late[kind] += 1
            if self.late[kind] == 1:  # once per kind: no log floods
                logging.getLogger("quav.record").warning("%s", _late_message(kind, record, run))
        return kind

    def _make_room(self, key: tuple[int, int]) -> None:
        """Close the least recently used runs (other than `key`) until one more writer fits the cap."""
        while self.open_files >= self.max_open_files:
            oldest = next(k for k in self._used if k != key)  # `key` holds at most one: the cap is >= 2
            self._used.pop(oldest).close()

    def _forget_one(self) -> None:
        """Drop the least recently used run whose files are closed (a flood of run_ids must not grow
        memory without bound); should its samples come again, it continues in a numbered file."""
        key = next((k for k in self.runs if k not in self._used), None)
        if key is None:
            return  # every remembered run has a writer open: the open-file cap bounds them
        run = self.runs.pop(key)
        self.forgotten_runs += 1
        self.forgotten_rows += run.rows

    def close(self) -> dict[tuple[int, int], int]:
        """Write every waiting row and close the files; returns the row count per (vehicle, run_id) of
        the runs still remembered (`forgotten_runs` and `forgotten_rows` count the others)."""
        for run in self._used.values():
            run.close()
        self._used.clear()
        return {key: run.rows for key, run in self.runs.items()}


def decode_sample(key: str, payload: bytes) -> schema.Telemetry | schema.Truth:
    """The record of a sample on ``quav/{v}/telemetry`` or ``quav/{v}/truth``: that key's schema, for
    that vehicle, and one the recording columns can hold; raises `schema.SchemaError` (whose `kind`
    counts it) otherwise."""
    from quav_sitl.tools import zenoh_io

    expected = schema.Truth if key.endswith("/truth") else schema.Telemetry
    record = schema.decode(payload, expected)
    if zenoh_io.vehicle_from_key(key) != record.vehicle:
        raise schema.SchemaError(
            f"payload vehicle {record.vehicle} on key {key}", kind="payload vehicle differs from the key's"
        )
    try:
        schema.flatten(record)  # e.g. a hexarotor's 6 motor commands: the columns hold 4
    except ValueError as exc:
        raise schema.SchemaError(f"{record.SCHEMA}: not recordable: {exc}", kind="not recordable") from None
    return record


def main(config: RecordConfig, *, stop: Any = None) -> int:
    """Record until SIGINT/SIGTERM, ``stop`` (a threading.Event) or one of the config's bounds."""
    from quav_sitl.tools import zenoh_io
    from quav_sitl.tools.process import setup_logging, stop_on_signals

    log = setup_logging(config.log_level, name="quav.record")
    joiner = RecordingJoiner(
        Path(config.out_dir),
        flush_every=config.flush_every,
        join_window=config.join_window,
        max_open_files=config.max_open_files,
        max_runs=config.max_runs,
        source=",".join(config.zenoh.connect),
    )
    rejected: Counter[str] = Counter()
    accepted = 0
    start = last = time.monotonic()
    with stop_on_signals(stop) as stopping, zenoh_io.open_session(config.zenoh) as session:
        subscriber = zenoh_io.declare_subscriber_channels(session, ["quav/*/telemetry", "quav/*/truth"])
        log.info("recording quav/*/telemetry and quav/*/truth into %s", config.out_dir)
        while not stopping.is_set():
            now = time.monotonic()
            if config.idle_timeout_s is not None and now - last > config.idle_timeout_s:
                log.info("no sample for %.1f s: stopping", config.idle_timeout_s)
                break
            if config.max_runtime_s is not None and now - start > config.max_runtime_s:
                break
            sample = subscriber.recv(timeout_s=0.05)  # blocks: wakes the moment a sample arrives
            if sample is None:
                continue
            last = now
            try:
                record = decode_sample(str(sample.key_expr), sample.payload.to_bytes())
            except schema.SchemaError as exc:
                kind = exc.kind  # a fixed set: a flood of distinct bad values is still one kind each
                rejected[kind] += 1
                if rejected[kind] == 1:  # once per kind: no log floods
                    log.warning("rejected a sample (further ones of this kind are only counted): %s", exc)
                continue
            if config.vehicles and record.vehicle not in config.vehicles:
                continue
            joiner.add(record)
            accepted += 1
            if config.max_samples is not None and accepted >= config.max_samples:
                break
            if config.duration_s is not None and record.t_s >= config.duration_s:
                break
        subscriber.undeclare()
    counts = joiner.close()
    for (vehicle, run_id), rows in sorted(counts.items()):
        log.info("vehicle %d run %d: %d rows in %s", vehicle, run_id, rows, joiner.path_for(vehicle, run_id))
        if late_rows := joiner.runs[vehicle, run_id].late_rows:
            log.info("vehicle %d run %d: %d late samples in %s", vehicle, run_id, late_rows,
                     joiner.late_path_for(vehicle, run_id))  # fmt: skip
    if joiner.forgotten_runs:
        log.info("and %d earlier runs, %d rows, no longer tracked (MAX_RUNS %d)", joiner.forgotten_runs,
                 joiner.forgotten_rows, joiner.max_runs)  # fmt: skip
    if rejected:
        log.info("rejected samples: %s", dict(rejected))
    if joiner.late:
        log.info("late samples (kept in the .late.csv files): %s", dict(joiner.late))
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sup = argparse.SUPPRESS
    parser.add_argument(
        "--out-dir", dest="out_dir", metavar="DIR", default=sup, help="where to write the recordings"
    )
    parser.add_argument(
        "--vehicle",
        dest="vehicles",
        metavar="V",
        type=int,
        action="append",
        default=sup,
        help="record only this vehicle id (repeatable; default: every vehicle)",
    )
    parser.add_argument("--max-samples", type=int, metavar="N", default=sup, help="stop after N samples")
    parser.add_argument(
        "--idle-timeout", dest="idle_timeout_s", type=float, metavar="S", default=sup,
        help="stop when no sample has arrived for S wall-clock seconds",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    return main(build_config(RecordConfig, args))
