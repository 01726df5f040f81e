"""The baselines the LSTMs are measured against, each a `trainable.TrainableForecaster`:

- `Persistence`: ŷ[t+h] = y[t].
- `LinearAR`: the paper's "linear predictive fitting": a direct multi-step linear autoregression
  ŷ[t+h] = a_h·(y[t-p+1..t], 1), least squares per step h (a tiny ridge keeps it well posed); the
  order p may be chosen on the validation slice.

The paper's plain LSTM baseline is `lstm.Lstm` with ``HyperParams()``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from predictor_service import metrics
from predictor_service.data import MAX_LOOKBACK, TARGET, Series, WindowSet, validation_split
from predictor_service.trainable import evaluate, not_fitted

__all__ = ["LinearAR", "Persistence"]


class Persistence:
    """ŷ[t+h] = y[t] for every step h."""

    def __init__(self, *, name: str = "persistence") -> None:
        self.name = name
        self._horizon: int | None = None

    @property
    def lookback(self) -> int:
        return 1

    @property
    def feature_columns(self) -> tuple[str, ...]:
        return (TARGET,)

    def fit(self, train: Sequence[Series], *, horizon: int) -> None:
        self._horizon = horizon

    def predict(self, x: np.ndarray) -> np.ndarray:
        if self._horizon is None:
            raise not_fitted(self.name)
        last = np.asarray(x[:, -1, 0], dtype=np.float64)
        return np.repeat(last[:, None], self._horizon, axis=1)


class LinearAR:
    """Direct multi-step linear autoregression on the target, least squares.

    With several ``orders``, the order is chosen by RMSE on the validation slice of the training part
    (the same slice as the LSTM search), then the fit is redone on the whole training part.
    """

    def __init__(
        self,
        *,
        orders: Sequence[int] = (20,),
        ridge: float = 1e-6,
        validation_fraction: float = 0.2,
        name: str = "linear-ar",
    ) -> None:
        if not orders:
            raise ValueError("orders must name at least one order")
        for order in orders:
            if not 1 <= order <= MAX_LOOKBACK:
                raise ValueError(f"order must be in [1, {MAX_LOOKBACK}], got {order}")
        self.name = name
        self.orders = tuple(orders)
        self.order = self.orders[0]
        self.ridge = ridge
        self.validation_fraction = validation_fraction
        self.validation_rmse: dict[int, float] = {}
        self.coef: np.ndarray | None = None  # (order + 1, horizon)

    @property
    def lookback(self) -> int:
        return self.order

    @property
    def feature_columns(self) -> tuple[str, ...]:
        return (TARGET,)

    def _design(self, x: np.ndarray) -> np.ndarray:
        lags = np.asarray(x[:, :, 0], dtype=np.float64)
        return np.concatenate([lags, np.ones((len(lags), 1))], axis=1)

    def _solve(self, train: Sequence[Series], order: int, horizon: int) -> np.ndarray:
        windows = WindowSet.build(train, features=(TARGET,), lookback=order, horizon=horizon)
        if len(windows) == 0:
            raise ValueError(f"{self.name}: no training windows (order {order}, horizon {horizon})")
        a = self._design(windows.x())
        gram = a.T @ a + self.ridge * len(a) * np.eye(a.shape[1])
        return np.linalg.solve(gram, a.T @ windows.y())

    def fit(self, train: Sequence[Series], *, horizon: int) -> None:
        if len(self.orders) > 1:
            fit_part, val_part = validation_split(train, fraction=self.validation_fraction)
            for order in self.orders:
                self.order = order
                self.coef = self._solve(fit_part, order, horizon)
                forecast = evaluate(self, val_part, horizon=horizon)
                self.validation_rmse[order] = (
                    metrics.rmse(forecast.y_true, forecast.y_pred) if forecast.y_true.size else math.inf
                )
            self.order = min(self.orders, key=lambda o: self.validation_rmse[o])
        self.coef = self._solve(train, self.order, horizon)

    def predict(self, x: np.ndarray) -> np.ndarray:
        if self.coef is None:
            raise not_fitted(self.name)
        return self._design(x) @ self.coef
