"""`quav record`: live zenoh telemetry and truth to CSV recordings (DESIGN.md §7).

One file per vehicle and run, ``<out_dir>/v<vehicle>-run<run_id>.csv``, in the shared column schema:
the telemetry columns, then the truth columns prefixed ``true_`` (the join keys vehicle, run_id,
t_s and t_us are shared). A row joins the telemetry and truth samples of the same ``t_us``. The two
arrive on separate topics, so rows wait in a short buffer for their partner; a row whose partner has
not come within ``join_window`` later samples is written with that side empty (as when only the
controller or only the plant is running). Rows are written in time order and flushed every
``flush_every`` rows; after a crash the file reads back up to the last flush.

The joining (`RecordingJoiner`) is separate from the zenoh I/O (`main`), so it is tested on its own.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from quav_sitl import schema
from quav_sitl.config import InvalidValue
from quav_sitl.options import build_config
from quav_sitl.recording import CsvRecordingWriter
from quav_sitl.zenoh_io import ZenohOptions

_JOIN_KEYS = ("vehicle", "run_id", "t_s", "t_us")
_TRUTH_COLUMNS = schema.columns(schema.Truth, prefix="true_")
_TRUTH_KEEP = tuple(i for i, c in enumerate(_TRUTH_COLUMNS) if c.removeprefix("true_") not in _JOIN_KEYS)
TELEMETRY_COLUMNS = schema.columns(schema.Telemetry)
COLUMNS = TELEMETRY_COLUMNS + tuple(_TRUTH_COLUMNS[i] for i in _TRUTH_KEEP)
_T_US = TELEMETRY_COLUMNS.index("t_us")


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
    log_level: str = "INFO"
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)

    def __post_init__(self) -> None:
        for i, v in enumerate(self.vehicles):
            if v < 1:
                raise InvalidValue(f"vehicles[{i}]", f"must be >= 1, got {v}")
        for name in ("flush_every", "join_window"):
            if getattr(self, name) < 1:
                raise InvalidValue(name, f"must be >= 1, got {getattr(self, name)}")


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
    """One vehicle's run: its writer and the rows waiting for their partner, keyed by t_us."""

    def __init__(self, writer: CsvRecordingWriter, join_window: int) -> None:
        self.writer = writer
        self.join_window = join_window
        self.pending: dict[int, list[Any]] = {}  # t_us -> [telemetry, truth]
        self.rows = 0

    def add(self, record: schema.Telemetry | schema.Truth) -> None:
        slot = self.pending.setdefault(record.t_us, [None, None])
        slot[0 if isinstance(record, schema.Telemetry) else 1] = record
        self._emit(final=False)

    def _emit(self, *, final: bool) -> None:
        while self.pending:
            oldest = min(self.pending)
            telemetry, truth = self.pending[oldest]
            complete = telemetry is not None and truth is not None
            if not (complete or final or len(self.pending) > self.join_window):
                return
            del self.pending[oldest]
            self.writer.write_row(joined_row(telemetry, truth))
            self.rows += 1

    def close(self) -> None:
        self._emit(final=True)
        self.writer.close()


class RecordingJoiner:
    """Routes decoded telemetry and truth records into one CSV file per (vehicle, run_id)."""

    def __init__(
        self, out_dir: Path, *, flush_every: int = 200, join_window: int = 50, source: str = ""
    ) -> None:
        self.out_dir = out_dir
        self.flush_every = flush_every
        self.join_window = join_window
        self.source = source
        self.files: dict[tuple[int, int], _RunFile] = {}

    def path_for(self, vehicle: int, run_id: int) -> Path:
        return self.out_dir / f"v{vehicle}-run{run_id}.csv"

    def add(self, record: schema.Telemetry | schema.Truth) -> None:
        key = (record.vehicle, record.run_id)
        run = self.files.get(key)
        if run is None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            metadata = {"vehicle": record.vehicle, "run_id": record.run_id, "writer": "quav record"}
            if self.source:
                metadata["source"] = self.source
            writer = CsvRecordingWriter(
                self.path_for(*key), COLUMNS, metadata=metadata, flush_every=self.flush_every
            )
            run = self.files[key] = _RunFile(writer, self.join_window)
            logging.getLogger("quav.record").info("recording vehicle %d run %d to %s", *key, writer.path)
        run.add(record)

    def close(self) -> dict[tuple[int, int], int]:
        """Write every waiting row and close the files; returns the row count per (vehicle, run_id)."""
        counts = {}
        for key, run in self.files.items():
            run.close()
            counts[key] = run.rows
        return counts


def decode_sample(key: str, payload: bytes) -> schema.Telemetry | schema.Truth:
    """The record of a sample on ``quav/{v}/telemetry`` or ``quav/{v}/truth``: that key's schema, for
    that vehicle, and one the recording columns can hold; raises `schema.SchemaError` (whose `kind`
    counts it) otherwise."""
    from quav_sitl import zenoh_io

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
    from quav_sitl import zenoh_io
    from quav_sitl.process import setup_logging, stop_on_signals

    log = setup_logging(config.log_level, name="quav.record")
    joiner = RecordingJoiner(
        Path(config.out_dir),
        flush_every=config.flush_every,
        join_window=config.join_window,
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
    if rejected:
        log.info("rejected samples: %s", dict(rejected))
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sup = argparse.SUPPRESS
    parser.add_argument(
        "--out-dir", dest="out_dir", metavar="DIR", default=sup, help="where to write (recordings)"
    )
    parser.add_argument(
        "--vehicle",
        dest="vehicles",
        metavar="V",
        type=int,
        action="append",
        default=sup,
        help="record only this vehicle id (repeatable; default: all)",
    )
    parser.add_argument("--max-samples", type=int, metavar="N", default=sup, help="stop after N samples")
    parser.add_argument(
        "--idle-timeout", dest="idle_timeout_s", type=float, metavar="S", default=sup,
        help="stop when no sample has arrived for S wall-clock seconds",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    return main(build_config(RecordConfig, args))
