"""The paper's prediction study (Figs. 17–21 and their metric table) from the paper's own flight.

    run_paper_prediction(Path("paper.npz"), Path("out"), seed=0)

Reads the ``paper-time-varying`` flight that ``quav simulate --scenario paper-time-varying --controller
smc --out X.npz`` (or ``X.csv``) writes, and reproduces the paper's prediction section
(docs/design.md §3 item 15) on it:

- the target is ‖P − P_d‖ (``err_norm_m``), resampled to 50 Hz (the telemetry rate: every 10th sample
  of the 500 Hz recording), each model forecasting it one sample (0.02 s) ahead from its own history;
  the paper states neither a rate nor a horizon, and one step ahead from the error history is the
  reading of its sequence-to-one LSTM;
- the paper's split: the flight's first 70 % trains, its last 30 % tests (``data.paper_split``);
- four models, all scored at the same origins (t ≥ 99): persistence, the linear fit (the paper's
  "linear predictive fitting": `baselines.LinearAR`, its order chosen on the last 20 % of the training
  part), the paper's plain LSTM (`model.HyperParams()`: hidden 32, lookback 50, 10 epochs) and the
  PSO-LSTM (PSO, eqs. 18–19, over hidden size, layers, lookback, learning rate and epochs, fitness on
  that validation slice; plain, without the AR highway, as in the paper);
- metrics MAE (eq. 64), MAPE (eq. 65, denominator guarded at 1 cm as everywhere in the predictor) and
  RMSE (eq. 66).

Writes into ``out_dir``: ``fig17.png`` … ``fig21.png`` (each titled with "Fig. N" and the paper's
caption; every RMSE quoted in a title is the table's, printed the same way), ``prediction_metrics.json``
and ``prediction_metrics.md``. Returns the test-set metrics {model: {"mae", "mape", "rmse"}} for
"linear", "lstm", "pso-lstm" and "persistence".

``quick=True`` trains tiny budgets (for tests: well under 30 s); the full budget trains PSO with
6 particles × 5 iterations. The same recording, seed and ``quick`` give the same figures (torch on one
thread, seeded generators).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["CAPTIONS", "MODELS", "PAPER_SCENARIO", "figure_titles", "run_paper_prediction"]

PAPER_SCENARIO = "paper-time-varying"
SAMPLE_DT_S = 0.02  # 50 Hz, the telemetry rate
HORIZON = 1  # one sample ahead
TRAIN_FRACTION = 0.7
MODELS = ("linear", "lstm", "pso-lstm", "persistence")
CAPTIONS = {
    17: "A fitting forecast display chart of all samples.",
    18: "The diagram of training set fitting effect.",
    19: "The prediction of training set of position error data and its error.",
    20: "The diagram of testing set fitting effect.",
    21: "The prediction of testing set of position error data and its error.",
}
_COLOURS = {"linear": "tab:orange", "lstm": "tab:blue", "pso-lstm": "tab:red", "persistence": "tab:grey"}


@dataclass(frozen=True)
class _Budget:
    particles: int
    iterations: int
    epochs_max: int
    windows_per_epoch: int
    lstm_epochs: int


_FULL = _Budget(particles=6, iterations=5, epochs_max=40, windows_per_epoch=2048, lstm_epochs=10)
_QUICK = _Budget(particles=2, iterations=1, epochs_max=2, windows_per_epoch=64, lstm_epochs=1)


def _fmt(value: float) -> str:
    """How a metric is printed in the table and in every title."""
    return f"{value:.4g}" if math.isfinite(value) else "n/a"


def _load(recording: Path) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """(t_s, err_norm_m) at 50 Hz and the recording's metadata."""
    from predictor_service.data import read_recording

    cols, metadata = read_recording(recording)
    scenario = metadata.get("scenario")
    if scenario != PAPER_SCENARIO:
        raise ValueError(
            f"{recording}: a {scenario!r} flight; the paper's prediction study reads the "
            f"'{PAPER_SCENARIO}' flight (quav simulate --scenario {PAPER_SCENARIO} --controller smc "
            "--out X.npz)"
        )
    for needed in ("t_us", "err_norm_m"):
        if needed not in cols:
            raise ValueError(f"{recording}: not a telemetry recording (no column '{needed}')")
    t_us = np.asarray(cols["t_us"], dtype=np.float64)
    y = np.asarray(cols["err_norm_m"], dtype=np.float64)
    if len(t_us) < 2 or not np.all(np.isfinite(y)) or not np.all(np.diff(t_us) > 0):
        raise ValueError(f"{recording}: err_norm_m must be finite and t_us increasing over 2+ samples")
    dt_s = float(np.median(np.diff(t_us))) / 1e6
    step = max(1, round(SAMPLE_DT_S / dt_s))
    return t_us[::step] / 1e6, y[::step], dict(metadata)


