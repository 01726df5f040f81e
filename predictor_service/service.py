"""`quav predictor` (`python -m predictor_service`): online forecasts and alerts (docs/design.md §8).

It loads an artifact (the packaged default unless ``model_dir`` is given), subscribes to
``quav/*/telemetry`` (or ``quav/{v}/telemetry`` for each of ``vehicles``) through a channel, and runs
event-driven: it waits for a sample, drains everything waiting, adds each sample to its vehicle's
window, then forecasts every new sample in one batched pass and publishes, on a level change,
``quav/{v}/alerts`` (all of the pass's alerts first: they are what a user waits for) and then every
``quav/{v}/forecast``. Every sample gets its forecast: when the loop fell behind for a moment, a
vehicle's waiting samples are forecast oldest first, up to ``backlog_samples`` behind its newest
(`fleet.FleetTracker`). Malformed samples are counted per kind, logged once per kind and skipped. A
vehicle is served (liveliness token ``quav/{v}/alive/predictor``) from its first sample until it has
been silent for ``vehicle_timeout_s``.
The pure logic lives in `predictor_service.alerting` and `predictor_service.fleet`.

Forecasts are the hot path (one per vehicle per sample: 10,000/s for 200 vehicles at 50 Hz), and each
step of it has a fast path held to a plain reference by a test:
- a sample is decoded straight to its window row by `decoding.RowDecoder` (orjson and exact type checks;
  anything unusual goes through `schema.decode`, so that bad input is refused with the same kind);
- the windows and alert states of all vehicles live in arrays (`fleet.FleetTracker`, held to
  `alerting.VehicleTracker` + `alerting.forecast_pending`), gathered into one preallocated batch for
  one torch forward per pass;
- a forecast's payload is one orjson call on its row of the pass's array (`forecast_payloads`, held to
  `forecast_payload`, itself held to ``schema.encode(schema.Forecast(...))`` value for value).
Alerts (rare) go through `schema.encode`.
"""

from __future__ import annotations

import argparse
import functools
import gc
import logging
import math
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import orjson

from predictor_service.alerting import Thresholds, Transition
from predictor_service.decoding import RowDecoder
from predictor_service.fleet import FleetPass, FleetTracker
from quav_sitl.contracts import schema
from quav_sitl.contracts.config import InvalidValue
from quav_sitl.tools.options import build_config
from quav_sitl.tools.zenoh_io import ZenohOptions

__all__ = ["PredictorConfig", "add_arguments", "main", "run"]

_WAIT_S = 0.05  # how long one wait for a sample lasts before the loop checks its bounds
_EXPIRE_EVERY_S = 0.1  # how often silent vehicles are looked for (not after every pass)
STATS_EVERY_S = 10.0  # wall seconds between the "stats:" log lines (forecasts a second, vehicles)


def forecast_payload(
    *, vehicle: int, run_id: int, t_s: float, t_us: int, dt_s: float, horizon_s: float,
    err_norm_pred_m: tuple[float, ...], model: str,
) -> bytes:  # fmt: skip
    """The payload of ``schema.Forecast(...)`` for values the service made itself (valid by construction:
    finite floats, ``t_s == t_us / 1e6``); raises ValueError for a non-finite forecast.

    orjson rather than `schema.encode`'s json: 3 µs instead of 42 µs for a 75-step forecast, at 5,000
    forecasts a second (the same JSON values; floats in their shortest round-trip form either way).
    """
    if not all(map(math.isfinite, err_norm_pred_m)):
        raise ValueError("a forecast must be finite")
    return orjson.dumps({
        "schema": schema.Forecast.SCHEMA, "vehicle": vehicle, "run_id": run_id, "t_s": t_s, "t_us": t_us,
        "dt_s": dt_s, "horizon_s": horizon_s, "err_norm_pred_m": err_norm_pred_m, "model": model,
    })  # fmt: skip


