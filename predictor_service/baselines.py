"""The baselines the LSTMs are measured against, each a `trainable.TrainableForecaster`:

- `Persistence`: ŷ[t+h] = y[t].
- `LinearAR`: the paper's "linear predictive fitting": a direct multi-step linear autoregression
  ŷ[t+h] = a_h·(y[t-p+1..t], 1), least squares per step h (a tiny ridge keeps it well posed); the
  order p may be chosen on the validation slice.
- `Ridge`: the tuned non-neural regressor on the LSTMs' own features: a direct multi-step ridge
  regression of the change y[t+h] − y[t] on the whole standardised window (lookback × features, and a
  bias), its lookback and regularisation chosen on the validation slice only.

The paper's plain LSTM baseline is `lstm.Lstm` with ``HyperParams()``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from predictor_service import metrics
from predictor_service.data import FEATURE_SETS, MAX_LOOKBACK, TARGET, Series, WindowSet, validation_split
from predictor_service.trainable import evaluate, not_fitted

__all__ = ["LinearAR", "Persistence", "Ridge"]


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


class Ridge:
    """Direct multi-step ridge regression on the flattened, standardised window of a feature set.

    ŷ[t+h] = y[t] + w_h·(z[t-L+1..t], 1), z the features standardised with the training part's mean and
    standard deviation; w_h minimises Σ (y[t+h] − y[t] − w_h·x)² + α·n·‖w_h‖² (n windows; the bias is
    not penalised). ``lookback`` L and α are chosen together by RMSE on the validation slice (the last
    ``validation_fraction`` of each training series, the slice the LSTM search uses), fitted on the
    rest; the chosen pair is then fitted on the whole training part. Normal equations accumulated in
    chunks of windows, so memory does not grow with the dataset.
    """

    def __init__(
        self,
        *,
        features: str = "err_norm",
        lookbacks: Sequence[int] = (10, 25, 50),
        alphas: Sequence[float] = (1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0),
        validation_fraction: float = 0.2,
        name: str = "ridge",
    ) -> None:
        if features not in FEATURE_SETS:
            raise ValueError(f"features must be one of {', '.join(FEATURE_SETS)}, got {features!r}")
        if not lookbacks or not alphas:
            raise ValueError("lookbacks and alphas must name at least one value each")
        for lookback in lookbacks:
            if not 1 <= lookback <= MAX_LOOKBACK:
                raise ValueError(f"lookback must be in [1, {MAX_LOOKBACK}], got {lookback}")
        for alpha in alphas:
            if not alpha >= 0:
                raise ValueError(f"alpha must be >= 0, got {alpha}")
        self.name = name
        self.features = features
        self.lookbacks = tuple(lookbacks)
        self.alphas = tuple(float(a) for a in alphas)
        self.validation_fraction = validation_fraction
        self.chosen_lookback = self.lookbacks[0]
        self.alpha = self.alphas[0]
        self.validation_rmse: dict[str, float] = {}  # "L=…, alpha=…" -> RMSE (m)
        self._mean: np.ndarray | None = None
        self._std: np.ndarray | None = None
        self.coef: np.ndarray | None = None  # (L·F + 1, horizon)

    @property
    def lookback(self) -> int:
        return self.chosen_lookback

    @property
    def feature_columns(self) -> tuple[str, ...]:
        return FEATURE_SETS[self.features]

    def _design(self, x: np.ndarray) -> np.ndarray:
        assert self._mean is not None and self._std is not None
        z = (np.asarray(x, dtype=np.float64) - self._mean) / self._std
        return np.concatenate([z.reshape(len(z), -1), np.ones((len(z), 1))], axis=1)

    def _normal_equations(
        self, train: Sequence[Series], lookback: int, horizon: int
    ) -> tuple[np.ndarray, np.ndarray, int]:
        windows = WindowSet.build(train, features=self.feature_columns, lookback=lookback, horizon=horizon)
        if len(windows) == 0:
            raise ValueError(f"{self.name}: no training windows (lookback {lookback}, horizon {horizon})")
        rows = windows.features.astype(np.float64)
        self._mean = rows.mean(axis=0)
        std = rows.std(axis=0)
        self._std = np.where(std > 1e-9, std, 1.0)
        dim = lookback * len(self.feature_columns) + 1
        gram = np.zeros((dim, dim))
        cross = np.zeros((dim, horizon))
        for b in range(0, len(windows), 8192):
            index = np.arange(b, min(b + 8192, len(windows)))
            a = self._design(windows.x(index))
            change = windows.y(index) - windows.target[windows.origins[index]][:, None]
            gram += a.T @ a
            cross += a.T @ change
        return gram, cross, len(windows)

    def _solve(self, gram: np.ndarray, cross: np.ndarray, n: int, alpha: float) -> np.ndarray:
        penalty = alpha * n * np.eye(len(gram))
        penalty[-1, -1] = 1e-9 * n  # the bias: not penalised (a tiny term keeps the system well posed)
        return np.linalg.solve(gram + penalty, cross)

    def fit(self, train: Sequence[Series], *, horizon: int) -> None:
        best = (math.inf, self.lookbacks[0], self.alphas[0])
        if len(self.lookbacks) * len(self.alphas) > 1:
            fit_part, val_part = validation_split(train, fraction=self.validation_fraction)
            for lookback in self.lookbacks:
                gram, cross, n = self._normal_equations(fit_part, lookback, horizon)
                self.chosen_lookback = lookback
                for alpha in self.alphas:
                    self.coef = self._solve(gram, cross, n, alpha)
                    forecast = evaluate(self, val_part, horizon=horizon)
                    value = (
                        metrics.rmse(forecast.y_true, forecast.y_pred) if forecast.y_true.size else math.inf
                    )
                    self.validation_rmse[f"L={lookback}, alpha={alpha:g}"] = value
                    if value < best[0]:
                        best = (value, lookback, alpha)
        _, self.chosen_lookback, self.alpha = best
        gram, cross, n = self._normal_equations(train, self.chosen_lookback, horizon)
        self.coef = self._solve(gram, cross, n, self.alpha)

    def predict(self, x: np.ndarray) -> np.ndarray:
        if self.coef is None:
            raise not_fitted(self.name)
        last = np.asarray(x[:, -1, 0], dtype=np.float64)
        out = np.empty((len(x), self.coef.shape[1]))
        for b in range(0, len(x), 8192):
            out[b : b + 8192] = self._design(x[b : b + 8192]) @ self.coef
        return last[:, None] + out
