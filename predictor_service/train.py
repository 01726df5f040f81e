"""`quav train`: the PSO-LSTM pipeline, its baselines and its report (docs/design.md §8, issue 7).

    quav train --data FILE [--data FILE ...] --out DIR [--budget-s S] [--seed N] [--particles P]
               [--iterations K] [--set key=value ...]

1. Load the recordings (`data.load_flights`); the horizon is ``horizon_s`` (1 s) in samples.
2. Splits: the paper split (every flight's first 70 % trains, last 30 % tests) and, with two or more
   flights, whole held-out flights (``holdout_fraction`` of them, chosen with the seed).
3. Hyper-parameter search on the samples that are training data in both splits (the first 70 % of the
   flights not held out), fitness = RMSE on the last ``validation_fraction`` of each of those series:
   PSO (``particles`` × ``iterations``), then random search with as many trained candidates as PSO made.
4. For each split, every model is trained on the split's whole training part and scored on its
   training and test parts: persistence, the linear AR fit, the default LSTM, the PSO-LSTM (PSO's best
   hyper-parameters) and the random-search LSTM. With ``highway`` (the default) the two searched LSTMs
   have the linear AR highway (`model.LstmNet`); the default LSTM stays the paper's plain LSTM.
5. Writes ``DIR/model/`` (the PSO-LSTM of the paper split, or of the held-out split with
   ``ship_split = "held-out"``: ``model.safetensors`` + ``card.json``),
   ``DIR/report.json``, ``DIR/report.md`` and PNG plots.

Time: ``budget_s`` is shared out in advance: 40 % for PSO (also its time budget), a per-candidate
training limit of that share over particles × iterations, random search with the same limit per
candidate, and final trainings limited to 1.5 times it. A model stopped by its limit is flagged in the
report.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from quav_sitl.contracts.config import InvalidValue
from quav_sitl.tools.options import build_config

__all__ = ["TrainConfig", "add_arguments", "main", "run"]

_LOG_NAME = "quav.train"


@dataclass(frozen=True)
class TrainConfig:
    data: tuple[str, ...] = ()
    out: str = "predictor-model"
    budget_s: float = 600.0
    seed: int = 0
    particles: int = 6
    iterations: int = 5
    horizon_s: float = 1.0
    train_fraction: float = 0.7
    validation_fraction: float = 0.2
    holdout_fraction: float = 0.3
    feature_sets: tuple[str, ...] = ("err_norm", "err", "err_vel")
    windows_per_epoch: int = 2048
    linear_orders: tuple[int, ...] = (5, 10, 20, 50, 100)
    max_error_m: float | None = None  # cut a flight after its error first exceeds this (a lost vehicle)
    # narrower upper bounds for the search (inference cost online); docs/design.md §8's bounds by default
    hidden_size_max: int = 64
    num_layers_max: int = 2
    lookback_max: int = 100
    # the searched LSTMs (PSO and random search) add a linear AR highway over their lookback window to the
    # head (model.LstmNet); the default LSTM stays the paper's plain LSTM
    highway: bool = True
    # whose PSO-LSTM is written to DIR/model: "paper" (trained on every flight's first 70 %) or "held-out"
    # (trained on whole flights: the only one that learns from events at the end of a flight, such as a
    # runaway cut by max_error_m)
    ship_split: str = "paper"
    mape_floor_m: float = 0.01
    progress: bool = True
    plots: bool = True
    log_level: str = "INFO"

    def __post_init__(self) -> None:
        from predictor_service.data import FEATURE_SETS

        if not self.data:
            raise InvalidValue("data", "give at least one recording (--data FILE)")
        if not self.budget_s > 0:
            raise InvalidValue("budget_s", f"must be > 0, got {self.budget_s}")
        for name in ("particles", "iterations", "windows_per_epoch"):
            if getattr(self, name) < 1:
                raise InvalidValue(name, f"must be >= 1, got {getattr(self, name)}")
        if not self.horizon_s > 0:
            raise InvalidValue("horizon_s", f"must be > 0, got {self.horizon_s}")
        for name in ("train_fraction", "validation_fraction", "holdout_fraction"):
            if not 0 < getattr(self, name) < 1:
                raise InvalidValue(name, f"must be in (0, 1), got {getattr(self, name)}")
        if not self.feature_sets:
            raise InvalidValue("feature_sets", "must name at least one feature set")
        for i, fs in enumerate(self.feature_sets):
            if fs not in FEATURE_SETS:
                raise InvalidValue(
                    f"feature_sets[{i}]", f"must be one of {', '.join(FEATURE_SETS)}, got {fs!r}"
                )
        if not self.linear_orders:
            raise InvalidValue("linear_orders", "must name at least one order")
        for i, order in enumerate(self.linear_orders):
            if not 1 <= order <= 100:
                raise InvalidValue(f"linear_orders[{i}]", f"must be in [1, 100], got {order}")
        from predictor_service.model import BOUNDS

        for name in ("hidden_size", "num_layers", "lookback"):
            low, high = BOUNDS[name]
            value = getattr(self, f"{name}_max")
            if not low <= value <= high:
                raise InvalidValue(f"{name}_max", f"must be in [{low:g}, {high:g}], got {value}")
        if self.ship_split not in ("paper", "held-out"):
            raise InvalidValue("ship_split", f"must be 'paper' or 'held-out', got {self.ship_split!r}")
        if self.max_error_m is not None and not self.max_error_m > 0:
            raise InvalidValue("max_error_m", f"must be > 0, got {self.max_error_m}")
        if self.mape_floor_m < 0:
            raise InvalidValue("mape_floor_m", f"must be >= 0, got {self.mape_floor_m}")


def _json_safe(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    return value


class _Progress:
    """A tqdm bar over one search: iteration, particle, best fitness so far."""

    def __init__(self, *, total: int, label: str, enabled: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=label, unit="cand", disable=not enabled, dynamic_ncols=True)

    def __call__(self, evaluation: Any, best: float) -> None:
        self.bar.set_postfix(
            it=evaluation.iteration, p=evaluation.particle, best=f"{best:.4g}", refresh=False
        )
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def main(config: TrainConfig) -> int:
    """Run the pipeline; 0 on success, 1 on a data error (logged)."""
    from predictor_service.threads import configure_torch_threads
    from quav_sitl.tools.process import setup_logging

    configure_torch_threads()
    log = setup_logging(config.log_level, name=_LOG_NAME)
    try:
        return _pipeline(config, log)
    except ValueError as error:  # bad data: a clear message, no traceback
        log.error("%s", error)
        return 1


def _pipeline(config: TrainConfig, log: logging.Logger) -> int:
    from predictor_service import data, metrics
    from predictor_service.artifacts import save_artifact
    from predictor_service.baselines import LinearAR, Persistence
    from predictor_service.lstm import Lstm, SearchedLstm
    from predictor_service.model import HyperParams
    from predictor_service.pso import PsoOptions, PsoResult

    clock = time.monotonic
    start = clock()
    out = Path(config.out)
    files = data.dataset_files(config.data)
    flights, dt_s = data.load_flights(files, max_target=config.max_error_m)
    horizon = max(1, round(config.horizon_s / dt_s))
    available = set(flights[0].columns)
    feature_sets = tuple(fs for fs in config.feature_sets if set(data.FEATURE_SETS[fs]) <= available)
    if not feature_sets:
        raise ValueError(f"the dataset has the columns of none of the feature sets {config.feature_sets}")
    samples = sum(len(f) for f in flights)
    digest = data.dataset_hash(files)
    log.info(
        "%d flight segment(s), %d samples at %g Hz; horizon %d samples",
        len(flights),
        samples,
        1 / dt_s,
        horizon,
    )

    rng = np.random.default_rng(config.seed)
    paper = data.paper_split(flights, train_fraction=config.train_fraction)
    holdout = data.holdout_split(flights, holdout_fraction=config.holdout_fraction, rng=rng)
    splits = [paper] if holdout is None else [paper, holdout]
    if config.ship_split == "held-out" and holdout is None:
        raise ValueError("ship_split = 'held-out' needs two or more flights")
    held_keys = set() if holdout is None else {s.key for s in holdout.test}
    search_train = [s for s in paper.train if s.key not in held_keys]

    _check_lengths(splits, search_train, horizon=horizon, validation_fraction=config.validation_fraction)
    base = HyperParams(windows_per_epoch=config.windows_per_epoch)
    space, search_base = _search_space(config, feature_sets, base)
    search_base = dataclasses.replace(search_base, highway=config.highway)
    search_share = 0.4 * config.budget_s
    candidate_limit = search_share / (config.particles * config.iterations)
    final_limit = 1.5 * candidate_limit
    options = PsoOptions(particles=config.particles, iterations=config.iterations, time_budget_s=search_share)

    def searcher(
        method: Literal["pso", "random"], *, rng_stream: int, candidates: int | None, total: int
    ) -> tuple[SearchedLstm, PsoResult]:
        bar = _Progress(total=total, label=method, enabled=config.progress)
        model = SearchedLstm(
            method=method,
            rng=np.random.default_rng([config.seed, rng_stream]),
            options=options,
            candidates=candidates,
            feature_sets=feature_sets,
            base=search_base,
            space=space,
            seed=config.seed,
            validation_fraction=config.validation_fraction,
            candidate_time_limit_s=candidate_limit,
            final_time_limit_s=final_limit,
            clock=clock,
            on_evaluation=bar,
        )
        result = model.search(search_train, horizon=horizon)
        bar.close()
        log.info(
            "%s: %d trained candidates, best validation RMSE %.4g m: %s",
            method, result.evaluations, result.best_fitness, model.best,
        )  # fmt: skip
        return model, result

    pso, pso_result = searcher(
        "pso", rng_stream=1, candidates=None, total=config.particles * config.iterations
    )
    rand, rand_result = searcher(
        "random", rng_stream=2, candidates=pso_result.evaluations, total=pso_result.evaluations
    )
    search_s = clock() - start

    assert pso.best is not None and rand.best is not None
    split_reports: list[dict[str, Any]] = []
    plot_models: dict[str, Any] = {}
    shipped: Any = None
    for split in splits:
        scale = metrics.persistence_scale([s.target for s in split.train], horizon)
        models = [
            Persistence(),
            LinearAR(orders=config.linear_orders, validation_fraction=config.validation_fraction),
            Lstm(base, seed=config.seed, time_limit_s=final_limit, clock=clock, name="lstm-default"),
            Lstm(pso.best, seed=config.seed, time_limit_s=final_limit, clock=clock, name="pso-lstm"),
            Lstm(rand.best, seed=config.seed, time_limit_s=final_limit, clock=clock, name="random-lstm"),
        ]
        rows: list[dict[str, Any]] = []
        for model in models:
            entry, forecasts = _score(model, split, horizon=horizon, scale=scale, config=config, clock=clock)
            rows.append(entry)
            log.info(
                "%s split, %s: test RMSE %.4g m (fit %.1f s)",
                split.name, model.name, entry["test"]["rmse"], entry["fit_s"],
            )  # fmt: skip
            if split is paper:
                plot_models.update({(model.name, part): fc for part, fc in forecasts.items()})
            if split.name == config.ship_split and model.name == "pso-lstm":
                shipped = model
        split_reports.append(
            {"name": split.name, "description": split.description, "mase_scale": scale, "models": rows}
        )

    targets = _targets(split_reports)
    dataset = {
        "files": [p.name for p in files],
        "sha256": digest,
        "flights": len(flights),
        "samples": samples,
        "dt_s": dt_s,
        "max_error_m": config.max_error_m,
    }

    report = {
        "schema": "quav.train-report/1",
        "config": dataclasses.asdict(config),
        "dataset": dataset,
        "horizon": horizon,
        "horizon_s": horizon * dt_s,
        "mape_floor_m": config.mape_floor_m,
        "feature_sets": list(feature_sets),
        "shipped_split": config.ship_split,
        "search": {
            "pso": _search_summary(pso_result, pso.best),
            "random": _search_summary(rand_result, rand.best),
        },
        "splits": split_reports,
        "targets": targets,
        "timing": {"search_s": search_s, "total_s": 0.0},
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
    }
    out.mkdir(parents=True, exist_ok=True)
    assert shipped is not None and shipped.result is not None
    card_metrics = {}
    for s in split_reports:
        test = next(m for m in s["models"] if m["name"] == "pso-lstm")["test"]
        card_metrics[s["name"]] = {k: v for k, v in test.items() if k != "rmse_by_step"}
    save_artifact(
        out / "model", shipped.result.net, hyper_params=shipped.hyper_params, horizon=horizon, dt_s=dt_s,
        name="pso-lstm", dataset={**dataset, "trained_on": f"the {config.ship_split} split's training part"},
        metrics=_json_safe({"test": card_metrics}),
    )  # fmt: skip
    if config.plots:
        _plots(out, paper, flights[0], plot_models, horizon, dt_s, report)
    report["timing"]["total_s"] = clock() - start
    (out / "report.json").write_text(json.dumps(_json_safe(report), indent=1) + "\n", encoding="utf-8")
    from predictor_service.report import markdown

    (out / "report.md").write_text(markdown(_json_safe(report)), encoding="utf-8")
    log.info(
        "wrote %s (model/, report.json, report.md%s) in %.1f s",
        out,
        ", plots" if config.plots else "",
        report["timing"]["total_s"],
    )
    return 0


def _search_space(config: TrainConfig, feature_sets: tuple[str, ...], base: Any) -> tuple[tuple, Any]:
    """The searched dimensions with the config's upper bounds; a dimension narrowed to one value is fixed
    in the returned base hyper-parameters instead."""
    from predictor_service.lstm import default_space

    space = []
    fixed: dict[str, int] = {}
    for dim in default_space(feature_sets):
        high = getattr(config, f"{dim.name}_max", dim.high)
        if high <= dim.low:
            fixed[dim.name] = int(dim.low)
            continue
        space.append(dataclasses.replace(dim, high=high))
    return tuple(space), dataclasses.replace(base, **fixed)


def _score(
    model: Any, split: Any, *, horizon: int, scale: float, config: TrainConfig, clock: Any
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Fit ``model`` on the split's training part; its report entry and its train/test forecasts."""
    from predictor_service import metrics
    from predictor_service.baselines import LinearAR
    from predictor_service.lstm import Lstm
    from predictor_service.trainable import evaluate

    t0 = clock()
    model.fit(split.train, horizon=horizon)
    entry: dict[str, Any] = {"name": model.name, "fit_s": clock() - t0}
    if isinstance(model, LinearAR):
        entry["order"] = model.order
        entry["validation_rmse_by_order"] = model.validation_rmse
    if isinstance(model, Lstm):
        assert model.result is not None
        entry["hyper_parameters"] = dataclasses.asdict(model.hyper_params)
        entry["truncated"] = model.result.truncated
        entry["epochs_run"] = len(model.result.losses)
    forecasts = {}
    for part in ("train", "test"):
        forecast = evaluate(model, getattr(split, part), horizon=horizon)
        scores = metrics.score(forecast.y_true, forecast.y_pred, scale=scale, mape_floor=config.mape_floor_m)
        entry[part] = scores.as_dict()
        per_step = np.sqrt(np.mean((forecast.y_pred - forecast.y_true) ** 2, axis=0))
        entry[part]["rmse_by_step"] = per_step.tolist()
        forecasts[part] = forecast
    return entry, forecasts