def _models(seed: int, budget: _Budget) -> dict[str, Any]:
    from predictor_service.baselines import LinearAR, Persistence
    from predictor_service.lstm import Lstm, SearchedLstm, default_space
    from predictor_service.model import HyperParams
    from predictor_service.pso import Dimension, PsoOptions

    base = HyperParams(windows_per_epoch=budget.windows_per_epoch)
    space = tuple(
        Dimension("epochs", 1 if budget.epochs_max <= 2 else 2, budget.epochs_max, kind="int")
        if d.name == "epochs"
        else d
        for d in default_space(("err_norm",))
    )
    return {
        "linear": LinearAR(orders=(5, 10, 20, 50, 100), name="linear"),
        "lstm": Lstm(
            HyperParams(windows_per_epoch=budget.windows_per_epoch, epochs=budget.lstm_epochs),
            seed=seed,
            name="lstm",
        ),
        "pso-lstm": SearchedLstm(
            method="pso",
            rng=np.random.default_rng([seed, 1]),
            options=PsoOptions(particles=budget.particles, iterations=budget.iterations),
            feature_sets=("err_norm",),
            base=base,
            space=space,
            seed=seed,
            name="pso-lstm",
        ),
        "persistence": Persistence(),
    }


def run_paper_prediction(
    recording: Path, out_dir: Path, *, seed: int = 0, quick: bool = False
) -> dict[str, dict[str, float]]:
    """Figs. 17–21 and the metric table from the paper's flight (see the module doc); returns the
    test-set {model: {"mae", "mape", "rmse"}} for "linear", "lstm", "pso-lstm" and "persistence"."""
    from predictor_service import metrics
    from predictor_service.data import Flight, paper_split
    from predictor_service.threads import configure_torch_threads
    from predictor_service.trainable import evaluate

    recording, out_dir = Path(recording), Path(out_dir)
    configure_torch_threads()
    t_s, y, metadata = _load(recording)
    flight = Flight(0, 1, 0, str(recording), t_s, {"err_norm_m": y})
    split = paper_split([flight], train_fraction=TRAIN_FRACTION)
    (train,), (test,) = split.train, split.test
    if len(train) <= 200 or len(test) - test.score_from <= 2 * HORIZON:
        raise ValueError(f"{recording}: the flight is too short for the 70/30 study ({len(t_s)} samples)")
    budget = _QUICK if quick else _FULL
    models = _models(seed, budget)
    table: dict[str, dict[str, dict[str, float]]] = {"train": {}, "test": {}, "all": {}}
    traces: dict[str, dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]] = {"train": {}, "test": {}}
    extra: dict[str, Any] = {}
    for name, model in models.items():
        model.fit([train], horizon=HORIZON)
        pooled_true, pooled_pred = [], []
        for part, series in (("train", train), ("test", test)):
            fc = evaluate(model, [series], horizon=HORIZON)
            target_index = fc.rows[:, 1] + HORIZON
            traces[part][name] = (t_s[target_index], fc.y_true[:, -1], fc.y_pred[:, -1])
            table[part][name] = _scores(metrics, fc.y_true, fc.y_pred)
            pooled_true.append(fc.y_true)
            pooled_pred.append(fc.y_pred)
        table["all"][name] = _scores(metrics, np.concatenate(pooled_true), np.concatenate(pooled_pred))
        if name == "linear":
            extra["linear_order"] = model.order
        if name == "pso-lstm":
            extra["pso_best_hyper_parameters"] = {
                k: v for k, v in dataclasses.asdict(model.best).items() if k not in ("features", "batch_size")
            }
            extra["pso_trained_candidates"] = model.search_result.evaluations
            extra["pso_best_validation_rmse_m"] = model.search_result.best_fitness
        if name == "lstm":
            extra["lstm_hyper_parameters"] = {
                k: v
                for k, v in dataclasses.asdict(model.hyper_params).items()
                if k not in ("features", "batch_size")
            }
    out_dir.mkdir(parents=True, exist_ok=True)
    info = {
        "recording": recording.name,
        "scenario": metadata.get("scenario"),
        "controller": metadata.get("controller"),
        "samples_50hz": len(t_s),
        "train_samples": len(train),
        "test_samples": len(test) - test.score_from,
        "scored_from_sample": 99,
        "horizon_samples": HORIZON,
        "horizon_s": HORIZON * SAMPLE_DT_S,
        "dt_s": SAMPLE_DT_S,
        "split_t_s": float(t_s[len(train)]),
        "seed": seed,
        "quick": quick,
        "mape_floor_m": metrics.DEFAULT_MAPE_FLOOR_M,
        **extra,
    }
    titles = figure_titles(info, table)
    document = {"schema": "quav.paper-prediction/1", "run": info, "metrics": table, "figure_titles": titles}
    (out_dir / "prediction_metrics.json").write_text(json.dumps(document, indent=1) + "\n", encoding="utf-8")
    (out_dir / "prediction_metrics.md").write_text(_markdown(info, table), encoding="utf-8")
    _figures(out_dir, t_s, y, info, titles, traces)
    return {name: dict(table["test"][name]) for name in MODELS}


