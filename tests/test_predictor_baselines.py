"""One contract test over every TrainableForecaster: persistence, linear AR, ridge, LSTM, PSO-LSTM, random LSTM."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch

from predictor_service import data
from predictor_service.baselines import LinearAR, Persistence, Ridge
from predictor_service.lstm import Lstm, SearchedLstm
from predictor_service.model import HyperParams
from predictor_service.pso import Dimension, PsoOptions
from predictor_service.trainable import TrainableForecaster, evaluate

torch.set_num_threads(1)
HORIZON = 8
TINY = HyperParams(hidden_size=8, lookback=15, epochs=2, windows_per_epoch=64, batch_size=32)
SPACE = (Dimension("hidden_size", 8, 10, kind="int"), Dimension("lookback", 10, 20, kind="int"))


def _series() -> tuple[list[data.Series], list[data.Series]]:
    rng = np.random.default_rng(0)
    train, test = [], []
    for k in range(3):
        t = np.arange(400) * 0.02
        y = 0.2 + 0.1 * np.sin(2 * np.pi * (0.3 + 0.1 * k) * t) + rng.normal(0, 0.002, len(t))
        cols = {"err_norm_m": y, "err_enu_m_0": y * 0.5, "err_enu_m_1": -y * 0.2, "err_enu_m_2": y * 0.1}
        full = data.Series((1, k, 0), cols)
        train.append(full.sliced(280))
        test.append(data.Series((1, k, 0), cols, 280))
    return train, test


FACTORIES: dict[str, Callable[[], TrainableForecaster]] = {
    "persistence": Persistence,
    "linear-ar": lambda: LinearAR(orders=(5, 10, 30)),
    "ridge": lambda: Ridge(features="err", lookbacks=(5, 12), alphas=(1e-4, 1e-1)),
    "lstm": lambda: Lstm(TINY, seed=1),
    "pso-lstm": lambda: SearchedLstm(
        method="pso",
        rng=np.random.default_rng(0),
        options=PsoOptions(particles=2, iterations=1),
        base=TINY,
        space=SPACE,
    ),
    "random-lstm": lambda: SearchedLstm(
        method="random", rng=np.random.default_rng(0), candidates=2, base=TINY, space=SPACE
    ),
}


@pytest.mark.parametrize("name", FACTORIES)
def test_forecaster_contract(name: str) -> None:
    train, test = _series()
    snapshot = [s.target.copy() for s in train]
    model = FACTORIES[name]()
    if name != "persistence":
        with pytest.raises(RuntimeError, match=r"predict\(\) before fit\(\)"):
            model.predict(np.zeros((1, 20, 1), dtype=np.float32))
    model.fit(train, horizon=HORIZON)
    assert isinstance(model, TrainableForecaster)  # (searched models know their lookback only once fitted)
    assert all(np.array_equal(a, s.target) for a, s in zip(snapshot, train, strict=True))  # inputs untouched
    assert 1 <= model.lookback <= data.MAX_LOOKBACK
    assert model.feature_columns[0] == data.TARGET
    forecast = evaluate(model, test, horizon=HORIZON)
    assert forecast.y_pred.shape == forecast.y_true.shape == (3 * (120 - HORIZON + 1), HORIZON)
    assert np.all(np.isfinite(forecast.y_pred))
    # batched and one-by-one forecasts agree
    w = data.WindowSet.build(test, features=model.feature_columns, lookback=model.lookback, horizon=HORIZON)
    x = w.x()[:5]
    one_by_one = np.concatenate([model.predict(x[i : i + 1]) for i in range(5)])
    np.testing.assert_allclose(model.predict(x), one_by_one, rtol=1e-5, atol=1e-6)
    # a second model from the same factory forecasts the same (explicit seeds, no global state)
    twin = FACTORIES[name]()
    twin.fit(train, horizon=HORIZON)
    np.testing.assert_array_equal(twin.predict(x), model.predict(x))


def test_every_model_is_scored_on_the_same_targets() -> None:
    train, test = _series()
    truths = []
    for name in ("persistence", "linear-ar", "lstm"):
        model = FACTORIES[name]()
        model.fit(train, horizon=HORIZON)
        truths.append(evaluate(model, test, horizon=HORIZON).y_true)
    assert all(np.array_equal(truths[0], t) for t in truths)


def test_linear_ar_recovers_an_autoregression_exactly() -> None:
    y = np.zeros(300)
    y[:2] = [1.0, 0.5]
    for k in range(2, 300):
        y[k] = 1.6 * y[k - 1] - 0.8 * y[k - 2] + 0.1
    model = LinearAR(orders=(2,), ridge=0.0)
    model.fit([data.Series((1, 1, 0), {"err_norm_m": y})], horizon=1)
    x = y[None, 100:102, None]
    assert model.predict(x)[0, 0] == pytest.approx(y[102], abs=1e-8)


def test_random_search_trains_as_many_candidates_as_asked() -> None:
    train, _ = _series()
    model = FACTORIES["random-lstm"]()
    result = model.search(train, horizon=HORIZON)
    assert result.evaluations == 2 and len(result.trials) == 2


def test_linear_ar_picks_its_order_on_the_validation_slice() -> None:
    train, _ = _series()
    model = LinearAR(orders=(1, 30))
    model.fit(train, horizon=HORIZON)
    assert set(model.validation_rmse) == {1, 30}
    assert model.order == min(model.validation_rmse, key=model.validation_rmse.get)
    assert model.coef is not None and model.coef.shape == (model.order + 1, HORIZON)


def test_ridge_picks_lookback_and_alpha_on_the_validation_slice_only() -> None:
    train, test = _series()
    model = Ridge(features="err", lookbacks=(5, 12), alphas=(1e-4, 1e-1))
    model.fit(train, horizon=HORIZON)
    assert set(model.validation_rmse) == {f"L={n}, alpha={a:g}" for n in (5, 12) for a in (1e-4, 1e-1)}
    chosen = min(model.validation_rmse, key=model.validation_rmse.get)
    assert chosen == f"L={model.lookback}, alpha={model.alpha:g}"
    # the choice reads the training series only: the test series can be anything
    poisoned = [data.Series(s.key, {k: np.full_like(v, np.nan) for k, v in s.columns.items()}, s.score_from)
                for s in test]  # fmt: skip
    twin = Ridge(features="err", lookbacks=(5, 12), alphas=(1e-4, 1e-1))
    twin.fit(train, horizon=HORIZON)
    assert twin.validation_rmse == model.validation_rmse
    assert np.all(np.isnan(evaluate(twin, poisoned, horizon=HORIZON).y_pred))


def test_ridge_without_penalty_recovers_a_linear_map_of_the_window() -> None:
    y = np.zeros(400)
    y[:2] = [1.0, 0.5]
    for k in range(2, 400):
        y[k] = 1.6 * y[k - 1] - 0.8 * y[k - 2] + 0.1
    model = Ridge(features="err_norm", lookbacks=(2,), alphas=(0.0,))
    model.fit([data.Series((1, 1, 0), {"err_norm_m": y})], horizon=1)
    assert model.predict(y[None, 100:102, None])[0, 0] == pytest.approx(y[102], abs=1e-8)