def forecast_payloads(
    batch: FleetPass, *, dt_s: float, horizon_s: float, model: str
) -> list[tuple[int, bytes | None]]:
    """`forecast_payload` for every vehicle of a pass, from its rounded ``(B, H)`` array: (vehicle, payload),
    the payload None for a forecast with a NaN or an infinity (never published)."""
    finite = np.isfinite(batch.forecasts_m).all(axis=1).tolist()
    body: dict[str, Any] = {
        "schema": schema.Forecast.SCHEMA, "vehicle": 0, "run_id": 0, "t_s": 0.0, "t_us": 0,
        "dt_s": dt_s, "horizon_s": horizon_s, "err_norm_pred_m": None, "model": model,
    }  # fmt: skip
    dumps, option = orjson.dumps, orjson.OPT_SERIALIZE_NUMPY  # a float64 row as orjson writes floats
    out: list[tuple[int, bytes | None]] = []
    for vehicle, run_id, t_s, t_us, row, ok in zip(
        batch.vehicles, batch.run_ids, batch.t_s, batch.t_us, batch.forecasts_m, finite, strict=True
    ):
        if not ok:
            out.append((vehicle, None))
            continue
        body["vehicle"], body["run_id"], body["t_s"], body["t_us"] = vehicle, run_id, t_s, t_us
        body["err_norm_pred_m"] = row
        out.append((vehicle, dumps(body, option=option)))
    return out


@dataclass(frozen=True)
class PredictorConfig:
    model_dir: str | None = None  # None: the packaged default model
    vehicles: tuple[int, ...] = ()  # empty: every vehicle
    warning_m: float = Thresholds.warning_m  # the defaults of the one threshold type
    critical_m: float = Thresholds.critical_m
    clear_m: float = Thresholds.clear_m
    # per-vehicle overrides: {"2": {"warning_m": 0.5, ...}} ([vehicle_thresholds.2] in TOML)
    vehicle_thresholds: dict[str, Any] = field(default_factory=dict)
    consecutive: int = 3
    clear_consecutive: int = 25  # forecasts in a row below clear_m before an alert clears (0.5 s at 50 Hz)
    vehicle_timeout_s: float = 5.0  # wall time without samples before a vehicle is dropped
    # when the service fell behind, samples of one vehicle still forecast behind its newest (200 ms at
    # 50 Hz); an older one is skipped and counted, so that a long stall does not grow the latency
    backlog_samples: int = 10
    max_runtime_s: float | None = None
    log_level: str = "INFO"
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)

    def __post_init__(self) -> None:
        for i, v in enumerate(self.vehicles):
            if not 1 <= v <= 255:
                raise InvalidValue(f"vehicles[{i}]", f"must be 1..255, got {v}")
        if self.consecutive < 1:
            raise InvalidValue("consecutive", f"must be >= 1, got {self.consecutive}")
        if self.clear_consecutive < 1:
            raise InvalidValue("clear_consecutive", f"must be >= 1, got {self.clear_consecutive}")
        if not 0 <= self.backlog_samples <= 1000:
            raise InvalidValue("backlog_samples", f"must be 0..1000, got {self.backlog_samples}")
        if not (self.vehicle_timeout_s > 0 and math.isfinite(self.vehicle_timeout_s)):
            raise InvalidValue(
                "vehicle_timeout_s", f"must be a finite number > 0, got {self.vehicle_timeout_s}"
            )
        if self.max_runtime_s is not None and not self.max_runtime_s > 0:
            raise InvalidValue("max_runtime_s", f"must be > 0, got {self.max_runtime_s}")
        try:
            Thresholds(self.warning_m, self.critical_m, self.clear_m)
        except ValueError as exc:
            raise InvalidValue("warning_m", str(exc)) from None
        for key in self.vehicle_thresholds:
            self.thresholds_for(_vehicle_key(key))

    @property
    def thresholds(self) -> Thresholds:
        return Thresholds(self.warning_m, self.critical_m, self.clear_m)

    def thresholds_for(self, vehicle: int) -> Thresholds:
        """The thresholds of `vehicle`: the defaults, overridden by its ``vehicle_thresholds`` table."""
        table = self.vehicle_thresholds.get(str(vehicle))
        if table is None:
            return self.thresholds
        key = f"vehicle_thresholds.{vehicle}"
        if not isinstance(table, dict):
            raise InvalidValue(key, f"must be a table, got {type(table).__name__}")
        unknown = sorted(set(table) - {"warning_m", "critical_m", "clear_m"})
        if unknown:
            raise InvalidValue(f"{key}.{unknown[0]}", "unknown key (expected warning_m, critical_m, clear_m)")
        values = {
            "warning_m": self.warning_m,
            "critical_m": self.critical_m,
            "clear_m": self.clear_m,
            **table,
        }
        try:
            return Thresholds(**values)
        except ValueError as exc:
            raise InvalidValue(key, str(exc)) from None


