"""`quav paper`'s closed-loop figures: the paper's Figs. 7–16 from the paper-mode flights.

Each PNG is titled with the paper's figure number and caption, and says which controller it shows:
the position errors (Figs. 8, 14) compare every controller that flew; the other figures show what
only the SMC has (m̂, d̂_F) or one controller's internals (its attitude commands, its U1 and U2), and
say "SMC". Legends sit outside the axes; every axis carries its unit; the mass steps of eq. 61 are
dashed grey lines. Written with matplotlib's Agg backend.
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from firmware_bridge.harness.result import SimResult

COLORS = MappingProxyType({"smc": "tab:blue", "pid": "tab:orange", "se3": "tab:green"})
NAMES = MappingProxyType({"smc": "SMC", "pid": "PID", "se3": "SE(3)"})

# (scenario, figure) → (the paper's number, its caption); None: the paper has no such figure
CAPTIONS: Mapping[str, Mapping[str, tuple[int, str] | None]] = MappingProxyType({
    "paper-time-varying": MappingProxyType({
        "track3d": (7, "The three-dimensional effect diagram of position tracking under time-varying "
                       "disturbance."),
        "position_error": (8, "The response diagram of position tracking error under time-varying "
                              "disturbance."),
        "attitude": (9, "The response diagram of attitude angle tracking under time-varying disturbance."),
        "control": (10, "The response of control input under time-varying disturbance."),
        "mass": (11, "The response of mass m and its adaptive estimation under time-varying disturbance."),
        "disturbance": (12, "The response of disturbance torque and its adaptive estimation under "
                            "time-varying disturbance."),
    }),
    "paper-constant": MappingProxyType({
        "track3d": (13, "The three-dimensional effect diagram of position tracking under constant "
                        "disturbance."),
        "position_error": (14, "The response diagram of position tracking error under constant disturbance."),
        "attitude": (15, "The response diagram of attitude angle tracking under constant disturbance."),
        "control": None,
        "mass": (16, "The response of mass m and its adaptive estimation under constant disturbance."),
        "disturbance": None,
    }),
})  # fmt: skip
_NOT_IN_PAPER = MappingProxyType({
    "control": "Control input under constant disturbance.",
    "disturbance": "Disturbance force and its adaptive estimation under constant disturbance.",
})  # fmt: skip
_CASE = MappingProxyType({
    "paper-time-varying": "spiral of eq. 60, mass 3.5 → 1.8 → 0.9 kg at 20 s and 40 s (eq. 61), d_F and d_Γ "
                          "of eqs. 62–63",
    "paper-constant": "spiral of eq. 60, mass steps of eq. 61, d_F = [0.35, 0.35, 0.45] N (the printed 45 N "
                      "cannot fly: docs/design.md §3 item 11), d_Γ = [0.25, 0.35, 0.15] N·m",
})  # fmt: skip
FIGURE_NAMES = ("track3d", "position_error", "attitude", "control", "mass", "disturbance")


def title(scenario: str, figure: str, shows: str) -> str:
    """ "Fig. N — caption" (wrapped), then what the figure shows and the flight."""
    entry = CAPTIONS.get(scenario, {}).get(figure)
    head = (
        f"Fig. {entry[0]} — {entry[1]}"
        if entry
        else f"Not in the paper — {_NOT_IN_PAPER.get(figure, figure)}"
    )
    case = _CASE.get(scenario, scenario)
    return "\n".join([*textwrap.wrap(head, 90), *textwrap.wrap(f"{shows}; {scenario}: {case}", 110)])


def figures(scenario: str, runs: Mapping[str, SimResult], out: Path) -> list[Path]:
    """Write the six PNGs of one paper case (``<scenario>_<figure>.png``, `FIGURE_NAMES`); ``runs``
    maps a controller name to its flight."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    smc = runs.get("smc")
    main_name = "smc" if smc is not None else next(iter(runs))
    main = runs[main_name]
    label = NAMES.get(main_name, main_name.upper())
    t = main.t_s
    steps = [float(x) for x in main.metadata.get("mass_times_s", [])[1:] if x <= (t[-1] if len(t) else 0)]
    written: list[Path] = []

    def mark_steps(ax: Any) -> None:
        for ts in steps:
            ax.axvline(ts, color="0.6", lw=0.8, ls="--", zorder=0)

    def save(fig: Any, figure: str) -> None:
        fig.align_ylabels()
        path = out / f"{scenario}_{figure}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight", pad_inches=0.15)
        plt.close(fig)
        written.append(path)

    def new(nrows: int, height: float, **kw: Any) -> tuple[Any, Any]:
        return plt.subplots(nrows, 1, figsize=(9, height), sharex=True, layout="constrained", **kw)

    # Figs. 7, 13: the 3-D track
    fig = plt.figure(figsize=(7, 6.5), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    ax.plot(*main.ref_enu_m.T, "k--", lw=1, label="reference P_d (eq. 60)")
    ax.plot(*main.pos_enu_m.T, color=COLORS.get(main_name, "tab:blue"), lw=1, label=f"{label}: position P")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    fig.legend(loc="outside lower center", ncol=2, frameon=False)
    fig.suptitle(title(scenario, "track3d", label), fontsize=9)
    save(fig, "track3d")

    # Figs. 8, 14: the position errors of every controller
    fig, axes = new(4, 9.5)
    for ctrl, run in runs.items():
        style = {"color": COLORS.get(ctrl), "lw": 1, "label": NAMES.get(ctrl, ctrl.upper())}
        for i in range(3):
            axes[i].plot(run.t_s, 100 * run.err_enu_m[:, i], **style)
        axes[3].plot(run.t_s, 100 * np.maximum(run.err_norm_m, 1e-9), **style)
    for i, name in enumerate(("e_x", "e_y", "e_z")):
        axes[i].set_ylabel(f"{name} (cm)")
    axes[3].set_ylabel("‖P − P_d‖ (cm, log)")
    axes[3].set_yscale("log")
    # the start (P = P_d at t = 0) would stretch the log axis down to the floor: scale from t = 0.5 s
    lows = [float(np.min(r.err_norm_m[r.t_s >= 0.5])) for r in runs.values() if np.any(r.t_s >= 0.5)]
    if lows:
        axes[3].set_ylim(bottom=max(50.0 * min(lows), 1e-7))
    for ax in axes:
        mark_steps(ax)
        ax.grid(alpha=0.3)
    axes[3].set_xlabel("t (s)")
    shown = ", ".join(NAMES.get(c, c.upper()) for c in runs)
    fig.legend(
        *axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=len(runs), frameon=False
    )
    fig.suptitle(title(scenario, "position_error", f"{shown}; e = P − P_d"), fontsize=9)
    save(fig, "position_error")

    # Figs. 9, 15: attitude and its command
    fig, axes = new(3, 7.5)
    color = COLORS.get(main_name, "tab:blue")
    for i, name in enumerate(("φ", "θ", "ψ")):
        axes[i].plot(t, main.euler_rad[:, i], color=color, lw=1.2, label="Θ = (φ, θ, ψ), measured")
        axes[i].plot(
            t, main.euler_cmd_rad[:, i], "k--", lw=0.9, label="Θ_d, commanded (eqs. 44–46; ψ_d = π/3)"
        )
        axes[i].set_ylabel(f"{name} (rad)")
        mark_steps(axes[i])
        axes[i].grid(alpha=0.3)
    axes[2].set_xlabel("t (s)")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=2, frameon=False)
    fig.suptitle(title(scenario, "attitude", label), fontsize=9)
    save(fig, "attitude")

    # Fig. 10 (and its constant-disturbance twin): U1 and U2
    fig, axes = new(4, 9.5)
    axes[0].plot(t, main.u1_n, color=color, lw=1)
    axes[0].set_ylabel("U1 (N)")
    late = t >= 0.5  # scale to the flight, not to the first yaw step (ψ = 0 → ψ_d = π/3 at t = 0)
    for i, name in enumerate(("U_φ", "U_θ", "U_ψ")):
        ax = axes[i + 1]
        u = main.u2_nm[:, i]
        ax.plot(t, u, color=color, lw=1)
        ax.set_ylabel(f"{name} (N·m)")
        if late.any() and len(u):
            lo, hi = float(u[late].min()), float(u[late].max())
            pad = 0.1 * max(hi - lo, 1e-3)
            ax.set_ylim(lo - pad, hi + pad)
            k = int(np.argmax(np.abs(u)))
            peak = f"peak {float(u[k]):.3g} N·m at t = {float(t[k]):.3f} s"
            ax.set_title(f"{name}: axis scaled from t = 0.5 s; {peak} (off scale)", fontsize=8)
    for ax in axes:
        mark_steps(ax)
        ax.grid(alpha=0.3)
    axes[3].set_xlabel("t (s)")
    fig.suptitle(title(scenario, "control", f"{label}: thrust U1 and torque U2 (eq. 53)"), fontsize=9)
    save(fig, "control")

    # Figs. 11, 16: m and m̂
    fig, ax = plt.subplots(figsize=(9, 4.2), layout="constrained")
    ax.plot(t, main.true_mass_kg, "k", lw=1.5, label="m, true (eq. 61)")
    ax.plot(t, main.mass_hat_kg, color=color, lw=1.2, label=f"m̂, {label}'s estimate (eqs. 26, 34–35)")
    ax.set_ylabel("mass (kg)")
    ax.set_xlabel("t (s)")
    ax.grid(alpha=0.3)
    fig.legend(loc="outside lower center", ncol=2, frameon=False)
    fig.suptitle(title(scenario, "mass", label), fontsize=9)
    save(fig, "mass")

    # Fig. 12 (and its twin): d_F and d̂_F (docs/design.md §3 item 15: the paper's Fig. 12 shows these)
    fig, axes = new(3, 7.5)
    true_label = "d_F, true (eq. 62)" if scenario == "paper-time-varying" else "d_F, true"
    for i, name in enumerate(("x", "y", "z")):
        axes[i].plot(t, main.true_d_f_n[:, i], "k", lw=1.5, label=true_label)
        axes[i].plot(t, main.d_hat_f_n[:, i], color=color, lw=1.2, label=f"d̂_F, {label}'s estimate (eq. 26)")
        axes[i].set_ylabel(f"d_F{name} (N)")
        mark_steps(axes[i])
        axes[i].grid(alpha=0.3)
    axes[2].set_xlabel("t (s)")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=2, frameon=False)
    shows = f"{label}: the force d_F and its estimate d̂_F"
    if CAPTIONS.get(scenario, {}).get("disturbance"):
        shows += ", which the paper's figure shows under its torque caption (docs/design.md §3 item 15)"
    fig.suptitle(title(scenario, "disturbance", shows), fontsize=9)
    save(fig, "disturbance")
    return written
