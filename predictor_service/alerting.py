"""The predictor service's pure logic: per-vehicle windows, alert hysteresis and the batched pass.

Nothing here touches zenoh, clocks or files; `predictor_service.service` is the shell around it.

- `feature_reader(names)` maps card feature names (``err_norm_m``, ``err_enu_m_0``..., or a derived
  feature of `features.DERIVED`) to a function reading them off a `schema.Telemetry` record.
- `VehicleWindow` is one vehicle's ring of the last ``lookback`` samples. A new ``run_id`` or a time
  going backwards clears it; a repeated time is skipped.
- `AlertState` is the hysteresis of one vehicle: it raises ``warning`` (``critical``) when the predicted
  peak exceeds ``warning_m`` (``critical_m``) for ``consecutive`` forecasts in a row, and ``clear``s once
  the peak has stayed below ``clear_m`` for ``clear_consecutive`` forecasts in a row after an alert (by
  default ``consecutive``; the service clears after 0.5 s, so that forecasts swinging with an
  oscillating attitude command do not make an alert chatter). It reports a level change once,
  never per forecast.
- `VehicleTracker` holds the windows and alert states of every vehicle served, drops vehicles that have
  been silent too long, and `forecast_pending` forecasts every vehicle with a new sample in one batch.
  Forecasts are rounded to `FORECAST_DECIMALS` (10 µm) before the hysteresis sees them and before they
  are published: far below any error that matters, and the JSON payload is shorter and faster to encode.

The service runs the fleet path (`predictor_service.fleet`, `predictor_service.decoding`): the same
logic in arrays for hundreds of vehicles, held to these per-vehicle classes by
tests/test_predictor_fleet.py; these stay its plain reference.
"""

from __future__ import annotations

import enum
import math
import operator
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, fields
from typing import Protocol

import numpy as np

from predictor_service.features import DERIVED
from quav_sitl.contracts import schema

__all__ = [
    "FLOAT32_MAX",
    "FORECAST_DECIMALS",
    "AlertLevel",
    "AlertState",
    "OnlineForecaster",
    "PushResult",
    "Thresholds",
    "Transition",
    "VehicleForecast",
    "VehicleTracker",
    "VehicleWindow",
    "checked_row",
    "feature_plan",
    "feature_reader",
    "forecast_pending",
    "rounded_forecasts",
]

FLOAT32_MAX = float(np.finfo(np.float32).max)  # the largest value a window row holds
FORECAST_DECIMALS = 5  # metres: 10 µm
_FLAT_RE = re.compile(r"^(.+)_([0-9]+)$")
_TELEMETRY_FIELDS = frozenset(f.name for f in fields(schema.Telemetry))


class AlertLevel(enum.StrEnum):
    """Where a vehicle's alert state stands (``ok`` is never published; ``clear`` returns to it)."""

    OK = "ok"
    WARNING = "warning"
    CRITICAL = "critical"