def _vehicle_key(key: str) -> int:
    if not (isinstance(key, str) and key.isdigit() and 1 <= int(key) <= 255):
        raise InvalidValue(f"vehicle_thresholds.{key}", "the key must be a vehicle id 1..255")
    return int(key)


def _load_model(config: PredictorConfig) -> Any:
    from predictor_service.predictor import Predictor
    from predictor_service.threads import configure_torch_threads

    configure_torch_threads()
    if config.model_dir is None:
        return Predictor.load_default()
    return Predictor.load(config.model_dir)


class _Outputs:
    """The per-vehicle publishers and liveliness tokens, declared when a vehicle is first served."""

    def __init__(self, session: Any, model: Any) -> None:
        self.session = session
        self.dt_s = float(model.dt_s)
        self.horizon_s = model.horizon * model.dt_s
        self.name = str(model.card.get("name", ""))
        self.by_vehicle: dict[int, tuple[Any, Any, Any]] = {}
        self.dropped = 0
        self.nonfinite = 0  # forecasts with a NaN or an infinity: not published

    def ensure(self, vehicle: int) -> None:
        if vehicle in self.by_vehicle:
            return
        from quav_sitl.tools import zenoh_io

        self.by_vehicle[vehicle] = (
            zenoh_io.declare_publisher(self.session, zenoh_io.forecast_key(vehicle)),  # batched: 5,000/s
            zenoh_io.declare_publisher(self.session, zenoh_io.alerts_key(vehicle), express=True),
            zenoh_io.declare_liveliness_token(self.session, zenoh_io.alive_key(vehicle, "predictor")),
        )

    def drop(self, vehicle: int) -> None:
        for entity in self.by_vehicle.pop(vehicle, ()):
            entity.undeclare()

    def publish(self, batch: FleetPass, log: logging.Logger) -> None:
        """The pass's level changes (what a user waits for), then its forecasts."""
        for i, transition in batch.transitions:
            self.publish_alert(
                batch.vehicles[i], batch.run_ids[i], batch.t_s[i], batch.t_us[i], transition, log
            )
        for vehicle, payload in forecast_payloads(
            batch, dt_s=self.dt_s, horizon_s=self.horizon_s, model=self.name
        ):
            if payload is None:
                self.nonfinite += 1
                if self.nonfinite == 1:
                    log.warning(
                        "vehicle %d: the model forecast a NaN or infinity (not published; counted)", vehicle
                    )
            elif not self.by_vehicle[vehicle][0].put(payload):
                self.dropped += 1

    def publish_alert(
        self, vehicle: int, run_id: int, t_s: float, t_us: int, tr: Transition, log: logging.Logger
    ) -> None:
        _, alerts_pub, _ = self.by_vehicle[vehicle]
        horizon_s = self.horizon_s
        if tr.level == "clear":
            message = f"predicted peak {tr.peak_pred_m:.3f} m is below {tr.threshold_m:g} m: cleared"
        else:
            message = (
                f"tracking error predicted to reach {tr.peak_pred_m:.3f} m within {horizon_s:g} s "
                f"(> {tr.level} threshold {tr.threshold_m:g} m)"
            )
        alert = schema.Alert(
            vehicle=vehicle, run_id=run_id, t_s=t_s, t_us=t_us, level=tr.level,
            peak_pred_m=tr.peak_pred_m, threshold_m=tr.threshold_m, horizon_s=horizon_s, message=message,
        )  # fmt: skip
        log.info("vehicle %d: %s at t=%.2f s: %s", vehicle, tr.level, t_s, message)
        if not alerts_pub.put(schema.encode(alert)):
            self.dropped += 1

    def close(self) -> None:
        for vehicle in list(self.by_vehicle):
            self.drop(vehicle)


