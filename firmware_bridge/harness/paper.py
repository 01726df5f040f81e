"""`quav paper --out DIR`: the paper's closed-loop figures (Figs. 7–16) and the metrics tables.

Flies each scenario with each controller in process (`firmware_bridge.harness.simulate`), then writes:

- for each paper case (``paper-time-varying``: Figs. 7–12; ``paper-constant``: Figs. 13–16) six PNGs:
  ``<scenario>_track3d.png`` (3-D track), ``_position_error.png`` (e_x, e_y, e_z, and ‖e‖ of every
  controller), ``_attitude.png`` (φ, θ, ψ and their commands), ``_control.png`` (U1 and U2),
  ``_mass.png`` (m and m̂), ``_disturbance.png`` (d_F and d̂_F; docs/design.md §3 item 15);
- ``metrics.json`` and ``metrics.md``: one row per (scenario, controller), see
`firmware_bridge.harness.metrics`,
  including the infeasible 45 N case (reported, never a crash) and the realistic ``sitl-*`` scenarios.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from firmware_bridge.control import ControllerSpecError
from firmware_bridge.harness.metrics import markdown_table, tracking_metrics
from firmware_bridge.harness.simulate import SimResult, simulate
from quav_sitl.contracts.config import ConfigError
from quav_sitl.tools.options import build_config

log = logging.getLogger("firmware_bridge.harness.paper")

PAPER_CASES = ("paper-time-varying", "paper-constant")
DEFAULT_SCENARIOS = (
    "paper-time-varying", "paper-constant", "paper-constant-infeasible", "sitl-time-varying", "sitl-constant",
)  # fmt: skip
DEFAULT_CONTROLLERS = ("smc", "pid", "se3")
_COLORS = MappingProxyType({"smc": "tab:blue", "pid": "tab:orange", "se3": "tab:green"})


@dataclass(frozen=True)
class PaperConfig:
    out: str = "paper-out"
    scenarios: tuple[str, ...] = DEFAULT_SCENARIOS
    controllers: tuple[str, ...] = DEFAULT_CONTROLLERS
    duration_s: float | None = None
    jobs: int = 1
    save_runs: bool = False
    instance: int = 0
    log_level: str = "INFO"
    scenario_overrides: dict[str, Any] = field(default_factory=dict)


def _fly(job: tuple[str, str, float | None, dict[str, Any]]) -> SimResult:
    scenario, controller, duration, overrides = job
    return simulate(scenario, controller=controller, duration_s=duration, overrides=overrides)


def _figures(scenario: str, runs: dict[str, SimResult], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    main = runs.get("smc") or next(iter(runs.values()))
    name = str(main.metadata["controller"]).upper()
    t = main.t_s
    written: list[Path] = []

    def save(fig, suffix: str) -> None:  # type: ignore[no-untyped-def]
        path = out / f"{scenario}_{suffix}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*main.ref_enu_m.T, "k--", lw=1, label="reference (eq. 60)")
    ax.plot(
        *main.pos_enu_m.T, color=_COLORS.get(str(main.metadata["controller"]), "tab:blue"), lw=1, label=name
    )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend()
    save(fig, "track3d")

    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    for i, label in enumerate(("e_x", "e_y", "e_z")):
        axes[i].plot(t, main.err_enu_m[:, i], lw=1)
        axes[i].set_ylabel(f"{label} (m)")
    for ctrl, run in runs.items():
        axes[3].plot(run.t_s, run.err_norm_m, lw=1, color=_COLORS.get(ctrl), label=ctrl.upper())
    axes[3].set_ylabel("‖e‖ (m)")
    axes[3].set_yscale("log")
    axes[3].legend()
    axes[3].set_xlabel("t (s)")
    save(fig, "position_error")

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, label in enumerate(("φ", "θ", "ψ")):
        axes[i].plot(t, main.euler_rad[:, i], lw=1, label=label)
        axes[i].plot(t, main.euler_cmd_rad[:, i], "--", lw=1, label=f"{label}_d")
        axes[i].set_ylabel(f"{label} (rad)")
        axes[i].legend(loc="upper right")
    axes[2].set_xlabel("t (s)")
    save(fig, "attitude")

    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    axes[0].plot(t, main.u1_n, lw=1)
    axes[0].set_ylabel("U1 (N)")
    late = t >= 0.5  # scale to the flight, not to the first yaw step (ψ = 0 → ψ_d = π/3 at t = 0)
    for i, label in enumerate(("U_φ", "U_θ", "U_ψ")):
        ax = axes[i + 1]
        u = main.u2_nm[:, i]
        ax.plot(t, u, lw=1)
        ax.set_ylabel(f"{label} (N·m)")
        if late.any() and len(u):
            lo, hi = float(u[late].min()), float(u[late].max())
            pad = 0.1 * max(hi - lo, 1e-3)
            ax.set_ylim(lo - pad, hi + pad)
            peak = float(u[np.argmax(np.abs(u))])
            ax.set_title(f"peak {peak:.3g} N·m at t = {float(t[np.argmax(np.abs(u))]):.3f} s", fontsize=8)
    axes[3].set_xlabel("t (s)")
    save(fig, "control")

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, main.true_mass_kg, "k", lw=1.5, label="m (eq. 61)")
    ax.plot(t, main.mass_hat_kg, lw=1, label="m̂")
    ax.set_ylabel("mass (kg)")
    ax.set_xlabel("t (s)")
    ax.legend()
    save(fig, "mass")

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, label in enumerate(("x", "y", "z")):
        axes[i].plot(t, main.true_d_f_n[:, i], "k", lw=1.5, label=f"d_F{label}")
        axes[i].plot(t, main.d_hat_f_n[:, i], lw=1, label=f"d̂_F{label}")
        axes[i].set_ylabel("N")
        axes[i].legend(loc="upper right")
    axes[2].set_xlabel("t (s)")
    save(fig, "disturbance")
    return written


def main(config: PaperConfig) -> int:
    """Fly, score and plot; 0 on success, 2 on a bad option."""
    logging.basicConfig(level=config.log_level, format="%(levelname)s %(name)s: %(message)s")
    out = Path(config.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        log.error("cannot create %s: %s", out, exc)
        return 2
    if config.jobs < 1:
        log.error("jobs must be >= 1, got %d", config.jobs)
        return 2
    jobs = [
        (s, c, config.duration_s, config.scenario_overrides)
        for s in config.scenarios
        for c in config.controllers
    ]
    try:
        if config.jobs > 1:
            with ProcessPoolExecutor(max_workers=config.jobs) as pool:
                results = list(pool.map(_fly, jobs))
        else:
            results = []
            for job in jobs:
                log.info("flying %s with %s", job[0], job[1])
                results.append(_fly(job))
    except (ConfigError, ControllerSpecError, ValueError, OSError) as exc:
        log.error("%s", exc)
        return 2
    rows = []
    by_scenario: dict[str, dict[str, SimResult]] = {}
    for (scenario, controller, _, _), result in zip(jobs, results, strict=True):
        rows.append(tracking_metrics(result))
        by_scenario.setdefault(scenario, {})[controller] = result
        if config.save_runs:
            result.save(out / f"{scenario}_{controller}.npz")
    (out / "metrics.json").write_text(json.dumps(_json_safe(rows), indent=2) + "\n", encoding="utf-8")
    (out / "metrics.md").write_text("# Closed-loop metrics\n\n" + markdown_table(rows), encoding="utf-8")
    for scenario in config.scenarios:
        if scenario in PAPER_CASES and scenario in by_scenario:
            _figures(scenario, by_scenario[scenario], out)
    log.info("wrote %s", out)
    return 0


def _json_safe(value):  # type: ignore[no-untyped-def]
    """NaN and infinities as null (strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``quav paper`` options (the CLI adds the common ones). Defaults live in `PaperConfig`."""
    sup = argparse.SUPPRESS
    parser.add_argument("--out", default=sup, help="output directory (paper-out)")
    parser.add_argument(
        "--scenarios", nargs="+", default=sup, help=f"scenarios ({' '.join(DEFAULT_SCENARIOS)})"
    )
    parser.add_argument("--controllers", nargs="+", default=sup, help="controllers (smc pid se3)")
    parser.add_argument("--jobs", type=int, default=sup, help="runs in parallel processes (1)")
    parser.add_argument("--save-runs", action="store_true", default=sup, help="also write every run as NPZ")


def run(args: argparse.Namespace) -> int:
    return main(build_config(PaperConfig, args))
