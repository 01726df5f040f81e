"""The LSTM model: a tiny net overfits a tiny series; hyper-parameter bounds; normalisation from training only."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch

from predictor_service.baselines import LinearAR
from predictor_service.data import Series, WindowSet
from predictor_service.model import HyperParams, fit_highway, make_net, predict, train_lstm

torch.set_num_threads(1)


def _series(y: np.ndarray, key: int = 1) -> Series:
    return Series((1, key, 0), {"err_norm_m": y})


def test_a_tiny_lstm_overfits_a_tiny_series_within_seconds() -> None:
    t = np.arange(300) * 0.02
    y = 0.5 + 0.3 * np.sin(2 * np.pi * 0.8 * t) * np.exp(-0.2 * t)
    windows = WindowSet.build([_series(y)], features=("err_norm_m",), lookback=20, horizon=5)
    hp = HyperParams(
        hidden_size=16, lookback=20, learning_rate=1e-2, epochs=20, windows_per_epoch=256, batch_size=32
    )
    start = time.monotonic()
    result = train_lstm(windows, hp, seed=0)
    elapsed = time.monotonic() - start
    assert result.losses[0] / min(result.losses[-5:]) >= 10
    assert elapsed < 20
    assert not result.truncated


def test_training_is_reproducible_with_the_seed() -> None:
    y = np.sin(np.arange(200) * 0.1)
    windows = WindowSet.build([_series(y)], features=("err_norm_m",), lookback=10, horizon=3)
    hp = HyperParams(hidden_size=8, lookback=10, epochs=2, windows_per_epoch=64)
    a, b = train_lstm(windows, hp, seed=7), train_lstm(windows, hp, seed=7)
    assert a.losses == b.losses
    x = windows.x()
    np.testing.assert_array_equal(predict(a.net, x), predict(b.net, x))


def test_normalisation_comes_from_the_training_windows_only() -> None:
    y_train = np.linspace(0.0, 1.0, 200)
    windows = WindowSet.build([_series(y_train)], features=("err_norm_m",), lookback=10, horizon=3)
    result = train_lstm(
        windows, HyperParams(hidden_size=8, lookback=10, epochs=1, windows_per_epoch=32), seed=0
    )
    assert float(result.net.feature_mean[0]) == pytest.approx(y_train.mean(), rel=1e-5)
    assert float(result.net.feature_std[0]) == pytest.approx(y_train.std(), rel=1e-4)
    assert float(result.net.target_scale) == pytest.approx(y_train.std(), rel=1e-5)


def test_the_head_forecasts_last_value_plus_a_change() -> None:
    hp = HyperParams(hidden_size=8, lookback=10)
    net = make_net(hp, horizon=4, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        net.head.weight.zero_()
        net.head.bias.zero_()
    x = np.random.default_rng(0).random((5, 10, 1)).astype(np.float32)
    np.testing.assert_allclose(predict(net, x), np.repeat(x[:, -1, :], 4, axis=1), rtol=1e-6)


def test_the_highway_alone_is_the_linear_ar_fit() -> None:
    """With the head zeroed, a net whose highway is fitted forecasts what the linear AR baseline does."""
    rng = np.random.default_rng(3)
    y = 0.2 + 0.1 * np.sin(np.arange(400) * 0.07) + rng.normal(0, 0.01, 400)
    series = [_series(y)]
    windows = WindowSet.build(series, features=("err_norm_m",), lookback=12, horizon=5)
    hp = HyperParams(hidden_size=8, lookback=12, highway=True)
    net = make_net(hp, horizon=5, generator=torch.Generator().manual_seed(0))
    net.set_normalisation(np.array([y.mean()]), np.array([y.std()]), 0.5 * y.std())
    fit_highway(net, windows, ridge=0.0)
    with torch.no_grad():
        net.head.weight.zero_()
        net.head.bias.zero_()
    linear = LinearAR(orders=(12,), ridge=0.0)
    linear.fit(series, horizon=5)
    x = windows.x()
    np.testing.assert_allclose(predict(net, x), linear.predict(x), atol=2e-5)


def test_training_with_the_highway_starts_from_the_linear_fit_and_improves_on_it() -> None:
    t = np.arange(400) * 0.02  # a square wave: no linear AR fits its edges
    y = 0.5 + 0.5 * np.sign(np.sin(2 * np.pi * 0.5 * t)) + 0.1 * np.sin(7 * t)
    windows = WindowSet.build([_series(y)], features=("err_norm_m",), lookback=20, horizon=5)
    hp = HyperParams(
        hidden_size=8, lookback=20, learning_rate=3e-3, epochs=5, windows_per_epoch=128, highway=True
    )
    a, b = train_lstm(windows, hp, seed=1), train_lstm(windows, hp, seed=1)
    assert a.losses == b.losses and a.net.highway is not None and a.net.ar_order == 20
    assert not a.net.highway.weight.requires_grad  # the linear fit is held fixed
    np.testing.assert_array_equal(predict(a.net, windows.x()), predict(b.net, windows.x()))
    assert all(math.isfinite(v) for v in a.losses) and a.losses[-1] < a.losses[0]


def test_time_limit_on_the_callers_clock_truncates() -> None:
    windows = WindowSet.build(
        [_series(np.sin(np.arange(300) * 0.1))], features=("err_norm_m",), lookback=10, horizon=2
    )
    now = [0.0]

    def clock() -> float:
        now[0] += 1.0
        return now[0]

    hp = HyperParams(hidden_size=8, lookback=10, epochs=50, windows_per_epoch=64)
    result = train_lstm(windows, hp, seed=0, time_limit_s=3.0, clock=clock)
    assert result.truncated and len(result.losses) < 50


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"hidden_size": 65}, "hidden_size must be in [8, 64], got 65"),
        ({"num_layers": 3}, "num_layers must be in [1, 2], got 3"),
        ({"lookback": 9}, "lookback must be in [10, 100], got 9"),
        ({"lookback": 20.0}, "lookback must be an integer, got 20.0"),
        ({"learning_rate": 1.0}, "learning_rate must be in [0.0001, 0.03], got 1.0"),
        ({"highway": 1}, "highway must be true or false, got 1"),
        (
            {"features": "gps"},
            "features must be one of err_norm, err, err_vel, err_mass, err_adaptive, err_tilt, err_tilt_smc, got 'gps'",
        ),
    ],
)
def test_hyper_parameter_bounds(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError) as info:
        HyperParams(**kwargs)
    assert str(info.value) == message