@dataclass(frozen=True)
class Thresholds:
    """Alert thresholds on the predicted peak error, metres: clear < warning <= critical."""

    warning_m: float = 0.3
    critical_m: float = 1.0
    clear_m: float = 0.2

    def __post_init__(self) -> None:
        for name in ("warning_m", "critical_m", "clear_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
            if value <= 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if not self.clear_m < self.warning_m <= self.critical_m:
            raise ValueError(
                "thresholds must satisfy clear_m < warning_m <= critical_m, got "
                f"{self.clear_m!r}, {self.warning_m!r}, {self.critical_m!r}"
            )


@dataclass(frozen=True)
class Transition:
    """A level change to publish: ``level`` is ``warning``, ``critical`` or ``clear``."""

    level: str
    peak_pred_m: float
    threshold_m: float


class AlertState:
    """Hysteresis of one vehicle's alerts; `update` returns a `Transition` only when the level changes."""

    def __init__(
        self, thresholds: Thresholds, *, consecutive: int, clear_consecutive: int | None = None
    ) -> None:
        if consecutive < 1:
            raise ValueError(f"consecutive must be >= 1, got {consecutive}")
        if clear_consecutive is not None and clear_consecutive < 1:
            raise ValueError(f"clear_consecutive must be >= 1, got {clear_consecutive}")
        self.thresholds = thresholds
        self.consecutive = consecutive
        self.clear_consecutive = consecutive if clear_consecutive is None else clear_consecutive
        self.level = AlertLevel.OK
        self._above_warning = 0
        self._above_critical = 0
        self._below_clear = 0

    def reset(self) -> None:
        """Back to ``ok`` without publishing anything (a new run)."""
        self.level = AlertLevel.OK
        self._above_warning = 0
        self._above_critical = 0
        self._below_clear = 0

    def update(self, peak_pred_m: float) -> Transition | None:
        th = self.thresholds
        self._above_warning = self._above_warning + 1 if peak_pred_m > th.warning_m else 0
        self._above_critical = self._above_critical + 1 if peak_pred_m > th.critical_m else 0
        self._below_clear = self._below_clear + 1 if peak_pred_m < th.clear_m else 0
        if self.level is not AlertLevel.CRITICAL and self._above_critical >= self.consecutive:
            self.level = AlertLevel.CRITICAL
            return Transition("critical", peak_pred_m, th.critical_m)
        if self.level is AlertLevel.OK and self._above_warning >= self.consecutive:
            self.level = AlertLevel.WARNING
            return Transition("warning", peak_pred_m, th.warning_m)
        if self.level is not AlertLevel.OK and self._below_clear >= self.clear_consecutive:
            self.reset()
            return Transition("clear", peak_pred_m, th.clear_m)
        return None


def feature_plan(
    names: Sequence[str],
) -> tuple[list[tuple[str, int | None]], list[tuple[str, tuple[int, ...], Callable[..., float] | None]]]:
    """How to read the named features off a telemetry record: every telemetry value needed, once, as
    (field, index or None), and per feature its name, the positions of its inputs among those values
    and its function (None: the value itself). Raises ValueError for a name that is no telemetry field.
    """

    def getter(name: str) -> tuple[str, int | None]:
        if name in _TELEMETRY_FIELDS:
            return (name, None)
        match = _FLAT_RE.match(name)
        if match is None or match.group(1) not in _TELEMETRY_FIELDS:
            raise ValueError(f"feature {name!r} is not a telemetry field")
        return (match.group(1), int(match.group(2)))

    inputs: list[tuple[str, int | None]] = []
    plan: list[tuple[str, tuple[int, ...], Callable[..., float] | None]] = []
    for name in names:
        derived = DERIVED.get(name)
        wanted = [getter(i) for i in derived.inputs] if derived is not None else [getter(name)]
        positions = []
        for item in wanted:
            if item not in inputs:
                inputs.append(item)
            positions.append(inputs.index(item))
        plan.append((name, tuple(positions), None if derived is None else derived.fn))
    return inputs, plan


def checked_row(row: list[float], schema_name: str) -> list[float]:
    """`row` if every value fits the float32 window; SchemaError (one kind) otherwise."""
    for value in row:
        if not -FLOAT32_MAX <= value <= FLOAT32_MAX:  # the window is float32: it would hold inf
            raise schema.SchemaError(
                f"{schema_name}: a feature is beyond float32's range ({value!r})",
                kind=f"{schema_name}: a feature beyond float32",
            )
    return row


def feature_reader(names: Sequence[str]) -> Callable[[schema.Telemetry], list[float]]:
    """A function returning the named features of a telemetry record (``err_enu_m_0`` → ``err_enu_m[0]``;
    a derived feature of `features.DERIVED` is computed from its inputs).

    Raises ValueError for a name that is no telemetry field. The function raises `schema.SchemaError`
    when a feature is null (or not a number) in the record.
    """
    inputs, plan = feature_plan(names)
    field_names = list(dict.fromkeys(f for f, _ in inputs))
    get_fields = operator.attrgetter(*field_names)
    steps = [(field_names.index(f), index) for f, index in inputs]
    single = len(field_names) == 1
    plain = [positions[0] if fn is None else None for _, positions, fn in plan]

    def slow(record: schema.Telemetry) -> list[float]:
        """The checks, feature by feature, for a record the fast path did not take."""
        for label, positions, _ in plan:
            for k in positions:
                name, index = inputs[k]
                value = getattr(record, name)
                if index is not None:
                    value = None if value is None or index >= len(value) else value[index]
                if value is None or isinstance(value, bool | str):
                    raise schema.SchemaError(f"{record.SCHEMA}: feature {label!r} is not available")
        flat = [float(v) for v in _flat(record)]
        return [flat[p] if p is not None else float(fn(*(flat[k] for k in ks)))  # type: ignore[misc]
                for p, (_, ks, fn) in zip(plain, plan, strict=True)]  # fmt: skip

    def _flat(record: schema.Telemetry) -> list[object]:
        values = get_fields(record)
        if single:
            values = (values,)
        return [values[f] if index is None else values[f][index] for f, index in steps]

    def read(record: schema.Telemetry) -> list[float]:
        try:
            flat = _flat(record)
        except (TypeError, IndexError):  # a null vector, or a vector too short
            return slow(record)
        for value in flat:
            if type(value) is not float:  # validated records hold floats; None, bool, str are not
                return slow(record)
        return [flat[p] if p is not None else fn(*(flat[k] for k in ks))  # type: ignore[misc]
                for p, (_, ks, fn) in zip(plain, plan, strict=True)]  # fmt: skip

    return read


class PushResult(enum.StrEnum):
    ADDED = "added"
    RESET = "reset"  # a new run, time going backwards or a new stream: the window restarted with this sample
    DUPLICATE = "duplicate"  # the same time again: skipped


class VehicleWindow:
    """The last `lookback` feature rows of one vehicle, oldest first, and the newest sample's identity.

    The ring is stored twice over (row i also at i + lookback), so a full window is always one contiguous
    slice, read without reordering.
    """

    def __init__(self, lookback: int, n_features: int) -> None:
        self.lookback = lookback
        self._rows = np.zeros((2 * lookback, n_features), dtype=np.float32)
        self._next = 0  # ring position of the next row
        self.count = 0  # rows held, at most lookback
        self.run_id: int | None = None
        self.t_us: int | None = None
        self.t_s: float | None = None
        self.seq: int | None = None

    @property
    def full(self) -> bool:
        return self.count >= self.lookback

    def clear(self) -> None:
        self._next = 0
        self.count = 0
        self.run_id = self.t_us = self.t_s = self.seq = None

    def push(
        self, run_id: int, t_us: int, t_s: float, row: Sequence[float], *, seq: int | None = None
    ) -> PushResult:
        """Add a sample. A new `run_id`, time going backwards, or `seq` going backwards (the telemetry's
        sequence number restarts with its controller: a controller restarted mid-flight rejoins with a
        fresh state estimate, which does not continue the old one's error series) restart the window."""
        result = PushResult.ADDED
        if self.run_id is not None and (
            run_id != self.run_id
            or t_us < (self.t_us or 0)
            or (seq is not None and self.seq is not None and seq < self.seq)
        ):
            self.clear()
            result = PushResult.RESET
        elif self.t_us is not None and t_us == self.t_us:
            return PushResult.DUPLICATE
        self._rows[self._next] = row
        self._rows[self._next + self.lookback] = row
        self._next = (self._next + 1) % self.lookback
        self.count = min(self.count + 1, self.lookback)
        self.run_id, self.t_us, self.t_s, self.seq = run_id, t_us, t_s, seq
        return result

    def array(self) -> np.ndarray:
        """The window, oldest row first: ``(count, n_features)`` (a copy)."""
        return self.view().copy()

    def view(self) -> np.ndarray:
        """The window as a read-only view into the ring (valid until the next `push`)."""
        if self.count < self.lookback:
            view = self._rows[: self.count]
        else:
            view = self._rows[self._next : self._next + self.lookback]
        view = view.view()
        view.flags.writeable = False
        return view


class OnlineForecaster(Protocol):
    """What the service needs of a loaded model (`predictor.Predictor` is one); the training-time
    contract is `trainable.TrainableForecaster`."""

    @property
    def lookback(self) -> int: ...
    @property
    def features(self) -> tuple[str, ...]: ...
    @property
    def horizon(self) -> int: ...
    @property
    def dt_s(self) -> float: ...

    def forecast(self, windows: np.ndarray) -> np.ndarray: ...


@dataclass
class _Vehicle:
    window: VehicleWindow
    alerts: AlertState
    last_seen_s: float
    pending: bool = False


@dataclass(frozen=True)
class VehicleForecast:
    """One vehicle's forecast from a batched pass, and the alert level change it caused, if any."""

    vehicle: int
    run_id: int
    t_s: float
    t_us: int
    err_norm_pred_m: tuple[float, ...]
    transition: Transition | None


@dataclass
class VehicleTracker:
    """Windows and alert states of the vehicles served; times are the caller's clock (monotonic s)."""

    lookback: int
    features: tuple[str, ...]
    thresholds_for: Callable[[int], Thresholds]
    consecutive: int = 3
    clear_consecutive: int | None = None  # None: consecutive
    vehicles: frozenset[int] = frozenset()  # empty: every vehicle
    _vehicles: dict[int, _Vehicle] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._read = feature_reader(self.features)

    def __contains__(self, vehicle: int) -> bool:
        return vehicle in self._vehicles

    @property
    def served(self) -> list[int]:
        return sorted(self._vehicles)

    def add(self, record: schema.Telemetry, now_s: float) -> PushResult | None:
        """Add one sample; None if the vehicle is not served. Raises SchemaError for a null feature."""
        if self.vehicles and record.vehicle not in self.vehicles:
            return None
        row = checked_row(self._read(record), record.SCHEMA)
        entry = self._vehicles.get(record.vehicle)
        if entry is None:
            entry = _Vehicle(
                VehicleWindow(self.lookback, len(self.features)),
                AlertState(
                    self.thresholds_for(record.vehicle),
                    consecutive=self.consecutive,
                    clear_consecutive=self.clear_consecutive,
                ),
                now_s,
            )
            self._vehicles[record.vehicle] = entry
        result = entry.window.push(record.run_id, record.t_us, record.t_s, row, seq=record.seq)
        entry.last_seen_s = now_s
        if result is PushResult.RESET:
            entry.alerts.reset()
        if result is not PushResult.DUPLICATE:
            entry.pending = True
        return result

    def skip_pending(self) -> None:
        """Forget which vehicles have a new sample (after a pass that could not forecast them)."""
        for entry in self._vehicles.values():
            entry.pending = False

    def expire(self, now_s: float, timeout_s: float) -> list[int]:
        """Drop the vehicles silent for more than `timeout_s`; returns their ids."""
        gone = [v for v, e in self._vehicles.items() if now_s - e.last_seen_s > timeout_s]
        for vehicle in gone:
            del self._vehicles[vehicle]
        return gone

    def pending_windows(self) -> tuple[list[int], np.ndarray]:
        """The vehicles with a new sample and a full window, and their windows ``(B, lookback, F)``."""
        ids = [v for v, e in sorted(self._vehicles.items()) if e.pending and e.window.full]
        if not ids:
            return [], np.zeros((0, self.lookback, len(self.features)), dtype=np.float32)
        return ids, np.stack([self._vehicles[v].window.view() for v in ids])

    def apply(self, ids: Iterable[int], predictions: np.ndarray) -> list[VehicleForecast]:
        """Feed each vehicle's forecast (a row of `predictions`) to its alert state; clears pending."""
        out = []
        for vehicle, row in zip(ids, rounded_forecasts(predictions).tolist(), strict=True):
            entry = self._vehicles[vehicle]
            entry.pending = False
            values = tuple(row)
            transition = entry.alerts.update(max(values))
            w = entry.window
            assert w.run_id is not None and w.t_us is not None and w.t_s is not None
            out.append(VehicleForecast(vehicle, w.run_id, w.t_s, w.t_us, values, transition))
        for entry in self._vehicles.values():
            entry.pending = False
        return out


def rounded_forecasts(predictions: np.ndarray) -> np.ndarray:
    """Forecasts ``(B, H)`` in metres as float64 rounded to `FORECAST_DECIMALS`."""
    return np.round(np.asarray(predictions, dtype=np.float64), FORECAST_DECIMALS)


def forecast_pending(tracker: VehicleTracker, model: OnlineForecaster) -> list[VehicleForecast]:
    """Forecast every vehicle with a new sample and a full window in one batched `model.forecast` call."""
    ids, windows = tracker.pending_windows()
    if not ids:
        return []
    return tracker.apply(ids, model.forecast(windows))
