"""`quav paper --out DIR`'s closed-loop step: the paper's Figs. 7–16, the metrics tables and claims.md.

Flies each scenario with each controller in process (`firmware_bridge.harness.simulate`), then writes:

- for each paper case (``paper-time-varying``: Figs. 7–12; ``paper-constant``: Figs. 13–16) six PNGs
  titled with the paper's figure number and caption (`firmware_bridge.harness.paper_figures`):
  ``<scenario>_track3d.png`` (3-D track), ``_position_error.png`` (e_x, e_y, e_z, and ‖e‖ of every
  controller), ``_attitude.png`` (φ, θ, ψ and their commands), ``_control.png`` (U1 and U2),
  ``_mass.png`` (m and m̂), ``_disturbance.png`` (d_F and d̂_F; docs/design.md §3 item 15);
- ``metrics.json`` and ``metrics.md``: one row per (scenario, controller), see
  `firmware_bridge.harness.metrics`, including the infeasible 45 N case (reported, never a crash) and
  the realistic ``sitl-*`` scenarios;
- ``paper-time-varying_smc.npz``: the SMC flight that the prediction step (Figs. 17–21) reads;
- ``claims.md`` and ``claims.json`` (`firmware_bridge.harness.claims`): the paper's claims beside the
  measured figures, and the outer loop's linear theory beside constant-mass flights (docs/design.md §4).

``quav paper`` (`quav_sitl.tools.paper`, which holds `PaperConfig`) runs this step (`fly_checked`),
hands the recording to the predictor's step and writes ``claims.md`` with the prediction claim
(`write_claims`).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge.control import ControllerSpecError
from firmware_bridge.harness.claims import (
    THEORY_FLIGHTS,
    Claim,
    TheoryCheck,
    prediction_claim,
    theory_checks,
    tracking_claims,
)
from firmware_bridge.harness.claims import markdown as claims_markdown
from firmware_bridge.harness.claims import to_json as claims_json
from firmware_bridge.harness.metrics import markdown_table, tracking_metrics
from firmware_bridge.harness.paper_figures import figures
from firmware_bridge.harness.simulate import SimResult, simulate
from quav_sitl.contracts.config import ConfigError
from quav_sitl.tools.paper import PaperConfig

log = logging.getLogger("firmware_bridge.harness.paper")

PAPER_CASES = ("paper-time-varying", "paper-constant")
# the flight whose SMC run Figs. 17–21 read (docs/design.md §3 item 15)
PREDICTION_SCENARIO = "paper-time-varying"


def _fly(job: tuple[str, str, float | None, dict[str, Any]]) -> SimResult:
    scenario, controller, duration, overrides = job
    return simulate(scenario, controller=controller, duration_s=duration, overrides=overrides)


@dataclass(frozen=True)
class PaperRun:
    """What `fly` produced: the flights by scenario and controller, the claims and the linear-theory rows
    (`firmware_bridge.harness.claims`), and the recording the prediction step reads (None when the
    ``paper-time-varying`` SMC flight was not among the runs)."""

    runs: dict[str, dict[str, SimResult]]
    claims: list[Claim]
    theory: list[TheoryCheck]
    recording: Path | None


def fly(config: PaperConfig) -> PaperRun:
    """Fly every (scenario, controller), write ``metrics.json``/``.md``, the figures of the paper cases
    and ``paper-time-varying_smc.npz`` (Figs. 17–21's input); score the claims. Raises ConfigError,
    ControllerSpecError, ValueError or OSError on a bad option."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [
        (s, c, config.duration_s, config.scenario_overrides)
        for s in config.scenarios
        for c in config.controllers
    ]
    if config.jobs > 1:
        with ProcessPoolExecutor(max_workers=config.jobs) as pool:
            results = list(pool.map(_fly, jobs))
    else:
        results = []
        for job in jobs:
            log.info("flying %s with %s", job[0], job[1])
            results.append(_fly(job))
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
            figures(scenario, by_scenario[scenario], out)
    recording = None
    if "smc" in by_scenario.get(PREDICTION_SCENARIO, {}):
        recording = by_scenario[PREDICTION_SCENARIO]["smc"].save(out / f"{PREDICTION_SCENARIO}_smc.npz")
    theory = []
    if config.theory:
        log.info("flying the constant-mass flights of the linear-theory check (%s)",
                 ", ".join(f"{m:g} kg for {d:g} s" for m, d in THEORY_FLIGHTS))  # fmt: skip
        theory = theory_checks(THEORY_FLIGHTS)
    return PaperRun(by_scenario, tracking_claims(by_scenario), theory, recording)


def write_claims(
    out: Path, run: PaperRun, *, prediction: Mapping[str, Mapping[str, float]] | None = None, note: str = ""
) -> Path:
    """``claims.md`` and ``claims.json``: the run's claims, the prediction claim from the prediction step's
    test metrics (None: not run), and the linear-theory rows."""
    claims = [*run.claims, prediction_claim(prediction)]
    if config_note := _duration_note(run):
        note = f"{note} {config_note}".strip()
    (out / "claims.json").write_text(
        json.dumps(_json_safe(claims_json(claims, run.theory)), indent=2) + "\n", encoding="utf-8"
    )
    path = out / "claims.md"
    path.write_text(claims_markdown(claims, run.theory, note=note), encoding="utf-8")
    return path


def _duration_note(run: PaperRun) -> str:
    """A warning when a paper case flew less than its 60 s (``--duration``)."""
    short = sorted({
        f"{scenario} ({float(r.t_s[-1]) if len(r.t_s) else 0.0:.1f} s)"
        for scenario, by in run.runs.items() if scenario in PAPER_CASES
        for r in by.values() if len(r.t_s) == 0 or r.t_s[-1] < 59.0
    })  # fmt: skip
    return (
        f"Flights shorter than the paper's 60 s: {', '.join(short)}; their verdicts mean little."
        if short
        else ""
    )


def fly_checked(config: PaperConfig) -> PaperRun | None:
    """`fly`, with a bad option logged (None) instead of raised."""
    if config.jobs < 1:
        log.error("jobs must be >= 1, got %d", config.jobs)
        return None
    try:
        return fly(config)
    except (ConfigError, ControllerSpecError, ValueError, OSError) as exc:
        log.error("%s", exc)
        return None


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
