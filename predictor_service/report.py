"""`quav train`'s report: Markdown tables and the plots analogous to the paper's Figs. 17–21.

Plots use matplotlib's Agg backend (no display). Every forecast plotted is the one ``horizon`` samples
ahead (the last step of the forecast), drawn at the time it forecasts, for the first flight of the
paper split.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FlightTrace", "markdown", "write_plots"]


def _fmt(value: Any, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.{digits}g}" if isinstance(value, float) else str(value)


def markdown(report: Mapping[str, Any]) -> str:
    """The report as Markdown: dataset, search, and per split a table of every model × part × metric."""
    dataset = report["dataset"]
    lines = [
        "# PSO-LSTM tracking-error predictor: training report",
        "",
        f"- dataset: {dataset['flights']} flight segment(s), {dataset['samples']} samples "
        f"at {1 / dataset['dt_s']:g} Hz, sha256 `{dataset['sha256'][:16]}…`",
        f"- target: `err_norm_m` = ‖P − P_d‖; horizon {report['horizon']} samples "
        f"({report['horizon_s']:g} s); every metric pools all forecast steps 1..H of every window",
        f"- MAPE guard: denominator max(|y|, {report['mape_floor_m']:g} m); MASE scale: in-sample MAE of "
        "persistence at the same horizon on each split's training part",
        f"- search: PSO {report['search']['pso']['evaluations']} trained candidates "
        f"(stop: {report['search']['pso']['stop_reason']}), random search "
        f"{report['search']['random']['evaluations']}; fitness = RMSE on the validation slice "
        f"(last {report['config']['validation_fraction']:.0%} of each training series)",
        f"- PSO best validation RMSE {_fmt(report['search']['pso']['best_fitness'])} m with "
        f"`{report['search']['pso']['best_hyper_parameters']}`",
        f"- random-search best validation RMSE {_fmt(report['search']['random']['best_fitness'])} m with "
        f"`{report['search']['random']['best_hyper_parameters']}`",
        f"- wall time {report['timing']['total_s']:.1f} s (budget {report['config']['budget_s']:g} s)",
        f"- written to `model/`: the pso-lstm of the {report.get('shipped_split', 'paper')} split",
        "",
    ]
    for split in report["splits"]:
        lines += [
            f"## {split['name']} split",
            "",
            split["description"] + f" (MASE scale {_fmt(split['mase_scale'])} m)",
            "",
            "| model | part | MAE (m) | RMSE (m) | MAPE (%) | MASE | n |",
            "|---|---|---:|---:|---:|---:|---:|",
        ]
        for model in split["models"]:
            for part in ("train", "test"):
                s = model[part]
                lines.append(
                    f"| {model['name']} | {part} | {_fmt(s['mae'])} | {_fmt(s['rmse'])} | {_fmt(s['mape'])} "
                    f"| {_fmt(s['mase'])} | {s['n']} |"
                )
        truncated = [m["name"] for m in split["models"] if m.get("truncated")]
        if truncated:
            lines += ["", f"Training stopped by its time limit for: {', '.join(truncated)}."]
        lines.append("")
    targets = report.get("targets", {})
    if targets:
        lines += ["## Targets (test RMSE)", ""]
        for split, checks in targets.items():
            for name, ok in checks.items():
                lines.append(f"- {split} split, {name}: {'yes' if ok else 'NO'}")
        lines.append("")
    return "\n".join(lines)


@dataclass(frozen=True)
class FlightTrace:
    """One model's h-step-ahead forecasts on one flight: times and values of the forecast targets."""

    t_s: np.ndarray
    actual: np.ndarray
    predicted: np.ndarray


def _rmse(trace: FlightTrace) -> float:
    return float(np.sqrt(np.mean((trace.predicted - trace.actual) ** 2))) if len(trace.t_s) else math.nan


def write_plots(
    out: Path,
    *,
    flight_t_s: np.ndarray,
    flight_target: np.ndarray,
    split_t_s: float,
    linear_all: FlightTrace,
    train: Mapping[str, FlightTrace],
    test: Mapping[str, FlightTrace],
    convergence: Mapping[str, Sequence[float]],
    horizon_s: float,
) -> list[Path]:
    """Figs. 17–21 analogues and the search convergence, as PNG files in ``out``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths: list[Path] = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)

    ahead = f"{horizon_s:g} s ahead"
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(flight_t_s, flight_target, color="k", lw=1, label="‖P − P_d‖")
    ax.plot(linear_all.t_s, linear_all.predicted, color="tab:orange", lw=1, label=f"linear fit ({ahead})")
    ax.axvline(split_t_s, color="grey", ls="--", lw=1, label="train | test")
    ax.set(
        xlabel="t (s)",
        ylabel="error norm (m)",
        title=f"Fig. 17 analogue: linear fit, RMSE {_rmse(linear_all):.4g} m",
    )
    ax.legend(fontsize=8)
    save(fig, "fig17_linear_fit.png")

    for part, traces, fit_name, err_name, number in (
        ("train", train, "fig18_train_fit.png", "fig19_train_error.png", (18, 19)),
        ("test", test, "fig20_test_fit.png", "fig21_test_error.png", (20, 21)),
    ):
        fig, ax = plt.subplots(figsize=(9, 3.5))
        first = next(iter(traces.values()))
        ax.plot(first.t_s, first.actual, color="k", lw=1, label="actual")
        for name, trace in traces.items():
            ax.plot(trace.t_s, trace.predicted, lw=1, label=f"{name} (RMSE {_rmse(trace):.4g} m)")
        ax.set(
            xlabel="t (s)", ylabel="error norm (m)", title=f"Fig. {number[0]} analogue: {part} fit, {ahead}"
        )
        ax.legend(fontsize=8)
        save(fig, fit_name)
        fig, ax = plt.subplots(figsize=(9, 3.5))
        for name, trace in traces.items():
            ax.plot(trace.t_s, trace.predicted - trace.actual, lw=1, label=name)
        ax.axhline(0, color="k", lw=0.5)
        ax.set(
            xlabel="t (s)",
            ylabel="forecast error (m)",
            title=f"Fig. {number[1]} analogue: {part} error, {ahead}",
        )
        ax.legend(fontsize=8)
        save(fig, err_name)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, values in convergence.items():
        ax.plot(np.arange(1, len(values) + 1), values, marker=".", label=name)
    ax.set(xlabel="trained candidates", ylabel="best validation RMSE (m)", title="hyper-parameter search")
    ax.legend(fontsize=8)
    save(fig, "search_convergence.png")
    return paths
