"""The training-time forecaster contract, `TrainableForecaster`, and `evaluate`, which scores any of them.

A `TrainableForecaster` is fitted on training series and forecasts the next ``horizon`` target samples
from windows ``(N, lookback, F)`` of its own ``feature_columns`` (feature 0 is always the target). The
baselines (`predictor_service.baselines`) and the LSTMs (`predictor_service.lstm`) are all first-class
implementations. (The online service's contract is `alerting.OnlineForecaster`: a loaded model that
only forecasts.)

`evaluate` scores any forecaster on series at the origins every model shares (t >= MAX_LOOKBACK-1), so
all models are scored on the same targets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from predictor_service.data import MAX_LOOKBACK, Series, WindowSet

__all__ = ["Forecast", "TrainableForecaster", "evaluate", "not_fitted"]


@runtime_checkable
class TrainableForecaster(Protocol):
    """fit(train series, horizon) then predict(windows (N, lookback, F)) -> (N, horizon)."""

    name: str

    @property
    def lookback(self) -> int: ...

    @property
    def feature_columns(self) -> tuple[str, ...]: ...

    def fit(self, train: Sequence[Series], *, horizon: int) -> None: ...

    def predict(self, x: np.ndarray) -> np.ndarray: ...


def not_fitted(name: str) -> RuntimeError:
    """The error of `predict` before `fit`."""
    return RuntimeError(f"{name}: predict() before fit()")


@dataclass(frozen=True, eq=False)
class Forecast:
    y_true: np.ndarray  # (N, H)
    y_pred: np.ndarray  # (N, H)
    rows: np.ndarray  # (N, 2): each window origin as (series index, sample index in that series)


def evaluate(
    forecaster: TrainableForecaster,
    series: Sequence[Series],
    *,
    horizon: int,
    min_origin: int = MAX_LOOKBACK - 1,
) -> Forecast:
    """Forecasts at every shared origin of ``series`` (targets from each series' ``score_from`` on)."""
    windows = WindowSet.build(
        series, features=forecaster.feature_columns, lookback=forecaster.lookback, horizon=horizon,
        min_origin=min_origin,
    )  # fmt: skip
    starts = np.concatenate([[0], np.cumsum([len(s) for s in series])[:-1]]).astype(np.int64)
    which = windows.row_series[windows.origins]
    rows = np.stack([which, windows.origins - starts[which]], axis=1)
    if len(windows) == 0:
        empty = np.zeros((0, horizon))
        return Forecast(empty, empty, rows)
    return Forecast(windows.y(), forecaster.predict(windows.x()), rows)
