"""`quav train`: the PSO-LSTM pipeline, its baselines, a multi-seed evaluation and its report
(docs/design.md §8, issues 7, 19 and 23).

    quav train --data FILE [--data FILE ...] [--heldout FILE ...] --out DIR [--seed N] [--seeds K]
               [--particles P] [--iterations K] [--epochs-max E] [--final-epochs E] [--horizon-s S]
               [--max-error-m M] [--ship-split paper|held-out] [--budget-s S] [--set key=value ...]

1. Load the recordings (`data.load_flights`: CSV or NPZ, `quav dataset`/`quav record`/`quav simulate`);
   the data checks report every flight whose error exceeds ``max_error_m`` (cut there: a runaway) or,
   without it, reaches `RUNAWAY_WARN_M`. The horizon is ``horizon_s`` (1.5 s, the shipped model's).
2. Splits: the paper split (every training flight's first 70 % trains, last 30 % tests) and the
   held-out split: the ``heldout`` recordings' flights (a fixed set, never trained on: a held-out
   flight whose variant is also in the training data is refused), trained on every training flight
   whole. Without ``heldout``, ``holdout_fraction`` of two or more flights are held out (chosen with
   ``seed``); with one flight there is no held-out split, and the log and the report say so.
3. For each evaluation seed (``seed`` … ``seed + seeds - 1``): the hyper-parameter search on the first
   70 % of the training flights, fitness = RMSE on the last ``validation_fraction`` of each: PSO
   (``particles`` × ``iterations`` trained candidates, each training for its searched epochs, at most
   ``epochs_max``), then random search with as many candidates; then per split every model is trained
   on the split's training part and scored on its training and test parts: persistence, the linear AR
   fit, ridge on the PSO-LSTM's features (`baselines.Ridge`), the default LSTM, the PSO-LSTM and the
   random-search LSTM (``final_epochs``, or each model's own epochs). Persistence, the linear fit and
   ridge do not depend on the seed and are fitted once.
4. The evaluation: per split and model, the test metrics pooled over the horizon and per horizon step,
   mean ± std over the seeds, and the skill 1 − RMSE/RMSE_persistence against the horizon step.
5. Writes ``DIR/card.json`` + ``DIR/model.safetensors`` (the PSO-LSTM of ``seed`` on the ``ship_split``
   split: ``quav predictor --model DIR`` reads it), ``DIR/report.json``, ``DIR/report.md`` and PNG plots.

Budgets are counts: trainings and epochs, never seconds, so the same command on the same data gives
the same card (torch on one thread). ``budget_s`` is only a safety stop on the whole run's wall time:
when it fires, the trainings still running are cut short, and the report and the card say so.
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
from typing import Any

import numpy as np

from predictor_service.checks import RUNAWAY_WARN_M, data_checks, fixed_heldout, flight_names
from predictor_service.evaluation import MODEL_NAMES, evaluation, per_step, targets
from quav_sitl.contracts.config import InvalidValue
from quav_sitl.tools.options import build_config

__all__ = ["RUNAWAY_WARN_M", "TrainConfig", "add_arguments", "main", "run"]

_LOG_NAME = "quav.train"
_SEED_FREE = ("persistence", "linear-ar", "ridge")  # fitted once: they do not depend on the seed


@dataclass(frozen=True)
class TrainConfig:
    data: tuple[str, ...] = ()
    heldout: tuple[str, ...] = ()  # the fixed held-out recordings (never trained on)
    out: str = "predictor-model"
    budget_s: float | None = None  # a safety stop on the run's wall time, off by default
    seed: int = 0
    seeds: int = 1  # evaluation seeds: seed, seed + 1, …
    particles: int = 6
    iterations: int = 5
    epochs_max: int = 40  # upper bound of the searched epochs: the training budget of a candidate
    final_epochs: int | None = None  # the final trainings' epochs; None: each model's own
    horizon_s: float = 1.5
    train_fraction: float = 0.7
    validation_fraction: float = 0.2
    holdout_fraction: float = 0.3
    feature_sets: tuple[str, ...] = ("err_norm", "err", "err_vel")
    windows_per_epoch: int = 2048
    linear_orders: tuple[int, ...] = (5, 10, 20, 50, 100)
    ridge_lookbacks: tuple[int, ...] = (10, 25, 50)
    max_error_m: float | None = None  # cut a flight after its error first exceeds this (a lost vehicle)
    # narrower upper bounds for the search (inference cost online); docs/design.md §8's bounds by default
    hidden_size_max: int = 64
    num_layers_max: int = 2
    lookback_max: int = 100
    # the searched LSTMs (PSO and random search) add a linear AR highway over their lookback window to the
    # head (model.LstmNet); the default LSTM stays the paper's plain LSTM
    highway: bool = True
    # whose PSO-LSTM is written to DIR: "paper" (trained on every flight's first 70 %) or "held-out"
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
        if self.budget_s is not None and not self.budget_s > 0:
            raise InvalidValue("budget_s", f"must be > 0, got {self.budget_s}")
        for name in ("particles", "iterations", "windows_per_epoch", "seeds"):
            if getattr(self, name) < 1:
                raise InvalidValue(name, f"must be >= 1, got {getattr(self, name)}")
        if not 2 <= self.epochs_max <= 100:
            raise InvalidValue("epochs_max", f"must be in [2, 100], got {self.epochs_max}")
        if self.final_epochs is not None and not 1 <= self.final_epochs <= 100:
            raise InvalidValue("final_epochs", f"must be in [1, 100], got {self.final_epochs}")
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
        for key in ("linear_orders", "ridge_lookbacks"):
            values = getattr(self, key)
            if not values:
                raise InvalidValue(key, "must name at least one value")
            for i, order in enumerate(values):
                if not 1 <= order <= 100:
                    raise InvalidValue(f"{key}[{i}]", f"must be in [1, 100], got {order}")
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
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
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


# ------------------------------------------------------------------------------------- the pipeline


def _pipeline(config: TrainConfig, log: logging.Logger) -> int:
    from predictor_service import data, metrics
    from predictor_service.artifacts import save_artifact
    from predictor_service.model import HyperParams

    clock = time.monotonic
    start = clock()
    deadline = None if config.budget_s is None else start + config.budget_s
    out = Path(config.out)
    files = data.dataset_files(config.data)
    held_files = data.dataset_files(config.heldout) if config.heldout else []
    overlap = sorted({p.resolve() for p in files} & {p.resolve() for p in held_files})
    if overlap:
        raise ValueError(f"{overlap[0]}: given both as --data and as --heldout")
    everything, dt_s = data.load_flights([*files, *held_files], max_target=config.max_error_m)
    held_sources = {str(p) for p in held_files}
    flights = [f for f in everything if f.source not in held_sources]
    held_flights = [f for f in everything if f.source in held_sources]
    if not flights:
        raise ValueError("no training flight: every --data flight was empty")
    if held_files and not held_flights:
        raise ValueError("the --heldout recordings hold no flight with two or more valid samples")
    horizon = max(1, round(config.horizon_s / dt_s))
    available = set(flights[0].columns)
    feature_sets = tuple(fs for fs in config.feature_sets if set(data.FEATURE_SETS[fs]) <= available)
    if not feature_sets:
        raise ValueError(f"the dataset has the columns of none of the feature sets {config.feature_sets}")
    checks = data_checks(everything, max_error_m=config.max_error_m, log=log)
    samples = sum(len(f) for f in flights)
    log.info(
        "%d training flight(s) (%d segment(s), %d samples at %g Hz), %d held-out flight(s); horizon %d "
        "samples (%g s)",
        len(flight_names(flights)), len(flights), samples, 1 / dt_s, len(flight_names(held_flights)),
        horizon, horizon * dt_s,
    )  # fmt: skip

    paper = data.paper_split(flights, train_fraction=config.train_fraction)
    not_made: list[dict[str, str]] = []
    held_note = ""
    if held_flights:
        holdout, held_note = fixed_heldout(flights, held_flights, held_files)
    else:
        holdout = data.holdout_split(
            flights, holdout_fraction=config.holdout_fraction, rng=np.random.default_rng(config.seed)
        )
        if holdout is None:
            why = (
                f"one training flight ({flight_names(flights)[0]}) and no --heldout recording: no flight "
                "can be held out whole, so only the paper split is reported"
            )
            log.warning("no held-out split: %s", why)
            not_made.append({"split": "held-out", "why": why})
        else:
            holdout = dataclasses.replace(
                holdout, description=holdout.description + f" (chosen with seed {config.seed}; no --heldout)"
            )
    splits = [paper] if holdout is None else [paper, holdout]
    if config.ship_split == "held-out" and holdout is None:
        raise ValueError(
            "ship_split = 'held-out' needs a held-out split (--heldout FILE, or two or more flights)"
        )
    held_keys = set() if holdout is None or held_flights else {s.key for s in holdout.test}
    search_train = [s for s in paper.train if s.key not in held_keys]
    _check_lengths(splits, search_train, horizon=horizon, validation_fraction=config.validation_fraction)

    base = HyperParams(windows_per_epoch=config.windows_per_epoch)
    space, search_base = _search_space(config, feature_sets, base)
    search_base = dataclasses.replace(search_base, highway=config.highway)
    seeds = [config.seed + k for k in range(config.seeds)]
    runs: list[dict[str, Any]] = []
    seed_free: dict[tuple[str, str], tuple[dict[str, Any], Any]] = {}
    plot_forecasts: dict[Any, Any] = {}
    shipped: Any = None
    for seed in seeds:
        search = _search(config, seed, search_train, horizon, feature_sets, search_base, space, clock,
                         deadline, log)  # fmt: skip
        split_reports = []
        for split in splits:
            scale = metrics.persistence_scale([s.target for s in split.train], horizon)
            rows = []
            for name in MODEL_NAMES:
                if name in _SEED_FREE and (split.name, name) in seed_free:
                    rows.append(seed_free[(split.name, name)][0])
                    forecasts = seed_free[(split.name, name)][1]
                else:
                    model = _model(name, config, seed, base, search, clock, deadline)
                    entry, forecasts = _score(model, split, horizon=horizon, scale=scale, config=config,
                                              clock=clock)  # fmt: skip
                    rows.append(entry)
                    if name in _SEED_FREE:
                        seed_free[(split.name, name)] = (entry, forecasts)
                    if seed == config.seed and split.name == config.ship_split and name == "pso-lstm":
                        shipped = model
                    log.info(
                        "seed %d, %s split, %s: test RMSE %.4g m (fit %.1f s%s)",
                        seed, split.name, name, entry["test"]["rmse"], entry["fit_s"],
                        ", CUT SHORT by the safety stop" if entry.get("truncated") else "",
                    )  # fmt: skip
                if seed == config.seed and split is paper:
                    plot_forecasts.update({(name, part): fc for part, fc in forecasts.items()})
            split_reports.append(
                {"name": split.name, "description": split.description, "mase_scale": scale, "models": rows}
            )
        runs.append({"seed": seed, "search": search["summary"], "splits": split_reports})

    fired = _safety_stop(runs)
    safety = {
        "budget_s": config.budget_s,
        "fired": bool(fired),
        "cut_short": fired,
    }
    if fired:
        log.warning(
            "the safety stop (--budget-s %g) fired: %s were cut short; this run is not the reproducible one",
            config.budget_s, ", ".join(fired),
        )  # fmt: skip
    evaluation_report = evaluation(runs)
    first = runs[0]
    dataset = {
        "files": [p.name for p in files],
        "sha256": data.dataset_hash(files),
        "file_sha256": {p.name: _sha256(p) for p in files},
        "flights": len(flight_names(flights)),
        "samples": samples,
        "dt_s": dt_s,
        "max_error_m": config.max_error_m,
    }
    heldout_info = (
        {
            "files": [p.name for p in held_files],
            "sha256": data.dataset_hash(held_files),
            "file_sha256": {p.name: _sha256(p) for p in held_files},
            "flights": flight_names(held_flights),
            "what": held_note,
        }
        if held_files
        else None
    )
    training = {
        "seed": config.seed,
        "particles": config.particles,
        "iterations": config.iterations,
        "epochs_max": config.epochs_max,
        "final_epochs": config.final_epochs,
        "windows_per_epoch": config.windows_per_epoch,
        "horizon_s": horizon * dt_s,
        "feature_sets": list(feature_sets),
        "highway": config.highway,
        "safety_stop": safety,
    }
    report = {
        "schema": "quav.train-report/2",
        "config": dataclasses.asdict(config),
        "dataset": dataset,
        "heldout": heldout_info,
        "data_checks": checks,
        "horizon": horizon,
        "horizon_s": horizon * dt_s,
        "mape_floor_m": config.mape_floor_m,
        "feature_sets": list(feature_sets),
        "shipped_split": config.ship_split,
        "seeds": seeds,
        "splits_not_made": not_made,
        "search": first["search"],
        "splits": first["splits"],
        "runs": runs,
        "evaluation": evaluation_report,
        "targets": targets(first["splits"]),
        "safety_stop": safety,
        "timing": {"total_s": 0.0},
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
    }
    out.mkdir(parents=True, exist_ok=True)
    assert shipped is not None and shipped.result is not None
    card_metrics = {}
    for s in first["splits"]:
        test = next(m for m in s["models"] if m["name"] == "pso-lstm")["test"]
        card_metrics[s["name"]] = {k: v for k, v in test.items() if not k.endswith("_by_step")}
    save_artifact(
        out, shipped.result.net, hyper_params=shipped.hyper_params, horizon=horizon, dt_s=dt_s,
        name="pso-lstm",
        dataset={**dataset, "trained_on": f"the {config.ship_split} split's training part",
                 "heldout": heldout_info, "training": training},
        metrics=_json_safe({"test": card_metrics}),
    )  # fmt: skip
    if config.plots:
        # the plotted flight: the one with the most scored test samples (the first of those), not one cut
        # short by max_error_m
        shown = int(np.argmax([len(s) - s.score_from for s in paper.test]))
        _plots(out, paper, shown, flights[shown], plot_forecasts, horizon, dt_s, report)
    report["timing"]["total_s"] = clock() - start
    (out / "report.json").write_text(json.dumps(_json_safe(report), indent=1) + "\n", encoding="utf-8")
    from predictor_service.report import markdown

    (out / "report.md").write_text(markdown(_json_safe(report)), encoding="utf-8")
    log.info(
        "wrote %s: card.json + model.safetensors (quav predictor --model %s), report.json, report.md%s, "
        "in %.1f s",
        out, out, " and plots" if config.plots else "", report["timing"]["total_s"],
    )  # fmt: skip
    return 0


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def _search(
    config: TrainConfig, seed: int, search_train: list, horizon: int, feature_sets: tuple[str, ...],
    search_base: Any, space: tuple, clock: Any, deadline: float | None, log: logging.Logger,
) -> dict[str, Any]:  # fmt: skip
    """PSO, then random search with as many trained candidates, at ``seed``."""
    from predictor_service.lstm import SearchedLstm
    from predictor_service.pso import PsoOptions

    # no time budget for PSO itself: past the safety stop every training is cut to one batch, so the
    # search still trains its particles × iterations candidates (quickly) and says they were cut short
    options = PsoOptions(particles=config.particles, iterations=config.iterations)
    found: dict[str, Any] = {}
    for method, stream in (("pso", 1), ("random", 2)):
        total = config.particles * config.iterations if method == "pso" else found["pso"][1].evaluations
        bar = _Progress(total=total, label=f"{method} (seed {seed})", enabled=config.progress)
        model = SearchedLstm(
            method=method,  # type: ignore[arg-type]
            rng=np.random.default_rng([seed, stream]),
            options=options,
            candidates=None if method == "pso" else total,
            feature_sets=feature_sets,
            base=search_base,
            space=space,
            seed=seed,
            validation_fraction=config.validation_fraction,
            clock=clock,
            deadline=deadline,
            on_evaluation=bar,
        )
        result = model.search(search_train, horizon=horizon)
        bar.close()
        log.info(
            "seed %d, %s: %d trained candidates, best validation RMSE %.4g m: %s",
            seed, method, result.evaluations, result.best_fitness, model.best,
        )  # fmt: skip
        found[method] = (model, result)
    return {
        "pso": found["pso"][0].best,
        "random": found["random"][0].best,
        "summary": {
            m: {**_search_summary(r, s.best), "candidates_cut_short": s.truncated_candidates}
            for m, (s, r) in found.items()
        },
    }


def _model(
    name: str, config: TrainConfig, seed: int, base: Any, search: dict[str, Any], clock: Any,
    deadline: float | None,
) -> Any:  # fmt: skip
    from predictor_service.baselines import LinearAR, Persistence, Ridge
    from predictor_service.lstm import Lstm

    def final(hp: Any) -> Any:
        return hp if config.final_epochs is None else dataclasses.replace(hp, epochs=config.final_epochs)

    if name == "persistence":
        return Persistence()
    if name == "linear-ar":
        return LinearAR(orders=config.linear_orders, validation_fraction=config.validation_fraction)
    if name == "ridge":
        return Ridge(
            features=search["pso"].features,
            lookbacks=config.ridge_lookbacks,
            validation_fraction=config.validation_fraction,
        )
    hp = {"lstm-default": base, "pso-lstm": search["pso"], "random-lstm": search["random"]}[name]
    return Lstm(final(hp), seed=seed, clock=clock, deadline=deadline, name=name)


def _safety_stop(runs: list[dict[str, Any]]) -> list[str]:
    """What the safety stop cut short: 'seed S: pso-lstm (held-out)', search candidates, …"""
    cut = []
    for run in runs:
        for method, summary in run["search"].items():
            if summary.get("candidates_cut_short") or summary.get("stop_reason") == "time_budget":
                cut.append(f"seed {run['seed']}: {method} search")
        for split in run["splits"]:
            for m in split["models"]:
                if m.get("truncated"):
                    cut.append(f"seed {run['seed']}: {m['name']} ({split['name']})")
    return list(dict.fromkeys(cut))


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
    from predictor_service.baselines import LinearAR, Ridge
    from predictor_service.lstm import Lstm
    from predictor_service.trainable import evaluate

    t0 = clock()
    model.fit(split.train, horizon=horizon)
    entry: dict[str, Any] = {"name": model.name, "fit_s": clock() - t0}
    if isinstance(model, LinearAR):
        entry["order"] = model.order
        entry["validation_rmse_by_order"] = model.validation_rmse
    if isinstance(model, Ridge):
        entry["features"] = model.features
        entry["lookback"] = model.lookback
        entry["alpha"] = model.alpha
        entry["validation_rmse"] = model.validation_rmse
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
        entry[part].update(per_step(forecast.y_true, forecast.y_pred, scale=scale, floor=config.mape_floor_m))
        forecasts[part] = forecast
    return entry, forecasts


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
    out: Path, paper: Any, shown: int, flight: Any, forecasts: dict[Any, Any], horizon: int, dt_s: float,
    report: dict,
) -> None:  # fmt: skip
    from predictor_service.report import FlightTrace, write_plots

    t_s = flight.t_s

    def trace(name: str, part: str) -> FlightTrace:
        fc = forecasts[(name, part)]
        mine = fc.rows[:, 0] == shown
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

    paper_rows = {m["name"]: m for m in next(s for s in report["splits"] if s["name"] == "paper")["models"]}
    write_plots(
        out,
        flight_name=flight.name,
        flight_t_s=t_s,
        flight_target=flight.columns["err_norm_m"],
        split_t_s=float(t_s[paper.test[shown].score_from]),
        linear_all=linear_all,
        train={n: trace(n, "train") for n in pair},
        test={n: trace(n, "test") for n in pair},
        table_rmse={(n, part): paper_rows[n][part]["rmse"] for n in paper_rows for part in ("train", "test")},
        convergence={
            "PSO": running_best(report["search"]["pso"]),
            "random": running_best(report["search"]["random"]),
        },
        horizon=horizon,
        dt_s=dt_s,
        evaluation=report["evaluation"],
        seed=report["config"]["seed"],
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``quav train``'s options (the CLI adds the common ones, and ends every help with its default and
    config key from `TrainConfig`: `options.document_options`)."""
    sup = argparse.SUPPRESS
    parser.add_argument(
        "--data", metavar="FILE", action="append", default=sup,
        help="a training recording (CSV or NPZ: quav dataset, quav record, quav simulate), or a "
             "directory of them (repeatable)",
    )  # fmt: skip
    parser.add_argument(
        "--heldout", metavar="FILE", action="append", default=sup,
        help="a recording of the fixed held-out flights, never trained on; none given: with two or more "
             "flights, 30%% of them are held out, chosen with the seed (repeatable)",
    )  # fmt: skip
    parser.add_argument(
        "--out", metavar="DIR", default=sup,
        help="where to write the model (card.json, model.safetensors: quav predictor --model DIR) and, "
             "beside it, its report and plots",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, metavar="N", default=sup, help="random seed")
    parser.add_argument(
        "--seeds", type=int, metavar="K", default=sup,
        help="evaluation seeds seed … seed+K-1, reported as mean ± std; the model of --seed is written",
    )  # fmt: skip
    parser.add_argument("--particles", type=int, metavar="P", default=sup, help="PSO particles")
    parser.add_argument(
        "--iterations", type=int, metavar="K", default=sup,
        help="PSO iterations: PSO trains particles × iterations candidates, random search as many",
    )  # fmt: skip
    parser.add_argument(
        "--epochs-max", dest="epochs_max", type=int, metavar="E", default=sup,
        help="the most epochs a candidate trains (the searched epochs' upper bound)",
    )  # fmt: skip
    parser.add_argument(
        "--final-epochs", dest="final_epochs", type=int, metavar="E", default=sup,
        help="epochs of the final trainings (unset: each model's own)",
    )  # fmt: skip
    parser.add_argument(
        "--horizon-s", dest="horizon_s", type=float, metavar="S", default=sup,
        help="forecast horizon in seconds (the shipped model's is 1.5 s)",
    )  # fmt: skip
    parser.add_argument(
        "--max-error-m", dest="max_error_m", type=float, metavar="M", default=sup,
        help="end each flight where its err_norm_m first exceeds M: a runaway is reported and the rest "
             f"of it excluded (unset: flights reaching {RUNAWAY_WARN_M:g} m are reported, not cut)",
    )  # fmt: skip
    parser.add_argument(
        "--ship-split", dest="ship_split", choices=("paper", "held-out"), default=sup,
        help="whose PSO-LSTM is written: the paper split's (every flight's first 70%%) or the held-out "
             "split's (every training flight, whole)",
    )  # fmt: skip
    parser.add_argument(
        "--budget-s", dest="budget_s", type=float, metavar="S", default=sup,
        help="a safety stop on the run's wall time (unset: none): trainings still running then are cut "
             "short, and the report and the card say so",
    )  # fmt: skip
    parser.add_argument(
        "--no-progress", dest="progress", action="store_false", default=sup, help="no progress bar"
    )


def run(args: argparse.Namespace) -> int:
    return main(build_config(TrainConfig, args))
