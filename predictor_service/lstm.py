"""The LSTM forecasters, each a `trainable.TrainableForecaster` around `model.train_lstm`:

- `Lstm`: the LSTM with fixed hyper-parameters (``HyperParams()`` is the paper's plain LSTM).
- `SearchedLstm`: hyper-parameters searched by PSO (``method="pso"``, eqs. 18–19) or by random search
  with a given number of candidates; a candidate's fitness is its RMSE on the validation slice (the
  last part, in time, of every training series: `data.validation_split`) after training on the rest.
  The best candidate is then retrained on the whole training part. This is the PSO-LSTM.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from typing import Literal

import numpy as np

from predictor_service import metrics
from predictor_service.data import FEATURE_SETS, Series, WindowSet, validation_split
from predictor_service.model import BOUNDS, HyperParams, TrainResult, predict, train_lstm
from predictor_service.pso import Dimension, Evaluation, PsoOptions, PsoResult, minimise, random_search
from predictor_service.trainable import evaluate, not_fitted

__all__ = ["Lstm", "SearchedLstm", "default_space", "point_to_hyper_params"]


class Lstm:
    """The LSTM with fixed hyper-parameters, trained on the whole training part."""

    def __init__(
        self,
        hyper_params: HyperParams,
        *,
        seed: int = 0,
        time_limit_s: float | None = None,
        clock: Callable[[], float] | None = None,
        name: str = "lstm",
        deadline: float | None = None,
    ) -> None:
        self.name = name
        self.hyper_params = hyper_params
        self.seed = seed
        self.time_limit_s = time_limit_s
        self.clock = clock
        self.deadline = deadline  # a time on ``clock``: the run's safety stop
        self.result: TrainResult | None = None

    @property
    def lookback(self) -> int:
        return self.hyper_params.lookback

    @property
    def feature_columns(self) -> tuple[str, ...]:
        return self.hyper_params.feature_columns

    def fit(self, train: Sequence[Series], *, horizon: int) -> None:
        hp = self.hyper_params
        windows = WindowSet.build(train, features=hp.feature_columns, lookback=hp.lookback, horizon=horizon)
        self.result = train_lstm(
            windows, hp, seed=self.seed, time_limit_s=self.time_limit_s, clock=self.clock,
            deadline=self.deadline,
        )  # fmt: skip

    def predict(self, x: np.ndarray) -> np.ndarray:
        if self.result is None:
            raise not_fitted(self.name)
        return predict(self.result.net, x)


def default_space(feature_sets: Sequence[str] = ("err_norm",)) -> tuple[Dimension, ...]:
    """The searched hyper-parameters within docs/design.md §8's bounds (features only with several sets)."""
    space = [
        Dimension("hidden_size", *BOUNDS["hidden_size"], kind="int"),
        Dimension("num_layers", *BOUNDS["num_layers"], kind="int"),
        Dimension("lookback", *BOUNDS["lookback"], kind="int"),
        Dimension("learning_rate", *BOUNDS["learning_rate"], kind="log"),
        Dimension("epochs", 2, 40, kind="int"),
    ]
    if len(feature_sets) > 1:
        space.append(Dimension("features", 0, len(feature_sets) - 1, kind="int"))
    return tuple(space)


def point_to_hyper_params(
    point: Mapping[str, float | int], *, base: HyperParams, feature_sets: Sequence[str]
) -> HyperParams:
    """A search point as hyper-parameters; ``features`` is an index into ``feature_sets``."""
    values = dict(point)
    if "features" in values:
        values["features"] = feature_sets[int(values["features"])]
    return replace(base, **values)  # type: ignore[arg-type]


