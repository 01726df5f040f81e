"""The service's fleet path: every vehicle's window and alert state in shared arrays, one batched pass.

`FleetTracker` does what `alerting.VehicleTracker` + `alerting.forecast_pending` do with a pass after
every sample (the plain reference, one Python object per vehicle), for hundreds of vehicles at 50 Hz:

- windows live in one float32 ring ``(slots, lookback + backlog, features)`` for all vehicles; a
  sample is one row written into its vehicle's slot, and a pass gathers the windows of every sample
  waiting, oldest row first, into a preallocated batch with one `numpy.take` (no per-vehicle
  stacking), for one ``model.forecast`` call;
- every sample is forecast, also when several of one vehicle's arrive between two passes (the
  service fell behind for a moment): the ring keeps the windows of its last ``backlog + 1`` samples;
- the alert hysteresis (`alerting.AlertState`) runs on arrays of counters and levels, one vectorised
  step per pass (`FleetAlerts`; one per waiting sample, in order, when a vehicle has several), with
  per-vehicle thresholds as arrays;
- a pass returns a `FleetPass`: the forecasts as one rounded ``(B, horizon)`` array with each
  sample's identity beside it, and only the level changes as objects.

The window rules are `alerting.VehicleWindow`'s (a new ``run_id``, time or ``seq`` going backwards
restart the window and reset the alert state silently; a repeated time is skipped), and the forecasts
and level changes are the reference's: tests/test_predictor_fleet.py holds them equal, sample by
sample, over random fleets drained at random. Nothing here touches zenoh, clocks or files.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from predictor_service.alerting import (
    OnlineForecaster,
    PushResult,
    Thresholds,
    Transition,
    rounded_forecasts,
)
from predictor_service.decoding import TelemetryRow

__all__ = ["FleetAlerts", "FleetPass", "FleetTracker"]

_OK, _WARNING, _CRITICAL = 0, 1, 2  # AlertLevel as small integers


class FleetAlerts:
    """`alerting.AlertState` for many slots at once: `update(slots, peaks)` is one hysteresis step for
    each of ``slots`` with its forecast's peak, and returns the level changes as (position in
    ``slots``, `Transition`)."""

    def __init__(self, capacity: int, *, consecutive: int, clear_consecutive: int | None = None) -> None:
        if consecutive < 1:
            raise ValueError(f"consecutive must be >= 1, got {consecutive}")
        if clear_consecutive is not None and clear_consecutive < 1:
            raise ValueError(f"clear_consecutive must be >= 1, got {clear_consecutive}")
        self.consecutive = consecutive
        self.clear_consecutive = consecutive if clear_consecutive is None else clear_consecutive
        self.level = np.zeros(0, dtype=np.int8)
        self.warning_m = self.critical_m = self.clear_m = np.zeros(0)
        self._above_warning = self._above_critical = self._below_clear = np.zeros(0, dtype=np.int64)
        self.grow(capacity)

    def grow(self, capacity: int) -> None:
        extra = capacity - len(self.level)
        if extra <= 0:
            return
        self.level = np.concatenate([self.level, np.zeros(extra, dtype=np.int8)])
        thresholds = (self.warning_m, self.critical_m, self.clear_m)
        self.warning_m, self.critical_m, self.clear_m = (
            np.concatenate([a, np.full(extra, np.nan)]) for a in thresholds
        )
        self._above_warning, self._above_critical, self._below_clear = (
            np.concatenate([a, np.zeros(extra, dtype=np.int64)])
            for a in (self._above_warning, self._above_critical, self._below_clear)
        )

    def start(self, slot: int, thresholds: Thresholds) -> None:
        """A new vehicle in `slot`: its thresholds, level ``ok``."""
        self.warning_m[slot] = thresholds.warning_m
        self.critical_m[slot] = thresholds.critical_m
        self.clear_m[slot] = thresholds.clear_m
        self.reset(slot)

    def reset(self, slot: int) -> None:
        """Back to ``ok`` without a level change (a new run)."""
        self.level[slot] = _OK
        self._above_warning[slot] = self._above_critical[slot] = self._below_clear[slot] = 0

    def update(self, slots: np.ndarray, peaks_m: np.ndarray) -> list[tuple[int, Transition]]:
        """One step for each of ``slots`` (distinct) with its forecast's peak."""
        aw = np.where(peaks_m > self.warning_m[slots], self._above_warning[slots] + 1, 0)
        ac = np.where(peaks_m > self.critical_m[slots], self._above_critical[slots] + 1, 0)
        bc = np.where(peaks_m < self.clear_m[slots], self._below_clear[slots] + 1, 0)
        level = self.level[slots]
        to_critical = (level != _CRITICAL) & (ac >= self.consecutive)
        to_warning = (level == _OK) & (aw >= self.consecutive) & ~to_critical
        to_clear = (level != _OK) & (bc >= self.clear_consecutive) & ~to_critical & ~to_warning
        changed = np.flatnonzero(to_critical | to_warning | to_clear).tolist()
        out = []
        for i in changed:  # rare: a level change
            slot, peak = int(slots[i]), float(peaks_m[i])
            if to_critical[i]:
                self.level[slot] = _CRITICAL
                out.append((i, Transition("critical", peak, float(self.critical_m[slot]))))
            elif to_warning[i]:
                self.level[slot] = _WARNING
                out.append((i, Transition("warning", peak, float(self.warning_m[slot]))))
            else:  # a clear is a reset: back to ok, the counters start again from zero
                self.level[slot] = _OK
                aw[i] = ac[i] = bc[i] = 0
                out.append((i, Transition("clear", peak, float(self.clear_m[slot]))))
        self._above_warning[slots] = aw
        self._above_critical[slots] = ac
        self._below_clear[slots] = bc
        return out


