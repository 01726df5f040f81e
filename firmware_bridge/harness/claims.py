"""The paper's claims, each beside what the stack measures and a verdict: `quav paper`'s ``claims.md``.

The paper (Simulation section) makes qualitative claims; each `Claim` here states one, the figure it
rests on, the measured figure and a `Verdict` by a rule written in its ``rule``. The tracking claims
come from the paper-mode flights of `firmware_bridge.harness.paper`; the prediction claim from the
metrics the prediction step returns ({model: {"mae", "mape", "rmse"}}, plain values, so that this
module never imports the predictor); the linear-theory rows (`TheoryCheck`) from constant-mass flights
beside `firmware_bridge.harness.linear_theory` (docs/design.md §4).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from types import MappingProxyType

import numpy as np

from firmware_bridge.harness.linear_theory import steady_state_error
from firmware_bridge.harness.metrics import BAND_M, SETTLE_S, segment_bounds, tracking_metrics
from firmware_bridge.harness.paper_figures import NAMES
from firmware_bridge.harness.result import SimResult
from quav_sitl.contracts.params import load_setup

# the rules' thresholds (stated in claims.md beside each verdict)
JUMP_RATIO = 5.0  # an "error jump": the peak after a mass step over the steady state before it
SIGMA_HOLDS = 0.02  # σ1 "converges to zero": its last-5 s RMS below 2 % of its peak after the step …
SIGMA_PARTLY = 0.10  # … "partly" below 10 %
ATTITUDE_RAD = math.radians(1.0)  # attitude "tracks accurately": within 1° after the first 5 s
MASS_REL = 0.05  # m̂ "estimates" m: within 5 % at the end of each segment
THEORY_TOLERANCE = 0.15  # linear theory beside the simulated steady state
THEORY_FLIGHTS = ((0.9, 120.0), (1.8, 120.0), (3.5, 120.0), (3.5, 300.0))  # (mass kg, flight s)
CASES = MappingProxyType({"paper-time-varying": "time-varying disturbance (eqs. 62–63)",
                          "paper-constant": "constant disturbance"})  # fmt: skip
FIGURES = MappingProxyType({
    "tracking": {"paper-time-varying": "Figs. 7–8", "paper-constant": "Figs. 13–14"},
    "jumps": {"paper-time-varying": "Figs. 8, 11", "paper-constant": "Figs. 14, 16"},
    "sigma": {"paper-time-varying": "Figs. 11–12, Remark 5", "paper-constant": "Fig. 16, Remark 5"},
    "attitude": {"paper-time-varying": "Fig. 9", "paper-constant": "Fig. 15"},
    "mass": {"paper-time-varying": "Fig. 11", "paper-constant": "Fig. 16"},
})  # fmt: skip


class Verdict(enum.Enum):
    HOLDS = "holds"
    PARTLY = "partly"
    DOES_NOT_HOLD = "does not hold"
    NOT_RUN = "not run"


@dataclass(frozen=True)
class Claim:
    claim: str  # what the paper says
    case: str  # which of its simulations (the disturbance case), or "prediction study"
    where: str  # the figures (and text) it rests on
    measured: str  # the figure the stack measures
    verdict: Verdict
    rule: str  # how the verdict follows from the measured figure


def _cm(x: float) -> str:
    return f"{100 * x:.2f} cm"


def _range(values: Sequence[float], fmt=_cm) -> str:  # type: ignore[no-untyped-def]
    lo, hi = min(values), max(values)
    return fmt(lo) if math.isclose(lo, hi, rel_tol=1e-3) else f"{fmt(lo)} – {fmt(hi)}"


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


# ------------------------------------------------------------------------------------- tracking claims


def tracking_claims(runs: Mapping[str, Mapping[str, SimResult]]) -> list[Claim]:
    """The control claims from the paper-mode flights ``runs[scenario][controller]`` (the SMC's; the
    baselines' steady states are quoted beside it when they flew)."""
    flown = [(s, c) for s, c in CASES.items() if "smc" in runs.get(s, {})]
    out = [_precise_tracking(s, c, runs[s]) for s, c in flown]
    for make in (_jumps, _sigma, _attitude, _mass):
        out += [make(s, c, runs[s]["smc"]) for s, c in flown]
    return out


def _too_short(claim: str, case: str, where: str) -> Claim:
    return Claim(claim, case, where, "the flight is too short to measure it", Verdict.NOT_RUN, "")


def _precise_tracking(scenario: str, case: str, runs: Mapping[str, SimResult]) -> Claim:
    claim = "precise position tracking"
    row = tracking_metrics(runs["smc"])
    steady = [s["rms_m"] for s in row["segments"] if math.isfinite(s["rms_m"])]
    if not steady:
        return _too_short(claim, case, FIGURES["tracking"][scenario])
    peaks = [s["peak_m"] for s in row["steps"]]
    measured = f"SMC steady-state RMS per mass segment {_range(steady)}"
    if peaks:
        measured += f"; after the mass steps the error peaks at {_range(peaks)}"
    others = [
        f"{NAMES.get(name, name.upper())} {_range([s['rms_m'] for s in tracking_metrics(run)['segments']])}"
        for name, run in runs.items()
        if name != "smc"
    ]
    if others:
        measured += f" (steady state of the baselines: {', '.join(others)})"
    if any(not math.isfinite(x) or x >= BAND_M for x in steady):
        verdict = Verdict.DOES_NOT_HOLD
    elif row["max_after_5s_m"] >= BAND_M:
        verdict = Verdict.PARTLY
    else:
        verdict = Verdict.HOLDS
    return Claim(
        claim,
        case,
        FIGURES["tracking"][scenario],
        measured,
        verdict,
        f"holds if ‖P − P_d‖ stays within {_cm(BAND_M)} after the first {SETTLE_S:g} s; partly if only "
        f"the steady state (each segment without its first {SETTLE_S:g} s) is within it",
    )


def _jumps(scenario: str, case: str, run: SimResult) -> Claim:
    row = tracking_metrics(run)
    t, e = run.t_s, run.err_norm_m
    ratios, parts = [], []
    for step in row["steps"]:
        before = (t >= step["t_s"] - SETTLE_S) & (t < step["t_s"])
        base = _rms(e[before])
        ratios.append(step["peak_m"] / base if base > 0 else math.inf)
        parts.append(f"{step['t_s']:g} s: {_cm(base)} → {_cm(step['peak_m'])} (×{ratios[-1]:.0f})")
    if not ratios:
        return _too_short("the error jumps at each mass step", case, FIGURES["jumps"][scenario])
    verdict = Verdict.HOLDS if all(r >= JUMP_RATIO for r in ratios) else (
        Verdict.PARTLY if any(r >= JUMP_RATIO for r in ratios) else Verdict.DOES_NOT_HOLD
    )  # fmt: skip
    return Claim(
        "the error jumps at each mass step, every 20 s",
        case,
        FIGURES["jumps"][scenario],
        "‖P − P_d‖ RMS in the 5 s before → peak after the step: " + "; ".join(parts),
        verdict,
        f"holds if every peak is at least {JUMP_RATIO:g}× the steady state before it (the text's "
        "'every 10 seconds' is a slip: docs/design.md §3 item 10)",
    )


def _sigma(scenario: str, case: str, run: SimResult) -> Claim:
    t = run.t_s
    sigma = np.linalg.norm(run.sigma1, axis=1)
    m_err = run.true_mass_kg - run.mass_hat_kg
    d_err = np.linalg.norm(run.true_d_f_n - run.d_hat_f_n, axis=1)
    ratios, finals, m_final, d_final = [], [], [], []
    for t0, t1, _ in segment_bounds(run):
        seg = (t >= t0) & (t < t1)
        late = (t >= t1 - SETTLE_S) & (t < t1)
        if not late.any():
            continue
        finals.append(_rms(sigma[late]))
        ratios.append(finals[-1] / float(sigma[seg].max()))
        m_final.append(abs(float(np.mean(m_err[late]))))
        d_final.append(float(np.mean(d_err[late])))
    claim = "σ1 converges to zero while d̃_F and m̃ stay bounded and do not converge"
    if not ratios:
        return _too_short(claim, case, FIGURES["sigma"][scenario])
    finite = bool(np.all(np.isfinite(sigma)) and np.all(np.isfinite(m_err)) and np.all(np.isfinite(d_err)))
    worst = max(ratios) if ratios else math.inf
    measured = (
        f"‖σ1‖ over the last 5 s of each segment {_range(finals, lambda x: f'{100 * x:.2f} cm/s')} "
        f"({_range(ratios, lambda x: f'{100 * x:.1f} %')} of its peak after the step); "
        f"|m̃| {_range(m_final, lambda x: f'{x:.3f} kg')}, ‖d̃_F‖ {_range(d_final, lambda x: f'{x:.2f} N')} "
        f"at the segments' ends (largest over the flight |m̃| {float(np.abs(m_err).max()):.2f} kg, "
        f"‖d̃_F‖ {float(d_err.max()):.2f} N)"
    )
    if not finite:
        verdict = Verdict.DOES_NOT_HOLD
    elif worst < SIGMA_HOLDS:
        verdict = Verdict.HOLDS
    elif worst < SIGMA_PARTLY:
        verdict = Verdict.PARTLY
    else:
        verdict = Verdict.DOES_NOT_HOLD
    if scenario == "paper-time-varying" and verdict is not Verdict.HOLDS:
        measured += "; eq. 62's disturbance keeps σ1 from zero (linear theory below)"
    return Claim(
        claim,
        case,
        FIGURES["sigma"][scenario],
        measured,
        verdict,
        f"holds if ‖σ1‖'s last-5 s RMS is below {100 * SIGMA_HOLDS:g} % of its peak in every segment, partly "
        f"below {100 * SIGMA_PARTLY:g} %, with every estimate error finite",
    )


def _attitude(scenario: str, case: str, run: SimResult) -> Claim:
    claim = "the attitude tracks its command accurately"
    after = run.t_s >= SETTLE_S
    if not after.any():
        return _too_short(claim, case, FIGURES["attitude"][scenario])
    err = np.abs(run.euler_rad[after] - run.euler_cmd_rad[after])
    worst = err.max(axis=0)
    measured = "largest |Θ − Θ_d| after 5 s: " + ", ".join(
        f"{name} {1000 * w:.2f} mrad" for name, w in zip(("φ", "θ", "ψ"), worst, strict=True)
    )
    verdict = Verdict.HOLDS if np.all(worst < ATTITUDE_RAD) else Verdict.DOES_NOT_HOLD
    return Claim(
        claim,
        case,
        FIGURES["attitude"][scenario],
        measured,
        verdict,
        f"holds if every angle is within {math.degrees(ATTITUDE_RAD):g}° ({1000 * ATTITUDE_RAD:.1f} mrad) of "
        f"its command after the first {SETTLE_S:g} s",
    )


def _mass(scenario: str, case: str, run: SimResult) -> Claim:
    t = run.t_s
    rel, parts = [], []
    for t0, t1, mass in segment_bounds(run):
        late = (t >= t1 - 1.0) & (t < t1)
        if not late.any() or t1 - t0 < 2.0:
            continue
        m_hat = float(np.mean(run.mass_hat_kg[late]))
        rel.append(abs(m_hat - mass) / mass)
        parts.append(f"{mass:g} kg → m̂ {m_hat:.3f} kg ({100 * (m_hat - mass) / mass:+.1f} %)")
    claim = "m̂ estimates the mass through each step"
    if not rel:
        return _too_short(claim, case, FIGURES["mass"][scenario])
    verdict = (
        Verdict.HOLDS if all(r < MASS_REL for r in rel) else
        Verdict.PARTLY if any(r < MASS_REL for r in rel) else Verdict.DOES_NOT_HOLD
    )  # fmt: skip
    return Claim(
        claim,
        case,
        FIGURES["mass"][scenario],
        "at each segment's end: " + "; ".join(parts),
        verdict,
        f"holds if m̂ is within {100 * MASS_REL:g} % of m at the end of every segment; m̂ and d̂_z are not "
        "separately identifiable on the spiral (firmware_bridge/control/README.md)",
    )


# ------------------------------------------------------------------------------------- prediction


def prediction_claim(metrics: Mapping[str, Mapping[str, float]] | None) -> Claim:
    """'PSO-LSTM predicts better than LSTM' (Figs. 18–21) from the test-set metrics of the prediction
    step ({"linear"|"lstm"|"pso-lstm"|"persistence": {"mae", "mape", "rmse"}}), or not run (None)."""
    claim = "PSO-LSTM predicts the position error better than LSTM (test set of the paper's 70/30 split)"
    where = "Figs. 18–21"
    rule = "holds if PSO-LSTM's test RMSE is below LSTM's; partly if only its MAE or MAPE is"
    if metrics is None:
        return Claim(
            claim, "prediction study", where, "the prediction step did not run", Verdict.NOT_RUN, rule
        )
    pso, lstm = metrics["pso-lstm"], metrics["lstm"]
    measured = (
        f"test RMSE PSO-LSTM {1000 * pso['rmse']:.3g} mm, LSTM {1000 * lstm['rmse']:.3g} mm "
        f"(MAE {1000 * pso['mae']:.3g} vs {1000 * lstm['mae']:.3g} mm, MAPE {pso['mape']:.3g} vs "
        f"{lstm['mape']:.3g} %)"
    )
    baselines = [n for n in ("persistence", "linear") if n in metrics]
    if baselines:
        measured += "; the baselines: " + ", ".join(
            f"{n} {1000 * metrics[n]['rmse']:.3g} mm" for n in baselines
        )
        beaten_by = [n for n in baselines if metrics[n]["rmse"] < pso["rmse"]]
        if beaten_by:
            measured += f" ({' and '.join(beaten_by)} beat PSO-LSTM)"
    if pso["rmse"] < lstm["rmse"]:
        verdict = Verdict.HOLDS
    elif pso["mae"] < lstm["mae"] or pso["mape"] < lstm["mape"]:
        verdict = Verdict.PARTLY
    else:
        verdict = Verdict.DOES_NOT_HOLD
    return Claim(claim, "prediction study", where, measured, verdict, rule)


# ------------------------------------------------------------------------------------- linear theory


@dataclass(frozen=True)
class TheoryCheck:
    """A constant-mass flight of the eq. 60 spiral under eq. 62 beside linear theory (docs/design.md §4)."""

    mass_kg: float
    duration_s: float
    window_start_s: float  # the steady state is measured from here to the end
    slow_time_constant_s: float  # of the horizontal loop with m̂ = m
    mass_hat_kg: float  # m̂'s mean over the window (m̂ as it settles)
    theory_nominal_m: float  # RMS ‖e‖ of linear theory with m̂ = m
    circle_nominal_m: float  # radius of the horizontal circle eq. 62 leaves with m̂ = m (docs/design.md §4)
    theory_circle_m: float  # radius of the horizontal circle eq. 62 leaves, m̂ as it settles
    theory_m: float  # RMS ‖e‖ of linear theory with m̂ as it settles
    simulated_m: float  # RMS ‖e‖ of the flight over the window
    long_enough: bool  # the window starts after 5 slow time constants and spans 4 disturbance periods

    @property
    def ratio(self) -> float:
        return self.simulated_m / self.theory_m


def theory_check(
    mass_kg: float, *, duration_s: float, scenario: str = "paper-time-varying", controller: str = "smc"
) -> TheoryCheck:
    """Fly ``scenario`` at a constant ``mass_kg`` for ``duration_s`` and compare its steady state (from 5
    slow time constants on, or the last half when the flight is shorter) with linear theory."""
    from firmware_bridge.harness.simulate import simulate

    setup = load_setup(scenario)
    nominal = steady_state_error(setup, mass_kg=mass_kg)
    tau = nominal.slow_time_constant_s
    period = 2 * math.pi / min(float(w) for w in setup.scenario.disturbance.force_n.omega_rad_s)  # type: ignore[union-attr]
    start = 5.0 * tau
    long_enough = duration_s - start >= 4 * period
    if not long_enough:
        start = duration_s / 2
    run = simulate(
        scenario,
        controller=controller,
        duration_s=duration_s,
        overrides={"mass": {"times_s": [0.0], "values_kg": [mass_kg]}},
    )
    window = run.t_s >= start
    m_hat = float(np.mean(run.mass_hat_kg[window]))
    settled = steady_state_error(setup, mass_kg=mass_kg, mass_hat_kg=m_hat)
    return TheoryCheck(
        mass_kg=mass_kg,
        duration_s=duration_s,
        window_start_s=start,
        slow_time_constant_s=tau,
        mass_hat_kg=m_hat,
        theory_nominal_m=nominal.rms_m,
        circle_nominal_m=nominal.disturbance_amplitude_m[0],
        theory_circle_m=settled.disturbance_amplitude_m[0],
        theory_m=settled.rms_m,
        simulated_m=_rms(run.err_norm_m[window]) if run.status.value == "completed" else math.nan,
        long_enough=long_enough,
    )


def theory_checks(flights: Sequence[tuple[float, float]] = THEORY_FLIGHTS) -> list[TheoryCheck]:
    return [theory_check(m, duration_s=d) for m, d in flights]


# ------------------------------------------------------------------------------------- claims.md


def markdown(claims: Sequence[Claim], checks: Sequence[TheoryCheck], *, note: str = "") -> str:
    """claims.md: the claims table, then linear theory beside the simulated steady state."""
    lines = [
        "# The paper's claims, measured",
        "",
        "Each qualitative claim of the paper's Simulation and prediction sections, the figure this stack "
        "measures for it (SMC, paper mode: docs/design.md §4) and a verdict by the rule in the last column.",
    ]
    if note:
        lines += ["", note]
    lines += ["", "| claim | case | paper | measured | verdict | rule |", "|---|---|---|---|---|---|"]
    for c in claims:
        cells = [c.claim, c.case, c.where, c.measured, f"**{c.verdict.value}**", c.rule]
        lines.append("| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |")
    if checks:
        lines += [
            "",
            "## The outer loop's linear theory beside the simulated steady state",
            "",
            "The eq. 62 disturbance through eqs. 22–26 linearised with m̂ held where it settles "
            "(`firmware_bridge/harness/linear_theory.py`, docs/design.md §4), beside a constant-mass flight "
            "of the eq. 60 spiral under eqs. 62–63 (SMC, the paper's gains). Theory and simulation are "
            "compared as the RMS of ‖P − P_d‖ over the window; the circle radius with m̂ = m is "
            "docs/design.md §4's figure, and m̂ is the flight's mean over the window. The window starts "
            "after five of the horizontal loop's slow time constants (τ = 25 s at 3.5 kg), or at half the "
            "flight when the flight is shorter than that plus four periods of eq. 62 (53 s).",
            "",
            "| mass | flight | window from | slow τ | m̂ settled | theory, m̂ = m: RMS (circle) "
            "| theory, m̂ settled: RMS (circle) | simulated RMS | simulated / theory | verdict |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for k in checks:
            ok = math.isfinite(k.ratio) and abs(k.ratio - 1) <= THEORY_TOLERANCE
            if not k.long_enough:
                need = 5 * k.slow_time_constant_s
                verdict = f"flight too short for the slow pole (needs ≥ {need:.0f} s + window)"
                verdict += f"; {'within' if ok else 'outside'} {100 * THEORY_TOLERANCE:g} % anyway"
            else:
                verdict = f"**{'holds' if ok else 'does not hold'}** (±{100 * THEORY_TOLERANCE:g} %)"
            lines.append(
                f"| {k.mass_kg:g} kg | {k.duration_s:g} s | {k.window_start_s:.0f} s | "
                f"{k.slow_time_constant_s:.1f} s | {k.mass_hat_kg:.3f} kg | "
                f"{_cm(k.theory_nominal_m)} ({_cm(k.circle_nominal_m)}) | "
                f"{_cm(k.theory_m)} ({_cm(k.theory_circle_m)}) | "
                f"{_cm(k.simulated_m)} | {k.ratio:.3f} | "
                f"{verdict} |"
            )
    return "\n".join(lines) + "\n"


def to_json(claims: Sequence[Claim], checks: Sequence[TheoryCheck]) -> dict[str, object]:
    return {
        "claims": [{**asdict(c), "verdict": c.verdict.value} for c in claims],
        "linear_theory": [{**asdict(k), "ratio": k.ratio} for k in checks],
    }