def _targets(split_reports: list[dict[str, Any]]) -> dict[str, dict[str, bool]]:
    """The issue's targets per split: PSO-LSTM's test RMSE below each baseline's."""
    targets: dict[str, dict[str, bool]] = {}
    for entry in split_reports:
        test_rmse = {m["name"]: m["test"]["rmse"] for m in entry["models"]}
        checks = {
            f"pso-lstm < {name}": bool(test_rmse["pso-lstm"] < test_rmse[name])
            for name in ("persistence", "linear-ar", "lstm-default")
        }
        checks["pso-lstm < random-lstm (reported, not a target)"] = bool(
            test_rmse["pso-lstm"] < test_rmse["random-lstm"]
        )
        targets[entry["name"]] = checks
    return targets


def _search_summary(result: Any, best: Any) -> dict[str, Any]:
    return {
        "evaluations": result.evaluations,
        "stop_reason": result.stop_reason,
        "best_fitness": result.best_fitness,
        "best": result.best_point,
        "best_hyper_parameters": dataclasses.asdict(best),
        "history": [dataclasses.asdict(h) for h in result.history],
        "trials": [dataclasses.asdict(t) for t in result.trials],
    }


def _check_lengths(splits: list, search_train: list, *, horizon: int, validation_fraction: float) -> None:
    """A clear message when flights are too short to give every part at least one scored window."""
    from predictor_service import data

    def windows(series: list) -> int:
        if not series:
            return 0
        built = data.WindowSet.build(
            series, features=(data.TARGET,), lookback=1, horizon=horizon, min_origin=data.MAX_LOOKBACK - 1
        )
        return len(built)

    parts = {"the validation slice": data.validation_split(search_train, fraction=validation_fraction)[1]}
    for split in splits:
        parts[f"the {split.name} split's training part"] = list(split.train)
        parts[f"the {split.name} split's test part"] = list(split.test)
    for name, series in parts.items():
        if windows(series) == 0:
            raise ValueError(
                f"the flights are too short: {name} has no complete window (a window needs "
                f"{data.MAX_LOOKBACK} samples of history and {horizon} samples ahead)"
            )