@dataclass(frozen=True, eq=False)
class FleetPass:
    """One batched pass: the i-th forecast's sample (vehicle, run, time; a vehicle appears once per
    sample it had waiting, oldest first), the forecast ``forecasts_m[i]`` (rounded to
    `alerting.FORECAST_DECIMALS`) and the level changes as (i, `Transition`), in that order."""

    vehicles: list[int]
    run_ids: list[int]
    t_s: list[float]
    t_us: list[int]
    forecasts_m: np.ndarray  # (B, horizon) float64
    transitions: list[tuple[int, Transition]]

    def __len__(self) -> int:
        return len(self.vehicles)


@dataclass
class FleetTracker:
    """Windows and alert states of the vehicles served, in arrays; times are the caller's clock (s).

    Every sample is forecast (docs/design.md §6: a forecast per telemetry sample), also when several of
    one vehicle's samples arrive between two passes (the service fell behind for a moment): each
    vehicle's ring holds ``lookback + backlog`` rows, so that the window ending at each of its last
    ``backlog + 1`` samples is still there, and a pass forecasts them all, oldest first, stepping the
    alert state once per forecast in sample order — what a pass after every single sample would do.
    A sample whose window was overwritten before a pass (more than ``backlog`` newer samples of its
    vehicle) is skipped and counted in `skipped`.
    """

    lookback: int
    n_features: int
    thresholds_for: Callable[[int], Thresholds]
    consecutive: int = 3
    clear_consecutive: int | None = None  # None: consecutive
    vehicles: frozenset[int] = frozenset()  # empty: every vehicle
    capacity: int = 64  # slots to start with; doubled when full
    backlog: int = 10  # newer samples a sample may wait behind before it is skipped
    skipped: int = 0  # samples not forecast: their window was overwritten before a pass
    _slot_of: dict[int, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.backlog < 0:
            raise ValueError(f"backlog must be >= 0, got {self.backlog}")
        self._ring = self.lookback + self.backlog  # rows per vehicle
        n = self.capacity
        self._rows = np.zeros((n, self._ring, self.n_features), dtype=np.float32)
        self._alerts = FleetAlerts(n, consecutive=self.consecutive, clear_consecutive=self.clear_consecutive)
        self._vehicle = [0] * n  # per slot (0: free)
        self._pushes = [0] * n  # rows written since the slot was taken; row i lives at i % ring
        self._segment = [0] * n  # the push index at which the current window began (a reset)
        self._run_id: list[int | None] = [None] * n
        self._t_us: list[int | None] = [None] * n
        self._seq: list[int | None] = [None] * n
        # per slot, in sample order: (push index, run_id, t_s, t_us) of a sample to forecast, or None
        # for an alert reset (a new run) that must wait until the samples before it are forecast
        self._events: list[list[tuple[int, int, float, int] | None]] = [[] for _ in range(n)]
        self._last_seen = np.full(n, np.inf)  # a free slot is never silent
        self._pending: set[int] = set()  # slots with events
        self._free = list(range(n - 1, -1, -1))
        self._offsets = np.arange(self.lookback)
        self._batch = np.zeros((0, self.n_features), dtype=np.float32)

    def __contains__(self, vehicle: int) -> bool:
        return vehicle in self._slot_of

    @property
    def served(self) -> list[int]:
        return sorted(self._slot_of)

    def _grow(self) -> None:
        old, n = self.capacity, 2 * self.capacity
        self._rows = np.concatenate([self._rows, np.zeros_like(self._rows)])
        self._alerts.grow(n)
        for name in ("_vehicle", "_pushes", "_segment"):
            getattr(self, name).extend([0] * old)
        for name in ("_run_id", "_t_us", "_seq"):
            getattr(self, name).extend([None] * old)
        self._events.extend([] for _ in range(old))
        self._last_seen = np.concatenate([self._last_seen, np.full(old, np.inf)])
        self._free = list(range(n - 1, old - 1, -1))
        self.capacity = n

    def _start(self, vehicle: int) -> int:
        if not self._free:
            self._grow()
        slot = self._free.pop()
        self._slot_of[vehicle] = slot
        self._vehicle[slot] = vehicle
        self._pushes[slot] = self._segment[slot] = 0
        self._run_id[slot] = self._t_us[slot] = self._seq[slot] = None
        self._events[slot] = []
        self._alerts.start(slot, self.thresholds_for(vehicle))
        return slot

    def add(self, sample: TelemetryRow, now_s: float) -> PushResult | None:
        """Add one sample (a checked row: `decoding.RowDecoder`); None if the vehicle is not served."""
        vehicle = sample.vehicle
        if self.vehicles and vehicle not in self.vehicles:
            return None
        slot = self._slot_of.get(vehicle)
        if slot is None:
            slot = self._start(vehicle)
        self._last_seen[slot] = now_s
        run_id, t_us, seq = sample.run_id, sample.t_us, sample.seq
        last_t_us, last_seq = self._t_us[slot], self._seq[slot]
        pushes = self._pushes[slot]
        result = PushResult.ADDED
        if self._run_id[slot] is not None and (
            run_id != self._run_id[slot]
            or t_us < (last_t_us or 0)
            or (last_seq is not None and seq < last_seq)
        ):
            self._segment[slot] = pushes  # the window restarts with this sample
            if self._events[slot]:
                self._events[slot].append(None)  # reset after the samples before it are forecast
            else:
                self._alerts.reset(slot)
            result = PushResult.RESET
        elif last_t_us is not None and t_us == last_t_us:
            return PushResult.DUPLICATE
        self._rows[slot, pushes % self._ring] = sample.row
        self._pushes[slot] = pushes + 1
        self._run_id[slot], self._t_us[slot], self._seq[slot] = run_id, t_us, seq
        if pushes + 1 - self._segment[slot] >= self.lookback:  # a full window
            self._events[slot].append((pushes, run_id, sample.t_s, t_us))
            self._pending.add(slot)
        elif self._events[slot]:
            self._pending.add(slot)
        return result

    def skip_pending(self) -> None:
        """Forget the samples waiting for a forecast (after a pass that could not forecast them); alert
        resets waiting behind them are done."""
        for slot in self._pending:
            if None in self._events[slot]:
                self._alerts.reset(slot)
            self._events[slot] = []
        self._pending.clear()

    def expire(self, now_s: float, timeout_s: float) -> list[int]:
        """Drop the vehicles silent for more than `timeout_s`; returns their ids."""
        if not self._slot_of:
            return []
        silent = np.flatnonzero(now_s - self._last_seen > timeout_s).tolist()
        gone = [self._vehicle[s] for s in silent if self._vehicle[s]]
        for vehicle in gone:
            slot = self._slot_of.pop(vehicle)
            self._vehicle[slot] = 0
            self._last_seen[slot] = np.inf  # never silent while free
            self._pending.discard(slot)
            self._events[slot] = []
            self._free.append(slot)
        return sorted(gone)

    def forecast(self, model: OnlineForecaster) -> FleetPass | None:
        """Forecast every sample waiting (and with a full window) in one `model.forecast` call, and step
        the alert states in sample order; None when there is none. Clears what is pending."""
        slots: list[int] = []  # per forecast: its slot, push index, identity, round, reset before it
        ends: list[int] = []
        ids: list[tuple[int, int, float, int]] = []
        rounds: list[int] = []
        resets: list[bool] = []
        trailing: list[int] = []  # slots whose last event is a reset
        ring, oldest_ok = self._ring, self._ring - self.lookback
        for slot in sorted(self._pending, key=self._vehicle.__getitem__):
            events, self._events[slot] = self._events[slot], []
            newest = self._pushes[slot] - 1
            r, reset = 0, False
            for event in events:
                if event is None:
                    reset = True
                    continue
                if newest - event[0] > oldest_ok:  # its window's first rows were overwritten
                    self.skipped += 1
                    continue
                slots.append(slot)
                ends.append(event[0])
                ids.append((self._vehicle[slot], event[1], event[2], event[3]))
                rounds.append(r)
                resets.append(reset)
                r, reset = r + 1, False
            if reset:
                trailing.append(slot)
        self._pending.clear()
        if not slots:
            for slot in trailing:
                self._alerts.reset(slot)
            return None
        n, lookback = len(slots), self.lookback
        if len(self._batch) < n * lookback:
            self._batch = np.zeros((2 * n * lookback, self.n_features), dtype=np.float32)
        slot_a = np.array(slots, dtype=np.intp)
        first = np.array(ends, dtype=np.intp) - (lookback - 1)
        index = (first[:, None] + self._offsets) % ring + slot_a[:, None] * ring
        np.take(
            self._rows.reshape(-1, self.n_features), index.ravel(), axis=0, out=self._batch[: n * lookback]
        )
        windows = self._batch[: n * lookback].reshape(n, lookback, self.n_features)
        try:
            forecasts = rounded_forecasts(model.forecast(windows))
        except BaseException:  # the pass is lost (the service counts it); its new runs still begin
            for slot in {slots[i] for i in range(n) if resets[i]} | set(trailing):
                self._alerts.reset(slot)
            raise
        transitions = self._step_alerts(slot_a, forecasts, np.array(rounds), np.array(resets))
        for slot in trailing:
            self._alerts.reset(slot)
        vehicles, run_ids, t_s, t_us = (list(column) for column in zip(*ids, strict=True))
        return FleetPass(vehicles, run_ids, t_s, t_us, forecasts, transitions)

    def _step_alerts(
        self, slots: np.ndarray, forecasts_m: np.ndarray, rounds: np.ndarray, resets: np.ndarray
    ) -> list[tuple[int, Transition]]:
        """The hysteresis for every forecast, round by round (a slot's r-th waiting sample in round r)."""
        peaks = forecasts_m.max(axis=1)
        if not rounds.any() and not resets.any():  # the usual pass: one sample per vehicle
            return self._alerts.update(slots, peaks)
        out: list[tuple[int, Transition]] = []
        for r in range(int(rounds.max()) + 1):
            members = np.flatnonzero(rounds == r)
            for i in members[resets[members]].tolist():
                self._alerts.reset(int(slots[i]))
            out += [(int(members[j]), tr) for j, tr in self._alerts.update(slots[members], peaks[members])]
        out.sort(key=lambda item: item[0])
        return out