def serve(config: PredictorConfig, *, stop: threading.Event, session: Any, model: Any) -> int:
    """The event loop: until `stop` or `max_runtime_s`."""
    from quav_sitl.tools import zenoh_io

    log = logging.getLogger("quav.predictor")
    decoder = RowDecoder(tuple(model.features))
    tracker = FleetTracker(
        lookback=model.lookback,
        n_features=len(model.features),
        thresholds_for=config.thresholds_for,
        consecutive=config.consecutive,
        clear_consecutive=config.clear_consecutive,
        vehicles=frozenset(config.vehicles),
        backlog=config.backlog_samples,
    )
    keys = [zenoh_io.telemetry_key(v) for v in config.vehicles] or ["quav/*/telemetry"]
    subscriber = zenoh_io.declare_subscriber_channels(session, keys)
    outputs = _Outputs(session, model)
    rejected: Counter[str] = Counter()
    forecasts = passes = failed_passes = 0
    stats_since_s, stats_forecasts, stats_passes = time.monotonic(), 0, 0
    first_pass_s: float | None = None
    last_pass_s: float | None = None
    started = expired_at = time.monotonic()
    log.info(
        "serving %s with model %r (lookback %d, horizon %d x %g s)",
        ", ".join(keys), model.card.get("name"), model.lookback, model.horizon, model.dt_s,
    )  # fmt: skip
    try:
        while not stop.is_set():
            now = time.monotonic()
            if config.max_runtime_s is not None and now - started > config.max_runtime_s:
                log.info("max_runtime_s=%s reached", config.max_runtime_s)
                break
            samples = _wait_and_drain(subscriber, stop)
            now = time.monotonic()
            for sample in samples:
                try:
                    record = decoder.decode(sample.payload.to_bytes())
                    if _vehicle_of_key(str(sample.key_expr)) != record.vehicle:
                        raise schema.SchemaError(
                            f"payload vehicle {record.vehicle} on key {sample.key_expr}",
                            kind="payload vehicle differs from the key's",
                        )
                    result = tracker.add(record, now)
                except schema.SchemaError as exc:
                    kind = exc.kind  # a fixed set: a flood of distinct bad values is one kind each
                    rejected[kind] += 1
                    if rejected[kind] == 1:
                        log.warning(
                            "skipped a malformed sample (further ones of this kind are counted): %s", exc
                        )
                    continue
                if result is not None:
                    if record.vehicle not in outputs.by_vehicle:
                        log.info("serving vehicle %d (run %d)", record.vehicle, record.run_id)
                    outputs.ensure(record.vehicle)
            try:
                batch = tracker.forecast(model)
            except (ValueError, RuntimeError) as exc:  # never expected: rows are checked on entry
                failed_passes += 1
                if failed_passes == 1:
                    log.error(
                        "a forecast pass failed (its samples are skipped; further ones counted): %s", exc
                    )
                tracker.skip_pending()
                batch = None
            if batch is not None:
                outputs.publish(batch, log)
                forecasts += len(batch)
                passes += 1
                last_pass_s = time.monotonic()
                first_pass_s = first_pass_s or last_pass_s
            if now - stats_since_s >= STATS_EVERY_S:
                span = now - stats_since_s
                if forecasts > stats_forecasts:  # quiet while nothing is served
                    log.info(
                        "stats: %d forecasts in %d passes over %.3f s (%.0f/s), %d vehicles served",
                        forecasts - stats_forecasts, passes - stats_passes, span,
                        (forecasts - stats_forecasts) / span, len(tracker.served),
                    )  # fmt: skip
                stats_since_s, stats_forecasts, stats_passes = now, forecasts, passes
            if now - expired_at >= _EXPIRE_EVERY_S:
                expired_at = now
                for vehicle in tracker.expire(now, config.vehicle_timeout_s):
                    log.info("vehicle %d silent for %g s: dropped", vehicle, config.vehicle_timeout_s)
                    outputs.drop(vehicle)
    finally:
        outputs.close()
        subscriber.undeclare()
        span_s = 0.0 if first_pass_s is None or last_pass_s is None else last_pass_s - first_pass_s
        if tracker.skipped:
            log.info("samples skipped behind a backlog %d (their windows were gone)", tracker.skipped)
        log.info(
            "predictor stopped after %.1f s wall; %d forecasts in %d passes over %.3f s; malformed samples "
            "%s; subscriber dropped %d; publish dropped %d; non-finite forecasts %d; failed passes %d",
            time.monotonic() - started, forecasts, passes, span_s, dict(rejected),
            getattr(subscriber, "dropped", 0), outputs.dropped, outputs.nonfinite, failed_passes,
        )  # fmt: skip
    return 0