def _plots(
    out: Path, paper: Any, flight: Any, forecasts: dict[Any, Any], horizon: int, dt_s: float, report: dict
) -> None:
    from predictor_service.report import FlightTrace, write_plots

    t_s = flight.t_s

    def trace(name: str, part: str) -> FlightTrace:
        fc = forecasts[(name, part)]
        mine = fc.rows[:, 0] == 0
        idx = fc.rows[mine, 1] + horizon
        return FlightTrace(t_s[idx], fc.y_true[mine, -1], fc.y_pred[mine, -1])

    lin_train, lin_test = trace("linear-ar", "train"), trace("linear-ar", "test")
    linear_all = FlightTrace(
        np.concatenate([lin_train.t_s, lin_test.t_s]),
        np.concatenate([lin_train.actual, lin_test.actual]),
        np.concatenate([lin_train.predicted, lin_test.predicted]),
    )
    pair = ("lstm-default", "pso-lstm")

    def running_best(result: dict[str, Any]) -> list[float]:
        values = [t["fitness"] for t in result["trials"] if not t["cached"]]
        return list(np.minimum.accumulate(values)) if values else []

    write_plots(
        out,
        flight_t_s=t_s,
        flight_target=flight.columns["err_norm_m"],
        split_t_s=float(t_s[paper.test[0].score_from]),
        linear_all=linear_all,
        train={n: trace(n, "train") for n in pair},
        test={n: trace(n, "test") for n in pair},
        convergence={
            "PSO": running_best(report["search"]["pso"]),
            "random": running_best(report["search"]["random"]),
        },
        horizon_s=horizon * dt_s,
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sup = argparse.SUPPRESS
    parser.add_argument(
        "--data", metavar="FILE", action="append", default=sup,
        help="a CSV recording, or a directory of them (repeatable)",
    )  # fmt: skip
    parser.add_argument("--out", metavar="DIR", default=sup, help="output directory (predictor-model)")
    parser.add_argument(
        "--budget-s", dest="budget_s", type=float, metavar="S", default=sup,
        help="approximate wall-clock budget in seconds (600)",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, metavar="N", default=sup, help="random seed (0)")
    parser.add_argument("--particles", type=int, metavar="P", default=sup, help="PSO particles (6)")
    parser.add_argument("--iterations", type=int, metavar="K", default=sup, help="PSO iterations (5)")
    parser.add_argument(
        "--no-progress", dest="progress", action="store_false", default=sup, help="no progress bar"
    )


def run(args: argparse.Namespace) -> int:
    return main(build_config(TrainConfig, args))