class SearchedLstm:
    """An LSTM whose hyper-parameters are searched by PSO or random search (see the module doc)."""

    def __init__(
        self,
        *,
        method: Literal["pso", "random"],
        rng: np.random.Generator,
        options: PsoOptions | None = None,
        candidates: int | None = None,
        feature_sets: Sequence[str] = ("err_norm",),
        base: HyperParams | None = None,
        seed: int = 0,
        validation_fraction: float = 0.2,
        candidate_time_limit_s: float | None = None,
        final_time_limit_s: float | None = None,
        clock: Callable[[], float] | None = None,
        on_evaluation: Callable[[Evaluation, float], None] | None = None,
        space: Sequence[Dimension] | None = None,
        name: str | None = None,
        deadline: float | None = None,
    ) -> None:
        if method == "random" and candidates is None:
            raise ValueError("random search needs a number of candidates")
        for fs in feature_sets:
            if fs not in FEATURE_SETS:
                raise ValueError(f"unknown feature set {fs!r}")
        self.name = name or ("pso-lstm" if method == "pso" else "random-lstm")
        self.method = method
        self.rng = rng
        self.options = options or PsoOptions()
        self.candidates = candidates
        self.feature_sets = tuple(feature_sets)
        self.base = base or HyperParams()
        if len(self.feature_sets) == 1:  # not searched: the one set given, not the base's own
            self.base = replace(self.base, features=self.feature_sets[0])
        self.seed = seed
        self.validation_fraction = validation_fraction
        self.candidate_time_limit_s = candidate_time_limit_s
        self.final_time_limit_s = final_time_limit_s
        self.clock = clock
        self.deadline = deadline  # a time on ``clock``: the run's safety stop
        self.truncated_candidates = 0  # candidates cut by a time limit or the deadline
        self.on_evaluation = on_evaluation
        self.space = tuple(space) if space is not None else default_space(self.feature_sets)
        self.search_result: PsoResult | None = None
        self.best: HyperParams | None = None
        self._final: Lstm | None = None

    def fitness_function(self, train: Sequence[Series], *, horizon: int) -> Callable[[dict], float]:
        """RMSE on the validation slice of ``train`` after training on the rest (reads nothing else)."""
        fit_part, val_part = validation_split(train, fraction=self.validation_fraction)

        def fitness(point: dict[str, float | int]) -> float:
            hp = point_to_hyper_params(point, base=self.base, feature_sets=self.feature_sets)
            windows = WindowSet.build(
                fit_part, features=hp.feature_columns, lookback=hp.lookback, horizon=horizon
            )
            if len(windows) == 0:
                return math.inf
            result = train_lstm(
                windows, hp, seed=self.seed, time_limit_s=self.candidate_time_limit_s, clock=self.clock,
                deadline=self.deadline,
            )  # fmt: skip
            self.truncated_candidates += int(result.truncated)
            model = Lstm(hp, name="candidate")
            model.result = result
            forecast = evaluate(model, val_part, horizon=horizon)
            if forecast.y_true.size == 0:
                return math.inf
            return metrics.rmse(forecast.y_true, forecast.y_pred)

        return fitness

    def search(self, train: Sequence[Series], *, horizon: int) -> PsoResult:
        fitness = self.fitness_function(train, horizon=horizon)
        if self.method == "pso":
            result = minimise(
                fitness, self.space, rng=self.rng, options=self.options, clock=self.clock,
                on_evaluation=self.on_evaluation,
            )  # fmt: skip
        else:
            assert self.candidates is not None
            result = random_search(
                fitness,
                self.space,
                rng=self.rng,
                candidates=self.candidates,
                on_evaluation=self.on_evaluation,
            )
        self.search_result = result
        self.best = point_to_hyper_params(result.best_point, base=self.base, feature_sets=self.feature_sets)
        return result

    @property
    def lookback(self) -> int:
        if self.best is None:
            raise not_fitted(self.name)
        return self.best.lookback

    @property
    def feature_columns(self) -> tuple[str, ...]:
        if self.best is None:
            raise not_fitted(self.name)
        return self.best.feature_columns

    @property
    def final(self) -> Lstm | None:
        return self._final

    def fit(self, train: Sequence[Series], *, horizon: int) -> None:
        """Search on ``train`` unless `search` ran already, then retrain the best on all of ``train``."""
        if self.best is None:
            self.search(train, horizon=horizon)
        assert self.best is not None
        final = Lstm(
            self.best, seed=self.seed, time_limit_s=self.final_time_limit_s, clock=self.clock, name=self.name,
            deadline=self.deadline,
        )  # fmt: skip
        final.fit(train, horizon=horizon)
        self._final = final

    def predict(self, x: np.ndarray) -> np.ndarray:
        if self._final is None:
            raise not_fitted(self.name)
        return self._final.predict(x)