@functools.lru_cache(maxsize=1024)  # the keys are few; bounded against a flood of distinct ones
def _vehicle_of_key(key: str) -> int | None:
    from quav_sitl.tools import zenoh_io

    return zenoh_io.vehicle_from_key(key)


def _wait_and_drain(subscriber: Any, stop: threading.Event) -> list[Any]:
    """Everything waiting; if nothing is, block up to `_WAIT_S` for the first sample (no polling)."""
    first = subscriber.recv(timeout_s=_WAIT_S)
    if first is None:
        return []
    return [first, *subscriber.drain()]


def main(config: PredictorConfig, *, stop: threading.Event | None = None) -> int:
    """`quav predictor`: serve until SIGINT/SIGTERM, ``stop``, or ``max_runtime_s``."""
    from predictor_service.artifacts import ArtifactError
    from quav_sitl.tools import zenoh_io
    from quav_sitl.tools.process import EXIT_DEADLINE_S, setup_logging, stop_on_signals

    log = setup_logging(config.log_level, name="quav.predictor")
    try:
        model = _load_model(config)
    except ArtifactError as exc:
        log.error("cannot load the model: %s", exc)
        return 1
    # the model, torch and zenoh are loaded for good: out of the cyclic collector's way, so that its
    # full collections (every so many thousand samples' short-lived dicts) do not traverse them
    gc.freeze()
    with (
        stop_on_signals(stop, exit_deadline_s=EXIT_DEADLINE_S) as stopping,
        zenoh_io.open_session(config.zenoh) as session,
    ):
        return serve(config, stop=stopping, session=session, model=model)


def _vehicle_list(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected vehicle ids like 1,2,5, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError(f"expected vehicle ids like 1,2,5, got {text!r}")
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """`quav predictor`'s own options (the common ones, with ``--duration``/``--max-runtime`` in
    wall-clock seconds, are added by the dispatcher; each help's default is `PredictorConfig`'s)."""
    sup = argparse.SUPPRESS
    parser.add_argument(
        "--model", dest="model_dir", metavar="DIR", default=sup,
        help="the model artifact's directory (default: the packaged model)",
    )  # fmt: skip
    parser.add_argument(
        "--vehicles", type=_vehicle_list, metavar="1,2,5", default=sup,
        help="serve only these vehicle ids (default: every vehicle)",
    )  # fmt: skip
    parser.add_argument(
        "--warning", dest="warning_m", type=float, metavar="M", default=sup,
        help="raise a warning alert when the forecast's peak tracking error exceeds M metres for "
        "--consecutive forecasts in a row",
    )  # fmt: skip
    parser.add_argument(
        "--critical", dest="critical_m", type=float, metavar="M", default=sup,
        help="raise a critical alert when the forecast's peak exceeds M metres for --consecutive "
        "forecasts in a row",
    )  # fmt: skip
    parser.add_argument(
        "--clear", dest="clear_m", type=float, metavar="M", default=sup,
        help="clear an alert once the forecast's peak stays below M metres for --clear-consecutive "
        "forecasts in a row",
    )  # fmt: skip
    parser.add_argument(
        "--consecutive", type=int, metavar="N", default=sup,
        help="forecasts in a row above a threshold before alerting",
    )  # fmt: skip
    parser.add_argument(
        "--clear-consecutive", dest="clear_consecutive", type=int, metavar="N", default=sup,
        help="forecasts in a row below --clear before an alert clears",
    )  # fmt: skip
    parser.add_argument(
        "--backlog", dest="backlog_samples", type=int, metavar="N", default=sup,
        help="when behind, forecast up to N older samples of a vehicle besides its newest",
    )  # fmt: skip
    parser.add_argument(
        "--vehicle-timeout", dest="vehicle_timeout_s", type=float, metavar="S", default=sup,
        help="drop a vehicle after S wall-clock seconds without telemetry",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    return main(build_config(PredictorConfig, args))


if __name__ == "__main__":  # the same as `quav predictor`
    import sys

    from quav_sitl.tools.cli import main as quav

    sys.exit(quav(["predictor", *sys.argv[1:]]))