def _scores(metrics: Any, y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, float]:
    return {
        "mae": metrics.mae(y_true, y_pred),  # (eq. 64)
        "mape": metrics.mape(y_true, y_pred),  # (eq. 65), guarded at 1 cm
        "rmse": metrics.rmse(y_true, y_pred),  # (eq. 66)
    }


def _markdown(info: Mapping[str, Any], table: Mapping[str, Mapping[str, Mapping[str, float]]]) -> str:
    lines = [
        "# The paper's prediction study (Figs. 17–21) on the paper's flight",
        "",
        f"- flight: `{info['recording']}` ({info['scenario']}, controller {info['controller']}), "
        f"{info['samples_50hz']} samples at 50 Hz",
        f"- the paper's split: first 70 % trains ({info['train_samples']} samples, t < "
        f"{info['split_t_s']:g} s), last 30 % tests ({info['test_samples']} samples); every model is "
        f"scored from sample {info['scored_from_sample']} on",
        f"- target ‖P − P_d‖ (m), forecast {info['horizon_samples']} sample ({info['horizon_s']:g} s) ahead; "
        f"MAPE denominator max(|y|, {info['mape_floor_m']:g} m); seed {info['seed']}"
        + (" (quick: tiny training budgets)" if info["quick"] else ""),
        f"- linear fit order {info.get('linear_order')}; PSO-LSTM {info.get('pso_trained_candidates')} "
        f"trained candidates, best `{info.get('pso_best_hyper_parameters')}`; LSTM "
        f"`{info.get('lstm_hyper_parameters')}`",
        "",
        "| model | part | MAE (m) | MAPE (%) | RMSE (m) |",
        "|---|---|---:|---:|---:|",
    ]
    for name in MODELS:
        for part in ("train", "test", "all"):
            s = table[part][name]
            lines.append(f"| {name} | {part} | {_fmt(s['mae'])} | {_fmt(s['mape'])} | {_fmt(s['rmse'])} |")
    best = min(MODELS, key=lambda n: table["test"][n]["rmse"])
    lines += ["", f"Lowest test RMSE: {best}.", ""]
    return "\n".join(lines)


