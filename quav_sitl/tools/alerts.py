"""`quav alerts`: print the predictor's alerts (and optionally forecasts) as JSON lines (docs/design.md §9).

It subscribes to ``quav/*/alerts`` (``quav/{V}/alerts`` with ``--vehicle V``), and with ``--forecasts``
also to ``quav/*/forecast``, and writes each payload to stdout as one compact JSON object per line,
flushed at once. A payload that is not a valid record of its key's schema (`quav_sitl.contracts.schema`: an
alert on
``alerts``, a forecast on ``forecast``, for the key's vehicle) is skipped, counted by kind, and the first
of each kind is logged to stderr; the counts are logged at exit. It exits 0 on
SIGINT/SIGTERM, after ``--max-messages N`` lines, when nothing arrived for ``--idle-timeout S``, or
after ``--duration S`` wall-clock seconds (``max_runtime_s``).
zenoh itself writes nothing to stdout unless RUST_LOG is set.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, TextIO

from quav_sitl.contracts.config import InvalidValue
from quav_sitl.tools.options import build_config
from quav_sitl.tools.zenoh_io import ZenohOptions

__all__ = ["AlertsConfig", "add_arguments", "check_payload", "format_line", "main", "run"]

_WAIT_S = 0.05


@dataclass(frozen=True)
class AlertsConfig:
    vehicle: int | None = None  # None: every vehicle
    forecasts: bool = False
    max_messages: int | None = None
    idle_timeout_s: float | None = None  # wall time without a message before stopping
    max_runtime_s: float | None = None
    log_level: str = "WARNING"
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)

    def __post_init__(self) -> None:
        if self.vehicle is not None and not 1 <= self.vehicle <= 255:
            raise InvalidValue("vehicle", f"must be 1..255, got {self.vehicle}")
        if self.max_messages is not None and self.max_messages < 1:
            raise InvalidValue("max_messages", f"must be >= 1, got {self.max_messages}")
        for name in ("idle_timeout_s", "max_runtime_s"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise InvalidValue(name, f"must be > 0, got {value}")

    def keys(self) -> list[str]:
        """The key expressions to subscribe to."""
        from quav_sitl.tools import zenoh_io

        if self.vehicle is None:
            keys = ["quav/*/alerts", "quav/*/forecast"]
        else:
            keys = [zenoh_io.alerts_key(self.vehicle), zenoh_io.forecast_key(self.vehicle)]
        return keys if self.forecasts else keys[:1]


def format_line(payload: bytes) -> str:
    """The payload re-encoded as one compact JSON line; ValueError if it is not a JSON object."""
    try:
        obj = json.loads(payload)
    except RecursionError:
        raise ValueError("payload is not valid JSON: nested too deeply") from None
    if not isinstance(obj, dict):
        raise ValueError(f"payload is not a JSON object but {type(obj).__name__}")
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


def check_payload(key: str, payload: bytes) -> str:
    """The line to print for a sample on `key`; `schema.SchemaError` (with its `kind`) if it is invalid."""
    from quav_sitl.contracts import schema
    from quav_sitl.tools import zenoh_io

    expected = schema.Forecast if key.endswith("/forecast") else schema.Alert
    record = schema.decode(payload, expected)
    if zenoh_io.vehicle_from_key(key) != record.vehicle:
        raise schema.SchemaError(
            f"payload vehicle {record.vehicle} on key {key}", kind="payload vehicle differs from the key's"
        )
    return format_line(payload)  # as sent: the producer's field order and any fields added later


def main(config: AlertsConfig, *, stop: threading.Event | None = None, out: TextIO | None = None) -> int:
    """Print until SIGINT/SIGTERM, ``stop``, or a bound in the config."""
    from quav_sitl.tools import zenoh_io
    from quav_sitl.tools.process import EXIT_DEADLINE_S, setup_logging, stop_on_signals

    out = sys.stdout if out is None else out
    log = setup_logging(config.log_level, name="quav.alerts")
    printed = 0
    skipped: Counter[str] = Counter()  # per kind (`schema.SchemaError.kind`)
    start = last = time.monotonic()
    with (
        stop_on_signals(stop, exit_deadline_s=EXIT_DEADLINE_S) as stopping,
        zenoh_io.open_session(config.zenoh) as session,
    ):
        subscriber = zenoh_io.declare_subscriber_channels(session, list(config.keys()))
        log.info("printing %s", ", ".join(config.keys()))
        while not stopping.is_set():
            now = time.monotonic()
            if config.idle_timeout_s is not None and now - last > config.idle_timeout_s:
                log.info("nothing for %g s: stopping", config.idle_timeout_s)
                break
            if config.max_runtime_s is not None and now - start > config.max_runtime_s:
                break
            first = subscriber.recv(timeout_s=0.05)  # blocks: wakes the moment a sample arrives
            if first is None:
                continue
            samples: list[Any] = [first, *subscriber.drain()]
            last = now
            for sample in samples:
                key = str(sample.key_expr)
                try:
                    line = check_payload(key, sample.payload.to_bytes())
                except ValueError as exc:  # a SchemaError, or (a valid record) a line that cannot print
                    kind = getattr(exc, "kind", "unprintable")
                    skipped[kind] += 1
                    if skipped[kind] == 1:
                        log.warning(
                            "skipped a payload on %s (further ones of this kind are counted): %s", key, exc
                        )
                    continue
                try:
                    out.write(line + "\n")
                    out.flush()
                except BrokenPipeError:
                    return 0
                printed += 1
                if config.max_messages is not None and printed >= config.max_messages:
                    stopping.set()
                    break
        subscriber.undeclare()
    log.info("printed %d messages, skipped %d %s", printed, skipped.total(), dict(skipped))
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """`quav alerts`' own options (the common ones, with ``--duration``/``--max-runtime`` in wall-clock
    seconds, are added by the dispatcher)."""
    sup = argparse.SUPPRESS
    parser.add_argument(
        "--vehicle", type=int, metavar="V", default=sup, help="only vehicle V (default: every vehicle)"
    )
    parser.add_argument(
        "--forecasts", action="store_true", default=sup, help="also print quav/*/forecast messages"
    )
    parser.add_argument("--max-messages", type=int, metavar="N", default=sup, help="stop after N lines")
    parser.add_argument(
        "--idle-timeout", dest="idle_timeout_s", type=float, metavar="S", default=sup,
        help="stop when nothing has arrived for S wall-clock seconds",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    return main(build_config(AlertsConfig, args))


if __name__ == "__main__":  # the same as `quav alerts`
    import sys

    from quav_sitl.tools.cli import main as quav

    sys.exit(quav(["alerts", *sys.argv[1:]]))
