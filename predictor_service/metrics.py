"""Forecast metrics (eqs. 64–66) and MASE, pure NumPy.

Every function takes arrays of the same shape (any shape: a multi-step forecast ``(N, H)`` is scored
over all N·H values) and ignores nothing: a NaN in the inputs gives NaN.

- MAE (eq. 64) = mean |ŷ − y|; RMSE (eq. 66) = sqrt(mean (ŷ − y)²).
- MAPE (eq. 65) = 100 % · mean |ŷ − y| / max(|y|, floor). Guard: the tracking-error norm is often close
  to zero (a converged controller), where eq. 65 explodes; the denominator is floored at ``floor``
  (default 0.01 m, about the estimator's noise), so a point with |y| < floor counts as an absolute error
  in units of ``floor``. Every point stays in the mean; with ``floor=0`` it is eq. 65 exactly (and inf
  where y = 0 and ŷ ≠ y).
- MASE = MAE / scale, with ``scale`` = the in-sample MAE of the persistence forecast at the same
  horizon on the training part (`persistence_scale`): the mean of |y[t+h] − y[t]| over the training
  part's origins t and steps h = 1..H, each training series on its own (never across a flight
  boundary). MASE < 1 beats persistence as it did in sample. A zero scale (a constant training
  series) makes MASE undefined: NaN.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["DEFAULT_MAPE_FLOOR_M", "Scores", "mae", "mape", "mase", "persistence_scale", "rmse", "score"]

DEFAULT_MAPE_FLOOR_M = 0.01


def _pair(y_true: np.ndarray, y_pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(y_true, dtype=np.float64)
    p = np.asarray(y_pred, dtype=np.float64)
    if t.shape != p.shape:
        raise ValueError(f"y_true and y_pred must have the same shape, got {t.shape} and {p.shape}")
    if t.size == 0:
        raise ValueError("cannot score an empty forecast")
    return t, p


def mae(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """(eq. 64) mean absolute error."""
    t, p = _pair(y_true, y_pred)
    return float(np.mean(np.abs(p - t)))


def rmse(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """(eq. 66) root mean square error."""
    t, p = _pair(y_true, y_pred)
    return float(np.sqrt(np.mean((p - t) ** 2)))


def mape(y_true: np.ndarray, y_pred: np.ndarray, *, floor: float = DEFAULT_MAPE_FLOOR_M) -> float:
    """(eq. 65) mean absolute percentage error, in percent, denominator max(|y|, floor)."""
    if not floor >= 0:
        raise ValueError(f"the MAPE floor must be >= 0, got {floor}")
    t, p = _pair(y_true, y_pred)
    err = np.abs(p - t)
    denom = np.maximum(np.abs(t), floor)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(err == 0, 0.0, err / denom)
    return float(100.0 * np.mean(ratio))


def persistence_scale(train_targets: Sequence[np.ndarray], horizon: int) -> float:
    """MASE's scale: in-sample MAE of persistence at horizon 1..``horizon`` on the training series."""
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    total = 0.0
    count = 0
    for series in train_targets:
        y = np.asarray(series, dtype=np.float64)
        origins = len(y) - horizon  # the same origins t for every step h
        if origins <= 0:
            continue
        for h in range(1, horizon + 1):
            diff = np.abs(y[h : h + origins] - y[:origins])
            total += float(diff.sum())
            count += diff.size
    if count == 0:
        raise ValueError(f"no training series is longer than the horizon ({horizon} samples)")
    return total / count


def mase(y_true: np.ndarray, y_pred: np.ndarray, *, scale: float) -> float:
    """MAE divided by ``scale`` (from `persistence_scale`); NaN when the scale is 0."""
    if not scale >= 0:
        raise ValueError(f"the MASE scale must be >= 0, got {scale}")
    value = mae(y_true, y_pred)
    return math.nan if scale == 0 else value / scale


@dataclass(frozen=True)
class Scores:
    mae: float
    rmse: float
    mape: float
    mase: float
    n: int  # scored values (windows × horizon steps)

    def as_dict(self) -> dict[str, float | int]:
        return {"mae": self.mae, "rmse": self.rmse, "mape": self.mape, "mase": self.mase, "n": self.n}


def score(
    y_true: np.ndarray, y_pred: np.ndarray, *, scale: float, mape_floor: float = DEFAULT_MAPE_FLOOR_M
) -> Scores:
    """All four metrics of one forecast."""
    t, p = _pair(y_true, y_pred)
    return Scores(mae(t, p), rmse(t, p), mape(t, p, floor=mape_floor), mase(t, p, scale=scale), int(t.size))
