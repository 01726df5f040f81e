"""Tracking metrics of a run (the tables of `quav paper`), pure functions of a `SimResult`.

All errors are the Euclidean norm ‖P − P_d‖ (docs/design.md §3 item 15), sampled at the recording rate.

- ``rms_m`` / ``max_m``: over the whole run; ``rms_after_5s_m`` / ``max_after_5s_m``: from t = 5 s;
- ``segments``: per mass segment of the scenario's schedule, excluding the first ``settle_s`` (5 s)
  after each step (and after the start): the steady state;
- ``steps``: after each mass step, the peak error and the time until the error is back within
  ``band_m`` (5 cm) for good (None if it never is);
- ``effort_u1_rms_n`` (RMS of U1 − m·g with the true mass: the effort beyond hovering),
  ``effort_torque_rms_nm`` (RMS of ‖τ_body‖), both from t = 5 s (the paper scenarios start at ψ = 0
  with ψ_d = π/3, and that first yaw step would dominate a whole-run figure);
- saturation counts from the run's metadata (controller: U_z floor, tilt limit, thrust ceiling;
  allocation: thrust or roll/pitch cut; yaw: yaw torque cut);
- ``feasible``: False when the controller saturated on more than half the ticks (the printed
  45 N case of docs/design.md §3 item 11).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from firmware_bridge.harness.simulate import SimResult

SETTLE_S = 5.0
BAND_M = 0.05


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def _max(x: np.ndarray) -> float:
    return float(np.max(x)) if len(x) else float("nan")


def segment_bounds(result: SimResult) -> list[tuple[float, float, float]]:
    """(start_s, end_s, mass_kg) of each mass segment within the run."""
    t_end = float(result.t_s[-1]) if len(result.t_s) else 0.0
    return schedule_segments(result.metadata["mass_times_s"], result.metadata["mass_values_kg"], t_end)


def schedule_segments(
    times_s: Sequence[float], values_kg: Sequence[float], t_end: float
) -> list[tuple[float, float, float]]:
    """(start_s, end_s, mass_kg) of each segment of a mass schedule up to ``t_end``."""
    out = []
    for k, (t0, m) in enumerate(zip(times_s, values_kg, strict=True)):
        t1 = times_s[k + 1] if k + 1 < len(times_s) else math.inf
        if t0 <= t_end:
            out.append((float(t0), float(min(t1, t_end + 1e-9)), float(m)))
    return out


def tracking_metrics(
    result: SimResult, *, settle_s: float = SETTLE_S, band_m: float = BAND_M
) -> dict[str, Any]:
    """The metrics table row of one run (JSON-ready floats; NaN where undefined)."""
    t = result.t_s
    e = result.err_norm_m
    meta = result.metadata
    after = t >= settle_s
    segments = []
    for t0, t1, mass in segment_bounds(result):
        mask = (t >= t0 + settle_s) & (t < t1)
        segments.append({"start_s": t0, "end_s": t1, "mass_kg": mass, "rms_m": _rms(e[mask]),
                         "max_m": _max(e[mask])})  # fmt: skip
    steps = []
    for t0, t1, mass in segment_bounds(result)[1:]:
        mask = (t >= t0) & (t < t1)
        seg_t, seg_e = t[mask], e[mask]
        back = None
        if len(seg_e):
            outside = np.nonzero(seg_e > band_m)[0]
            if len(outside) == 0:
                back = 0.0
            elif outside[-1] + 1 < len(seg_e):
                back = float(seg_t[outside[-1] + 1] - t0)
        steps.append({"t_s": t0, "mass_kg": mass, "peak_m": _max(seg_e), "back_within_band_s": back})
    g = 9.81
    u1_excess = (result.u1_n - result.true_mass_kg * g)[after]
    torque = np.linalg.norm(result.torque_flu_nm[after], axis=1) if after.any() else np.array([])
    ticks = max(int(meta.get("ticks", 0)), 1)
    sat = int(meta.get("saturated_ticks_controller", 0))
    return {
        "scenario": meta.get("scenario"),
        "controller": meta.get("controller"),
        "mode": meta.get("mode"),
        "status": meta.get("status"),
        "rms_m": _rms(e),
        "max_m": _max(e),
        "rms_after_5s_m": _rms(e[after]),
        "max_after_5s_m": _max(e[after]),
        "segments": segments,
        "steps": steps,
        "effort_u1_rms_n": _rms(u1_excess),
        "effort_torque_rms_nm": _rms(torque),
        "saturated_ticks_controller": sat,
        "saturated_ticks_allocation": int(meta.get("saturated_ticks_allocation", 0)),
        "saturated_ticks_yaw": int(meta.get("saturated_ticks_yaw", 0)),
        "ticks": ticks,
        "feasible": sat <= ticks // 2 and meta.get("status") == "completed",
    }


def _cm(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{100 * x:.2f}"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """The metrics as a Markdown table (errors in cm)."""
    n_seg = max((len(r["segments"]) for r in rows), default=0)
    n_step = max((len(r["steps"]) for r in rows), default=0)
    head = ["scenario", "controller", "RMS", "max", "RMS >5 s", "max >5 s"]
    head += [f"seg {i + 1} RMS" for i in range(n_seg)]
    head += [f"step {i + 1} peak" for i in range(n_step)] + [f"step {i + 1} back (s)" for i in range(n_step)]
    head += ["U1 effort >5 s (N)", "τ effort >5 s (N·m)", "sat ctrl", "sat alloc", "sat yaw", "note"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r["scenario"]), str(r["controller"]), _cm(r["rms_m"]), _cm(r["max_m"]),
                 _cm(r["rms_after_5s_m"]), _cm(r["max_after_5s_m"])]  # fmt: skip
        cells += [_cm(s["rms_m"]) for s in r["segments"]] + ["—"] * (n_seg - len(r["segments"]))
        cells += [_cm(s["peak_m"]) for s in r["steps"]] + ["—"] * (n_step - len(r["steps"]))
        cells += [
            "never" if s["back_within_band_s"] is None else f"{s['back_within_band_s']:.2f}"
            for s in r["steps"]
        ] + ["—"] * (n_step - len(r["steps"]))
        cells += [f"{r['effort_u1_rms_n']:.3f}", f"{r['effort_torque_rms_nm']:.4f}",
                  str(r["saturated_ticks_controller"]), str(r["saturated_ticks_allocation"]),
                  str(r["saturated_ticks_yaw"])]  # fmt: skip
        note = (
            ""
            if r["feasible"]
            else f"INFEASIBLE: thrust saturated on {r['saturated_ticks_controller']} of {r['ticks']} ticks"
        )
        if r["status"] != "completed":
            note = f"{r['status']}; {note}"
        cells.append(note)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n\nErrors in cm: ‖P − P_d‖; segments exclude the 5 s after each mass step.\n"
