"""`quav paper --out DIR`: the paper's results in one directory, from two steps that never import each other.

1. The closed-loop step (`firmware_bridge.harness.paper`): fly the paper's scenarios with SMC, PID and
   SE(3) and write Figs. 7–16, ``metrics.json``/``.md``, ``claims.md``/``.json`` (the paper's claims
   beside the measured figures, and the outer loop's linear theory beside constant-mass flights) and
   ``paper-time-varying_smc.npz``.
2. The prediction step (`predictor_service.paper_prediction`): read that flight, split it 70/30 as the
   paper does and write Figs. 17–21 and ``prediction_metrics.json``/``.md``.

Then ``claims.md`` is written again with the prediction claim (PSO-LSTM better than LSTM) from the
metrics the second step returns. `firmware_bridge` and `predictor_service` may not import each other
(docs/design.md §1, `tests/test_layout.py`): like the ``quav`` dispatcher (`quav_sitl.tools.cli`), this
module loads each step by name when it runs and hands the recording from one to the other as a file.

`PaperConfig` holds every option of ``quav paper`` (both steps' defaults live here).
"""

from __future__ import annotations

import argparse
import importlib
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from quav_sitl.tools.options import build_config

log = logging.getLogger("quav_sitl.tools.paper")

CLOSED_LOOP_STEP = "firmware_bridge.harness.paper"
PREDICTION_STEP = "predictor_service.paper_prediction"

DEFAULT_SCENARIOS = (
    "paper-time-varying", "paper-constant", "paper-constant-infeasible", "sitl-time-varying", "sitl-constant",
)  # fmt: skip
DEFAULT_CONTROLLERS = ("smc", "pid", "se3")


@dataclass(frozen=True)
class PaperConfig:
    """``quav paper``'s options (also from ``--config FILE.toml``; other ``--set`` keys override inside
    every scenario)."""

    out: str = "paper-out"
    scenarios: tuple[str, ...] = DEFAULT_SCENARIOS
    controllers: tuple[str, ...] = DEFAULT_CONTROLLERS
    duration_s: float | None = None
    jobs: int = 1
    save_runs: bool = False
    theory: bool = True  # fly the linear-theory check's constant-mass flights (claims.md)
    prediction: bool = True  # run the prediction step (Figs. 17–21)
    quick: bool = False  # the prediction step's tiny training budgets (tests)
    prediction_seed: int = 0
    instance: int = 0
    log_level: str = "INFO"
    scenario_overrides: dict[str, Any] = field(default_factory=dict)


def main(config: PaperConfig) -> int:
    """Both steps; 0 on success (also when the prediction step cannot run on the flights asked for: it
    says why in the log and in claims.md), 2 on a bad option."""
    closed_loop = importlib.import_module(CLOSED_LOOP_STEP)
    logging.basicConfig(level=config.log_level, format="%(levelname)s %(name)s: %(message)s")
    run = closed_loop.fly_checked(config)
    if run is None:
        return 2
    out = Path(config.out)
    metrics, note = None, ""
    if not config.prediction:
        note = "The prediction step (Figs. 17–21) was skipped (--no-prediction)."
    elif run.recording is None:
        note = (
            "The prediction step (Figs. 17–21) needs the paper-time-varying flight of the SMC, which was not "
            "among --scenarios and --controllers."
        )
        log.warning("%s", note)
    else:
        prediction = importlib.import_module(PREDICTION_STEP)
        budget = "quick budgets" if config.quick else "the full budget"
        log.info("prediction step: Figs. 17–21 from %s (%s)", run.recording.name, budget)
        try:
            metrics = prediction.run_paper_prediction(
                run.recording, out, seed=config.prediction_seed, quick=config.quick
            )
        except ValueError as exc:
            note = f"The prediction step (Figs. 17–21) could not run: {exc}"
            log.warning("%s", note)
    path = closed_loop.write_claims(out, run, prediction=metrics, note=note)
    log.info("wrote %s", path)
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``quav paper``'s options (the CLI adds the common ones). Defaults live in `PaperConfig`."""
    sup = argparse.SUPPRESS
    parser.add_argument("--out", default=sup, help="output directory")
    parser.add_argument("--scenarios", nargs="+", default=sup, help="the scenarios to fly")
    parser.add_argument("--controllers", nargs="+", default=sup, help="the controllers to fly them with")
    parser.add_argument("--jobs", type=int, default=sup, help="runs in parallel processes")
    parser.add_argument("--save-runs", action="store_true", default=sup, help="also write every run as NPZ")
    parser.add_argument(
        "--no-theory", dest="theory", action="store_false", default=sup,
        help="skip the linear-theory check in claims.md (four constant-mass flights, 660 s of flight, "
        "a few seconds)",
    )  # fmt: skip
    parser.add_argument(
        "--no-prediction", dest="prediction", action="store_false", default=sup,
        help="skip the prediction step (Figs. 17–21, prediction_metrics.*, the PSO-LSTM claim)",
    )  # fmt: skip
    parser.add_argument(
        "--quick", action="store_true", default=sup,
        help="train the prediction step's models on tiny budgets (for tests; the figures 17-21 it gives "
        "mean little). The full run trains 30 PSO-LSTM candidates: about 2 CPU-minutes for all of `quav "
        "paper` (measured 115-127 s of CPU, 4-6 min wall on a busy 2-core machine); --quick: about 30 s "
        "of CPU",
    )  # fmt: skip
    parser.add_argument(
        "--prediction-seed", type=int, default=sup, help="seed of the prediction step's training"
    )


def run(args: argparse.Namespace) -> int:
    return main(build_config(PaperConfig, args))