def figure_titles(
    info: Mapping[str, Any], table: Mapping[str, Mapping[str, Mapping[str, float]]]
) -> dict[int, str]:
    """Each figure's title: "Fig. N. <the paper's caption>", then what it shows, with the table's RMSEs."""
    ahead = f"{info['horizon_s']:g} s ({info['horizon_samples']} sample) ahead"
    flight = f"{info['scenario']}, {str(info['controller']).upper()}"
    titles = {
        17: f"Fig. 17. {CAPTIONS[17]}\n{flight}; linear fit {ahead}; RMSE over all scored samples "
        f"{_fmt(table['all']['linear']['rmse'])} m"
    }
    for part, numbers in (("train", (18, 19)), ("test", (20, 21))):
        rmses = ", ".join(f"{n.upper()} RMSE {_fmt(table[part][n]['rmse'])} m" for n in ("lstm", "pso-lstm"))
        where = "training set (first 70 %)" if part == "train" else "testing set (last 30 %)"
        for number in numbers:
            titles[number] = f"Fig. {number}. {CAPTIONS[number]}\n{flight}; {where}, {ahead}; {rmses}"
    return titles


def _figures(
    out_dir: Path,
    t_s: np.ndarray,
    y: np.ndarray,
    info: Mapping[str, Any],
    titles: Mapping[int, str],
    traces: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]]],
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def legend_outside(ax: Any) -> None:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)

    def save(fig: Any, number: int) -> None:
        fig.savefig(out_dir / f"fig{number}.png", dpi=110, bbox_inches="tight")
        plt.close(fig)

    # Fig. 17: the linear fit over all samples
    fig, ax = plt.subplots(figsize=(10, 3.6))
    ax.plot(t_s, y, color="k", lw=1, label="‖P − P_d‖ (actual)")
    for part in ("train", "test"):
        tt, _, pred = traces[part]["linear"]
        ax.plot(tt, pred, color=_COLOURS["linear"], lw=1, ls="--", label=f"linear fit ({part} set)")
    ax.axvline(info["split_t_s"], color="grey", ls=":", lw=1, label="train | test (70 / 30 %)")
    ax.set(xlabel="t (s)", ylabel="position error ‖P − P_d‖ (m)")
    ax.set_title(titles[17], fontsize=9)
    legend_outside(ax)
    save(fig, 17)

    pair = ("lstm", "pso-lstm")
    for part, fit_number, error_number in (("train", 18, 19), ("test", 20, 21)):
        tt, actual, _ = traces[part]["lstm"]
        # the fit: actual and both models
        fig, ax = plt.subplots(figsize=(10, 3.6))
        ax.plot(tt, actual, color="k", lw=1.2, label="actual")
        for n in pair:
            ax.plot(traces[part][n][0], traces[part][n][2], color=_COLOURS[n], lw=0.9, label=n.upper())
        ax.set(xlabel="t (s)", ylabel="position error ‖P − P_d‖ (m)")
        ax.set_title(titles[fit_number], fontsize=9)
        legend_outside(ax)
        save(fig, fit_number)
        # the prediction and its error: two panels
        fig, (top, bottom) = plt.subplots(2, 1, figsize=(10, 5.6), sharex=True)
        top.plot(tt, actual, color="k", lw=1.2, label="actual")
        for n in pair:
            tn, an, pn = traces[part][n]
            top.plot(tn, pn, color=_COLOURS[n], lw=0.9, label=f"{n.upper()} prediction")
            bottom.plot(tn, pn - an, color=_COLOURS[n], lw=0.9, label=f"{n.upper()} error")
        bottom.axhline(0, color="k", lw=0.5)
        top.set(ylabel="‖P − P_d‖ (m)")
        bottom.set(xlabel="t (s)", ylabel="prediction − actual (m)")
        top.set_title(titles[error_number], fontsize=9)
        legend_outside(top)
        legend_outside(bottom)
        save(fig, error_number)
