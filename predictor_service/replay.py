"""Offline replay of the online alert logic over a recorded flight, and the alert lead time.

`replay` runs what `quav predictor` does for one vehicle — a window of the last ``lookback`` samples,
one forecast per new sample once the window is full, the hysteresis of `alerting.AlertState` on each
forecast's peak — over a whole recorded flight at once, forecasting every window in large batches.
It is the fast path of `alerting.VehicleTracker` + `alerting.forecast_pending` (the slow reference it
is tested against, sample by sample) and is used to choose and check models (``quav train`` reports,
`benchmarks/alerts.py`) without starting processes.

`lead_time_s` is the issue's figure: the sim time at which the error first crosses the warning
threshold (at or after ``after_s``) minus the sim time at which the alert active at that moment was
raised (positive = early); when no alert is active at the crossing, the first one raised after it
(a negative lead); None when none is raised at all or the error never crosses.

Nothing here touches zenoh, clocks or files.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from predictor_service.alerting import AlertState, OnlineForecaster, Thresholds, Transition, rounded_forecasts

__all__ = ["ReplayResult", "crossing_time_s", "false_alerts", "lead_time_s", "replay"]


@dataclass(frozen=True, eq=False)
class ReplayResult:
    """The forecasts of one replayed flight and the alert level changes they caused."""

    t_s: np.ndarray  # (N,) sim time of each forecast (its window's last sample)
    forecasts_m: np.ndarray  # (N, horizon)
    transitions: tuple[tuple[float, Transition], ...]  # (sim time, level change), in time order

    @property
    def peak_pred_m(self) -> np.ndarray:
        return self.forecasts_m.max(axis=1) if len(self.forecasts_m) else np.zeros(0)

    def raised(self) -> list[tuple[float, Transition]]:
        """The transitions that raise an alert (``warning`` or ``critical``)."""
        return [(t, tr) for t, tr in self.transitions if tr.level != "clear"]


def replay(
    columns: Mapping[str, np.ndarray],
    t_s: np.ndarray,
    model: OnlineForecaster,
    *,
    thresholds: Thresholds,
    consecutive: int,
    clear_consecutive: int | None = None,
    batch: int = 2048,
) -> ReplayResult:
    """Replay one flight (``columns``: at least the model's features, one row per telemetry sample,
    in time order, one run) through the windows, the model and the hysteresis."""
    features = tuple(model.features)
    missing = [f for f in features if f not in columns]
    if missing:
        raise ValueError(f"the flight has no column {', '.join(missing)}")
    rows = np.stack([np.asarray(columns[f], dtype=np.float32) for f in features], axis=1)
    t = np.asarray(t_s, dtype=np.float64)
    if len(rows) != len(t):
        raise ValueError(f"{len(rows)} feature rows but {len(t)} times")
    lookback = model.lookback
    origins = np.arange(lookback - 1, len(rows))
    forecasts = np.zeros((len(origins), model.horizon), dtype=np.float64)
    offsets = np.arange(-lookback + 1, 1)
    for b in range(0, len(origins), batch):
        index = origins[b : b + batch, None] + offsets
        forecasts[b : b + batch] = rounded_forecasts(model.forecast(rows[index]))
    state = AlertState(thresholds, consecutive=consecutive, clear_consecutive=clear_consecutive)
    transitions: list[tuple[float, Transition]] = []
    for k, origin in enumerate(origins):
        tr = state.update(float(max(forecasts[k])))
        if tr is not None:
            transitions.append((float(t[origin]), tr))
    return ReplayResult(t[origins], forecasts, tuple(transitions))


def crossing_time_s(
    t_s: np.ndarray, err_m: np.ndarray, *, threshold_m: float, after_s: float = 0.0
) -> float | None:
    """The first sim time at or after ``after_s`` at which ``err_m`` exceeds ``threshold_m``."""
    t = np.asarray(t_s, dtype=np.float64)
    above = (np.asarray(err_m, dtype=np.float64) > threshold_m) & (t >= after_s)
    return float(t[np.argmax(above)]) if above.any() else None


def lead_time_s(
    t_s: np.ndarray,
    err_m: np.ndarray,
    transitions: Sequence[tuple[float, Transition]],
    *,
    threshold_m: float,
    after_s: float = 0.0,
) -> float | None:
    """Crossing time minus the raise time of the alert active then (see the module doc); None if the
    error never crosses after ``after_s`` or no alert is raised."""
    crossing = crossing_time_s(t_s, err_m, threshold_m=threshold_m, after_s=after_s)
    if crossing is None:
        return None
    active: float | None = None
    for t, tr in transitions:
        if t > crossing:
            if active is None and tr.level != "clear":
                return crossing - t
            break
        if tr.level == "clear":
            active = None
        elif active is None:
            active = t
    return None if active is None else crossing - active


def false_alerts(
    t_s: np.ndarray,
    err_m: np.ndarray,
    transitions: Sequence[tuple[float, Transition]],
    *,
    threshold_m: float,
    within_s: float,
) -> list[float]:
    """The raise times of alerts after which the error does not exceed ``threshold_m`` within
    ``within_s`` (nor exceeds it at the raise)."""
    t = np.asarray(t_s, dtype=np.float64)
    err = np.asarray(err_m, dtype=np.float64)
    out = []
    for raised_at, tr in transitions:
        if tr.level == "clear":
            continue
        span = (t >= raised_at - 1e-9) & (t <= raised_at + within_s)
        if not np.any(err[span] > threshold_m):
            out.append(raised_at)
    return out
