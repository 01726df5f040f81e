"""`quav train`'s report: Markdown tables and the plots analogous to the paper's Figs. 17–21.

Plots use matplotlib's Agg backend (no display). Every forecast plotted is the one ``horizon`` samples
ahead (the last step of the forecast), drawn at the time it forecasts, for one training flight of the
paper split (the first of those with the most test samples); every title names the flight, the split,
the part and the horizon, and the RMSEs it quotes are the report table's (every flight of that part,
every step 1..H), printed as the table prints them. Legends sit outside the axes, so they cover nothing.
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


def _pm(entry: Mapping[str, Any], digits: int = 4) -> str:
    return f"{_fmt(entry['mean'], digits)} ± {_fmt(entry['std'], 2)}"


def _steps(horizon: int) -> list[int]:
    """The horizon steps the Markdown per-step table shows (report.json has every step)."""
    return sorted({1, max(1, horizon // 4), max(1, horizon // 2), max(1, (3 * horizon) // 4), horizon})


def markdown(report: Mapping[str, Any]) -> str:
    """The report as Markdown: data, search, the multi-seed evaluation and the first seed's tables."""
    dataset = report["dataset"]
    checks = report.get("data_checks", {})
    safety = report.get("safety_stop", {})
    seeds = report.get("seeds", [report["config"]["seed"]])
    lines = [
        "# PSO-LSTM tracking-error predictor: training report",
        "",
        f"- training data: {', '.join(dataset['files'])}: {dataset['flights']} flight(s), "
        f"{dataset['samples']} samples at {1 / dataset['dt_s']:g} Hz, sha256 `{dataset['sha256'][:16]}…`",
    ]
    held = report.get("heldout")
    if held:
        lines.append(
            f"- fixed held-out set: {', '.join(held['files'])} (sha256 `{held['sha256'][:16]}…`): "
            f"{len(held['flights'])} flights, {held['what']}"
        )
    for entry in report.get("splits_not_made", []):
        lines.append(f"- **no {entry['split']} split**: {entry['why']}")
    lines += [
        f"- data checks: max_error_m = {_max_error(checks.get('max_error_m'))}; "
        f"{len(checks.get('cut_at_max_error', []))} flight(s) cut there"
        + "".join(
            f"; {c['flight']} (peak {_fmt(c['peak_m'])} m, {c['samples_excluded']} samples excluded)"
            for c in checks.get("cut_at_max_error", [])[:10]
        )
        + ("; … (every one in report.json)" if len(checks.get("cut_at_max_error", [])) > 10 else ""),
    ]
    for c in checks.get("runaways_not_cut", []):
        lines.append(
            f"- **warning**: {c['flight']} ({c['source']}) reaches {_fmt(c['peak_m'])} m, a likely runaway, "
            "and was trained on as it is (give --max-error-m M)"
        )
    pso, rand = report["search"]["pso"], report["search"]["random"]
    lines += [
        f"- target: `err_norm_m` = ‖P − P_d‖; horizon {report['horizon']} samples "
        f"({report['horizon_s']:g} s); pooled metrics pool every step 1..H of every window",
        f"- MAPE guard: denominator max(|y|, {report['mape_floor_m']:g} m); MASE scale: in-sample MAE of "
        "persistence at the same horizon on each split's training part (per step: the same scale)",
        f"- budget: PSO {report['config']['particles']} particles × {report['config']['iterations']} "
        f"iterations, random search as many candidates, at most {report['config']['epochs_max']} epochs "
        f"a candidate, final epochs {report['config']['final_epochs'] or 'each model’s own'}, "
        f"{report['config']['windows_per_epoch']} windows an epoch; seeds {', '.join(map(str, seeds))}",
        f"- seed {seeds[0]}: PSO {pso['evaluations']} trained candidates (stop: {pso['stop_reason']}), best "
        f"validation RMSE {_fmt(pso['best_fitness'])} m with `{pso['best_hyper_parameters']}`",
        f"- seed {seeds[0]}: random search {rand['evaluations']} candidates, best validation RMSE "
        f"{_fmt(rand['best_fitness'])} m with `{rand['best_hyper_parameters']}`",
        f"- wall time {report['timing']['total_s']:.1f} s; safety stop "
        + (
            "off"
            if safety.get("budget_s") is None
            else f"{safety['budget_s']:g} s, "
            + (
                "**FIRED**: cut short " + ", ".join(safety["cut_short"])
                if safety.get("fired")
                else "not reached"
            )
        ),
        f"- written: card.json + model.safetensors, the pso-lstm of seed {seeds[0]} on the "
        f"{report.get('shipped_split', 'paper')} split",
        "",
    ]
    evaluation = report.get("evaluation", {})
    horizon = report["horizon"]
    order = sorted(evaluation, key=lambda name: name != "held-out")  # the fixed held-out set first
    for name in order:
        split = evaluation[name]
        n = split["seeds"]
        lines += [
            f"## Evaluation: {name} split, test part, mean ± std over {n} seed(s)",
            "",
            split["description"],
            "",
            "| model | MAE (m) | RMSE (m) | MAPE (%) | MASE | RMSE / persistence "
            "| last step: RMSE / persistence |",
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        for model, e in split["models"].items():
            lines.append(
                f"| {model} | {_pm(e['mae'])} | {_pm(e['rmse'])} | {_pm(e['mape'])} | {_pm(e['mase'])} "
                f"| {_pm(e['rmse_ratio_to_persistence'])} | {_pm(e['rmse_ratio_to_persistence_last_step'])} |"
            )
        steps = _steps(horizon)
        lines += [
            "",
            f"Per horizon step ({name} split, test part, mean over {n} seed(s); RMSE in m / skill = "
            "1 − RMSE/RMSE_persistence; every step in report.json):",
            "",
            "| model | "
            + " | ".join(f"h = {h} ({h * report['horizon_s'] / horizon:g} s)" for h in steps)
            + " |",
            "|---|" + "---:|" * len(steps),
        ]
        for model, e in split["models"].items():
            cells = [
                f"{_fmt(e['rmse_by_step']['mean'][h - 1])} / {_fmt(e['skill_by_step']['mean'][h - 1], 3)}"
                for h in steps
            ]
            lines.append(f"| {model} | " + " | ".join(cells) + " |")
        lines.append("")
    for split in report["splits"]:
        lines += [
            f"## {split['name']} split, seed {seeds[0]}: train and test parts",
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
            lines += ["", f"Cut short by the safety stop: {', '.join(truncated)}."]
        lines.append("")
    targets = report.get("targets", {})
    if targets:
        lines += [f"## Targets (test RMSE, seed {seeds[0]})", ""]
        for split, checks_ in targets.items():
            for name, ok in checks_.items():
                lines.append(f"- {split} split, {name}: {'yes' if ok else 'NO'}")
        lines.append("")
    return "\n".join(lines)


@dataclass(frozen=True)
class FlightTrace:
    """One model's h-step-ahead forecasts on one flight: times and values of the forecast targets."""

    t_s: np.ndarray
    actual: np.ndarray
    predicted: np.ndarray


def write_plots(
    out: Path,
    *,
    flight_name: str,
    flight_t_s: np.ndarray,
    flight_target: np.ndarray,
    split_t_s: float,
    linear_all: FlightTrace,
    train: Mapping[str, FlightTrace],
    test: Mapping[str, FlightTrace],
    table_rmse: Mapping[tuple[str, str], float],
    convergence: Mapping[str, Sequence[float]],
    horizon: int,
    dt_s: float,
    evaluation: Mapping[str, Any],
    seed: int,
) -> list[Path]:
    """Figs. 17–21 analogues, the search convergence and the skill against the horizon step, as PNG
    files in ``out``; returns their paths. ``table_rmse[(model, part)]`` is the paper split's table."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    paths: list[Path] = []

    def save(fig: Any, name: str) -> None:
        path = out / name
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        paths.append(path)

    def outside(ax: Any) -> None:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)

    horizon_s = horizon * dt_s
    ahead = f"forecast {horizon_s:g} s ({horizon} samples) ahead"
    where = f"flight {flight_name}, paper split (first 70 % train, last 30 % test), seed {seed}"

    def table(names: Sequence[str], part: str) -> str:
        return ", ".join(f"{n} {_fmt(table_rmse[(n, part)])} m" for n in names)

    fig, ax = plt.subplots(figsize=(10, 3.6))
    ax.plot(flight_t_s, flight_target, color="k", lw=1, label="‖P − P_d‖ (actual)")
    ax.plot(linear_all.t_s, linear_all.predicted, color="tab:orange", lw=1, label="linear-ar forecast")
    ax.axvline(split_t_s, color="grey", ls="--", lw=1, label="train | test")
    ax.set(xlabel="t (s)", ylabel="position error ‖P − P_d‖ (m)")
    ax.set_title(
        f"Fig. 17 analogue: linear fit over all samples; {where}; {ahead}\n"
        f"table RMSE (all flights, steps 1..{horizon}): train {_fmt(table_rmse[('linear-ar', 'train')])} m, "
        f"test {_fmt(table_rmse[('linear-ar', 'test')])} m",
        fontsize=9,
    )
    outside(ax)
    save(fig, "fig17_linear_fit.png")

    for part, traces, fit_name, err_name, (n_fit, n_err) in (
        ("train", train, "fig18_train_fit.png", "fig19_train_error.png", (18, 19)),
        ("test", test, "fig20_test_fit.png", "fig21_test_error.png", (20, 21)),
    ):
        names = list(traces)
        rmse_line = f"table RMSE ({part} part, all flights, steps 1..{horizon}): {table(names, part)}"
        fig, ax = plt.subplots(figsize=(10, 3.6))
        first = next(iter(traces.values()))
        ax.plot(first.t_s, first.actual, color="k", lw=1, label="actual")
        for name, trace in traces.items():
            ax.plot(trace.t_s, trace.predicted, lw=1, label=name)
        ax.set(xlabel="t (s)", ylabel="position error ‖P − P_d‖ (m)")
        ax.set_title(f"Fig. {n_fit} analogue: {part} part fit; {where}; {ahead}\n{rmse_line}", fontsize=9)
        outside(ax)
        save(fig, fit_name)
        fig, ax = plt.subplots(figsize=(10, 3.6))
        for name, trace in traces.items():
            ax.plot(trace.t_s, trace.predicted - trace.actual, lw=1, label=name)
        ax.axhline(0, color="k", lw=0.5)
        ax.set(xlabel="t (s)", ylabel="forecast − actual (m)")
        ax.set_title(f"Fig. {n_err} analogue: {part} part error; {where}; {ahead}\n{rmse_line}", fontsize=9)
        outside(ax)
        save(fig, err_name)

    fig, ax = plt.subplots(figsize=(7, 3.6))
    for name, values in convergence.items():
        ax.plot(np.arange(1, len(values) + 1), values, marker=".", label=name)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set(xlabel="trained candidates (count)", ylabel="best validation RMSE so far (m)")
    ax.set_title(f"Hyper-parameter search, seed {seed}: validation slice of the training flights", fontsize=9)
    outside(ax)
    save(fig, "search_convergence.png")

    if evaluation:
        splits = list(evaluation)
        fig, axes = plt.subplots(
            len(splits), 1, figsize=(10, 3.6 * len(splits)), squeeze=False, layout="constrained"
        )
        steps = np.arange(1, horizon + 1)
        for ax, name in zip(axes[:, 0], splits, strict=True):
            entry = evaluation[name]
            for model, e in entry["models"].items():
                if model == "persistence":
                    continue
                mean = np.asarray(e["skill_by_step"]["mean"], dtype=float)
                std = np.asarray(e["skill_by_step"]["std"], dtype=float)
                (line,) = ax.plot(steps, mean, lw=1.2, label=model)
                ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.15, lw=0)
            ax.axhline(0, color="k", lw=0.6, label="persistence (skill 0)")
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            ax.set(
                xlabel=f"horizon step h (samples of {dt_s:g} s; h = {horizon} is {horizon_s:g} s)",
                ylabel="skill 1 − RMSE_h / RMSE_h,persistence",
            )
            ax.set_title(
                f"Skill against horizon step: {name} split, test part, mean ± std over {entry['seeds']} "
                "seed(s)",
                fontsize=9,
            )
            outside(ax)
        save(fig, "skill_by_horizon.png")
    return paths


def _max_error(value: float | None) -> str:
    return "off" if value is None else f"{value:g} m"
