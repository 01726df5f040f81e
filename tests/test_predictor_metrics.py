"""Metrics (eqs. 64–66), MAPE's floor guard and MASE's persistence scale, against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from predictor_service import metrics

Y = np.array([1.0, 2.0, 4.0, 0.5])
P = np.array([1.5, 1.0, 4.0, 1.0])  # errors 0.5, -1, 0, 0.5


def test_mae_rmse_by_hand() -> None:
    assert metrics.mae(Y, P) == pytest.approx((0.5 + 1 + 0 + 0.5) / 4)
    assert metrics.rmse(Y, P) == pytest.approx(math.sqrt((0.25 + 1 + 0 + 0.25) / 4))


def test_mape_by_hand_and_floor_inactive_above_it() -> None:
    expected = 100 * (0.5 / 1 + 1 / 2 + 0 / 4 + 0.5 / 0.5) / 4
    assert metrics.mape(Y, P) == pytest.approx(expected)  # every |y| >= 0.01 m: plain eq. 65
    assert metrics.mape(Y, P, floor=0) == pytest.approx(expected)


def test_mape_floor_guards_near_zero_targets() -> None:
    y = np.array([0.0, 0.001, 0.2])
    p = np.array([0.002, 0.003, 0.1])
    # denominators max(|y|, 0.01): 0.01, 0.01, 0.2
    assert metrics.mape(y, p) == pytest.approx(100 * (0.002 / 0.01 + 0.002 / 0.01 + 0.1 / 0.2) / 3)
    assert metrics.mape(y, p, floor=0) == math.inf  # eq. 65 unguarded explodes at y = 0
    assert metrics.mape(np.zeros(2), np.zeros(2), floor=0) == 0.0  # an exact forecast is 0 %, not NaN


def test_persistence_scale_by_hand_same_origins_per_step_and_per_series() -> None:
    a = np.array([0.0, 1.0, 3.0, 6.0])
    b = np.array([10.0, 10.0, 12.0])
    # horizon 2: a: origins 0,1 -> h=1: |1-0|,|3-1| ; h=2: |3-0|,|6-1|   b: origin 0 -> |10-10|, |12-10|
    expected = (1 + 2 + 3 + 5 + 0 + 2) / 6
    assert metrics.persistence_scale([a, b], 2) == pytest.approx(expected)
    # never across the boundary between the series: joining them would add |10-6| terms
    assert metrics.persistence_scale([np.concatenate([a, b])], 2) != pytest.approx(expected)


def test_mase_is_mae_over_scale_and_persistence_scores_one_in_sample() -> None:
    assert metrics.mase(Y, P, scale=0.25) == pytest.approx(metrics.mae(Y, P) / 0.25)
    y = np.array([0.0, 1.0, 3.0, 6.0, 4.0])
    scale = metrics.persistence_scale([y], 1)
    # persistence at horizon 1 on the same series scores exactly 1
    assert metrics.mase(y[1:], y[:-1], scale=scale) == pytest.approx(1.0)
    assert math.isnan(metrics.mase(Y, P, scale=0.0))


def test_scores_pool_a_multi_step_forecast() -> None:
    y = np.array([[1.0, 2.0], [3.0, 4.0]])
    p = np.array([[1.0, 3.0], [3.0, 2.0]])
    s = metrics.score(y, p, scale=1.0)
    assert (s.mae, s.n) == (pytest.approx(0.75), 4)
    assert s.rmse == pytest.approx(math.sqrt(5 / 4))


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda: metrics.mae(np.zeros(2), np.zeros(3)),
            "y_true and y_pred must have the same shape, got (2,) and (3,)",
        ),
        (lambda: metrics.rmse(np.zeros(0), np.zeros(0)), "cannot score an empty forecast"),
        (lambda: metrics.mape(Y, P, floor=-1), "the MAPE floor must be >= 0, got -1"),
        (
            lambda: metrics.persistence_scale([np.zeros(3)], 3),
            "no training series is longer than the horizon (3 samples)",
        ),
    ],
)
def test_metric_errors(call, message: str) -> None:
    with pytest.raises(ValueError) as info:
        call()
    assert str(info.value) == message
