"""`quav montecarlo`: N randomised variants of a paper-mode scenario, flown at once by the compiled loop.

    quav montecarlo --scenario paper-time-varying --runs 1000 --vary disturbance.phase,mass.values_kg \
        --out mc.npz

Every run is the scenario with overrides drawn as `montecarlo_variants` describes (``--vary``), flown by
the compiled closed loop (`firmware_bridge.harness.closed_loop`, the plant and a batched SMC, PID or
SE(3)) in batches of ``--batch`` vehicles on numba's threads; a batch run equals the single flight of its
variant bit for bit (tests/test_montecarlo.py). Paper mode only: realistic flights go through the
MAVLink loopback, one at a time (`quav dataset`).

Output: ``--out FILE.npz`` (atomic; docs/design.md §7) with per-run metrics (`montecarlo_stats`),
summary statistics (``summary``: metric × `STATS`), the error's percentile bands over time and every
run's error at ``band_hz``; the metadata holds the options and every run's overrides (``runs``), so a
run flies again with ``quav simulate --scenario S --set ...``. Beside it FILE.png (`montecarlo_plot`).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge.control import BUILTIN
from firmware_bridge.harness import montecarlo_stats as stats
from firmware_bridge.harness.closed_loop import CompiledBatch, ensure_compiled, why_not_compiled
from firmware_bridge.harness.montecarlo_variants import (
    ORDER,
    apply_overrides,
    describe,
    draw_runs,
    inapplicable,
    unknown_keys,
)
from quav_sitl import __version__
from quav_sitl.contracts.config import ConfigError, InvalidValue
from quav_sitl.contracts.params import FidelityMode, Setup, load_setup
from quav_sitl.contracts.recording import write_npz_atomic
from quav_sitl.tools.options import build_config
from quav_sitl.tools.process import Interrupted, SignalGuard

log = logging.getLogger("firmware_bridge.harness.montecarlo")

FORMAT = "quav.montecarlo/1"
MAX_RECORD_HZ = 500  # simulate.MAX_RECORD_HZ: the metrics' samples are simulate's
METRICS = ("rms_m", "max_m", "rms_after_settle_m", "max_after_settle_m")


@dataclass(frozen=True)
class MonteCarloConfig:
    """`quav montecarlo`'s options (also readable from ``--config FILE.toml``; ``--set`` keys that are not
    fields here override inside the scenario, as for `quav simulate`)."""

    scenario: str = "paper-time-varying"
    controller: str = "smc"
    runs: int = 100
    vary: tuple[str, ...] = ("disturbance.phase", "mass.values_kg")
    seed: int = 0
    duration_s: float | None = None  # default: the scenario's
    out: str = ""
    batch: int = 256  # vehicles per kernel call (memory: batch × duration × 500 Hz × 8 bytes)
    threads: int = 0  # threads flying a batch (blocks of vehicles); 0: one per core
    settle_s: float = 5.0
    band_hz: float = 10.0
    plot: bool = True
    progress: bool = True
    force: bool = False
    log_level: str = "INFO"
    scenario_overrides: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.controller not in BUILTIN:
            raise InvalidValue("controller", f"must be one of {', '.join(BUILTIN)}, got '{self.controller}'")
        if self.runs < 1:
            raise InvalidValue("runs", f"must be >= 1, got {self.runs}")
        bad = unknown_keys(self.vary)
        if bad:
            raise InvalidValue("vary", f"unknown key '{bad[0]}' (expected some of {', '.join(ORDER)})")
        if not 0 <= self.seed < 2**63:
            raise InvalidValue("seed", f"must be in [0, 2**63), got {self.seed}")
        if self.duration_s is not None and not 0 < self.duration_s < math.inf:
            raise InvalidValue("duration_s", f"must be a finite number > 0, got {self.duration_s}")
        if not self.out:
            raise InvalidValue("out", "give the output file (--out FILE.npz)")
        if not self.out.endswith(".npz"):
            raise InvalidValue("out", f"must end in .npz, got '{self.out}'")
        if self.batch < 1:
            raise InvalidValue("batch", f"must be >= 1, got {self.batch}")
        if self.threads < 0:
            raise InvalidValue("threads", f"must be >= 0, got {self.threads}")
        if not 0 <= self.settle_s < math.inf:
            raise InvalidValue("settle_s", f"must be a finite number >= 0, got {self.settle_s}")
        if not 0 < self.band_hz <= MAX_RECORD_HZ:
            raise InvalidValue("band_hz", f"must be in (0, {MAX_RECORD_HZ}], got {self.band_hz}")


def base_setup(config: MonteCarloConfig) -> Setup:
    """The scenario with ``--set`` and ``--duration`` applied; ConfigError if the batch cannot fly it."""
    overrides = dict(config.scenario_overrides)
    if config.duration_s is not None:
        overrides["duration_s"] = config.duration_s
    setup = load_setup(config.scenario, overrides=overrides)
    name = config.scenario
    if setup.scenario.mode != FidelityMode.PAPER:
        raise ConfigError(
            f"scenario '{name}' is a {setup.scenario.mode}-mode scenario; quav montecarlo flies paper-mode "
            "scenarios (the compiled closed loop)"
        )
    why = why_not_compiled(setup, config.controller)
    if why is not None:
        raise ConfigError(f"scenario '{name}' cannot fly the compiled closed loop: {why}")
    why = inapplicable(config.vary, setup)
    if why is not None:
        raise ConfigError(why)
    return setup


def threads_for(config: MonteCarloConfig) -> int:
    """How many threads fly a batch: ``threads``, or every core (0)."""
    return config.threads if config.threads > 0 else max(1, os.cpu_count() or 1)


def fly_runs(
    config: MonteCarloConfig, base: Setup, runs: list[dict[str, Any]], *, bar: Any = None
) -> dict[str, np.ndarray]:
    """Fly every run in batches; per-run metrics and the band-rate errors, as the npz's arrays."""
    rates = base.scenario.rates
    every = max(1, rates.control_hz // MAX_RECORD_HZ)
    n_ticks = round(base.scenario.duration_s * rates.control_hz)
    rows = -(-n_ticks // every)
    steps = np.arange(rows, dtype=np.int64) * every * rates.physics_steps_per_tick
    t_s = (steps * 1_000_000 // rates.physics_hz) / 1e6  # the recorded t_s (simulate's t_us / 1e6)
    stride = max(1, round(rates.control_hz / every / config.band_hz))
    threads = threads_for(config)
    ensure_compiled(config.controller)
    n, n_seg = len(runs), 0
    setups = [apply_overrides(base, o) for o in runs]
    n_seg = max(len(s.scenario.mass.times_s) for s in setups)
    out: dict[str, np.ndarray] = {k: np.full(n, math.nan) for k in METRICS}
    for k in ("segment_start_s", "segment_end_s", "segment_mass_kg", "segment_rms_m", "segment_max_m"):
        out[k] = np.full((n, n_seg), math.nan)
    for k in ("ticks", "saturated_ticks", "invalid_commands", "invalid_inputs"):
        out[k] = np.zeros(n, dtype=np.int64)
    out["diverged"] = np.zeros(n, dtype=bool)
    out["err_norm_m"] = np.full((n, len(t_s[::stride])), math.nan)
    for b0 in range(0, n, config.batch):
        part = setups[b0 : b0 + config.batch]
        batch = CompiledBatch(part, controller=config.controller, record_every=every)

        def step(ticks: int, first: int = b0, size: int = len(part)) -> None:
            if bar is not None:  # runs flown so far, fractional
                bar.n = first + size * ticks / n_ticks
                bar.refresh()

        rec = batch.fly(n_ticks, threads=threads, on_chunk=step)
        got = batch.rows_recorded
        for j, setup in enumerate(part):
            i = b0 + j
            err = rec[j, : got[j], 0]
            m = stats.run_metrics(
                t_s[: got[j]], err, setup.scenario.mass.times_s, setup.scenario.mass.values_kg,
                settle_s=config.settle_s,
            )  # fmt: skip
            out["rms_m"][i], out["max_m"][i] = m.rms_m, m.max_m
            out["rms_after_settle_m"][i], out["max_after_settle_m"][i] = (
                m.rms_after_settle_m,
                m.max_after_settle_m,
            )
            for k, seg in enumerate(m.segments):
                for name, value in zip(
                    ("segment_start_s", "segment_end_s", "segment_mass_kg", "segment_rms_m", "segment_max_m"),
                    seg,
                    strict=True,
                ):
                    out[name][i, k] = value
            out["err_norm_m"][i] = rec[j, ::stride, 0]
        sl = slice(b0, b0 + len(part))
        out["ticks"][sl], out["saturated_ticks"][sl] = batch.ticks_done, batch.saturated_ticks
        out["invalid_commands"][sl], out["invalid_inputs"][sl] = batch.invalid_commands, batch.invalid_inputs
        out["diverged"][sl] = batch.diverged
    out["band_t_s"] = t_s[::stride]
    out["band_percentiles"] = np.array(stats.PERCENTILES)
    out["band_err_m"] = stats.bands(out["err_norm_m"])
    return out


def summarise(arrays: dict[str, np.ndarray]) -> tuple[list[str], np.ndarray]:
    """The summary table: one row per metric (and per segment's steady-state RMS), `stats.STATS` columns."""
    names, rows = [], []
    for k in METRICS:
        names.append(k)
        rows.append(stats.describe(arrays[k]))
    for s in range(arrays["segment_rms_m"].shape[1]):
        names.append(f"segment_{s + 1}_rms_m")
        rows.append(stats.describe(arrays["segment_rms_m"][:, s]))
    return names, np.array(rows)


def main(config: MonteCarloConfig) -> int:
    """Fly the runs and write FILE.npz and FILE.png; 0 on success, also when stopped by a signal (then
    nothing is written). Raises ConfigError (exit 2 from the CLI) for a scenario it cannot fly."""
    from quav_sitl.tools.process import setup_logging

    setup_logging(config.log_level, name=log.name)
    base = base_setup(config)
    out = Path(config.out)
    if out.exists() and not config.force:
        raise ConfigError(f"{out} exists (use --force to replace it)")
    if not out.parent.is_dir():
        raise ConfigError(f"cannot write {out}: directory {out.parent} does not exist")
    with SignalGuard() as guard:
        try:
            return _run(config, base, out, guard)
        except Interrupted as stop:
            log.info("stopped by %s before the runs completed; nothing written to %s", stop, out)
            return 0


def _run(config: MonteCarloConfig, base: Setup, out: Path, guard: SignalGuard) -> int:
    from tqdm import tqdm

    keys = tuple(k for k in ORDER if k in config.vary)
    runs = draw_runs(base, keys, runs=config.runs, seed=config.seed)
    ensure_compiled(config.controller)  # before the bar and the clock: a first run compiles
    wall0 = time.perf_counter()
    with tqdm(total=config.runs, desc="quav montecarlo", unit="run", disable=not config.progress,
              bar_format="{l_bar}{bar}| {n:.1f}/{total} runs [{elapsed}<{remaining}]") as bar:  # fmt: skip
        arrays = fly_runs(config, base, runs, bar=bar)
    wall = time.perf_counter() - wall0
    names, table = summarise(arrays)
    arrays["summary"], arrays["summary_metric"] = table, np.array(names)
    arrays["summary_stat"] = np.array(stats.STATS)
    n_ticks = round(base.scenario.duration_s * base.scenario.rates.control_hz)
    metadata = {
        "format": FORMAT,
        "quav_version": __version__,
        "scenario": config.scenario,
        "controller": config.controller,
        "mode": base.scenario.mode,
        "runs": config.runs,
        "vary": list(keys),
        "seed": config.seed,
        "duration_s": base.scenario.duration_s,
        "settle_s": config.settle_s,
        "control_hz": base.scenario.rates.control_hz,
        "band_hz": config.band_hz,
        "scenario_overrides": dict(config.scenario_overrides),
        "wall_s": wall,
        "vehicle_steps_per_s": config.runs * n_ticks / wall if wall > 0 else None,
        "diverged": int(arrays["diverged"].sum()),
        "summary": {
            n: dict(zip(stats.STATS, map(_json_float, row), strict=True))
            for n, row in zip(names, table, strict=True)
        },
        "overrides": runs,
    }
    with guard.deferred():  # the files are written whole
        write_npz_atomic(out, arrays, metadata)
        png = out.with_suffix(".png")
        if config.plot:
            _plot(png, arrays, base, keys, config)
    for n, row in zip(names, table, strict=True):
        if row[0] == 0:  # no run has this segment (the flight ends before it)
            continue
        log.info("%-22s mean %.4f m  p50 %.4f m  p95 %.4f m  max %.4f m", n, row[1], row[5], row[6], row[7])
    log.info(
        "wrote %s%s: %d runs (%d diverged) in %.1f s wall, %.0f vehicle-steps/s", out,
        f" and {png.name}" if config.plot else "", config.runs, metadata["diverged"], wall,
        metadata["vehicle_steps_per_s"] or 0.0,
    )  # fmt: skip
    return 0


def _json_float(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _plot(
    png: Path, arrays: dict[str, np.ndarray], base: Setup, keys: tuple[str, ...], config: MonteCarloConfig
) -> None:
    from firmware_bridge.harness.montecarlo_plot import plot

    sched = base.scenario.mass
    n_seg = arrays["segment_rms_m"].shape[1]
    if "mass.times_s" in keys:
        labels = [f"segment {k + 1}" for k in range(n_seg)]
        steps: list[float] = []
    else:
        d = base.scenario.duration_s
        ends = [min(t, d) for t in (*sched.times_s[1:], d)]
        labels = [f"{t0:g}–{t1:g} s" for t0, t1 in zip(sched.times_s, ends, strict=True)]
        if "mass.values_kg" not in keys:
            labels = [f"{lab}\n{m:g} kg" for lab, m in zip(labels, sched.values_kg, strict=True)]
        steps = [t for t in sched.times_s[1:] if t < d]
    title = (f"{config.scenario} / {config.controller}: {config.runs} runs, vary "
             f"{', '.join(keys) or 'nothing'}, seed {config.seed}")  # fmt: skip
    plot(
        png,
        band_t_s=arrays["band_t_s"],
        band_err_m=arrays["band_err_m"],
        segment_rms_m=arrays["segment_rms_m"],
        segment_labels=labels[:n_seg],
        step_times_s=steps,
        title=title,
    )


def _comma_list(text: str) -> list[str]:
    return [k.strip() for k in text.split(",") if k.strip()]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``quav montecarlo`` options (the CLI adds the common ones). Defaults live in `MonteCarloConfig`."""
    sup = argparse.SUPPRESS
    parser.add_argument(
        "--scenario", default=sup,
        help="a paper-mode scenario name or path; realistic scenarios are refused: they fly through the "
        "MAVLink loopback, one at a time, as quav dataset flies them",
    )  # fmt: skip
    parser.add_argument("--controller", choices=BUILTIN, default=sup, help="the controller of every run")
    parser.add_argument("--runs", type=int, metavar="N", default=sup, help="how many runs")
    parser.add_argument(
        "--vary", type=_comma_list, metavar="KEY,KEY", default=sup,
        help="what to randomise, a comma list: "
        + describe().replace("%", "%%"),  # argparse formats help with %
    )  # fmt: skip
    parser.add_argument("--seed", type=int, metavar="S", default=sup, help="seed of the draws")
    parser.add_argument("--out", metavar="FILE.npz", default=sup, help="the results; FILE.png beside it")
    parser.add_argument("--batch", type=int, metavar="B", default=sup, help="vehicles per kernel batch")
    parser.add_argument(
        "--threads",
        type=int,
        metavar="T",
        default=sup,
        help="threads flying a batch (default: 0, one per core)",
    )
    parser.add_argument("--no-plot", dest="plot", action="store_false", default=sup, help="no PNG")
    parser.add_argument("--force", action="store_true", default=sup, help="replace an existing --out file")
    parser.add_argument(
        "--no-progress", dest="progress", action="store_false", default=sup, help="no progress bar"
    )


def run(args: argparse.Namespace) -> int:
    return main(build_config(MonteCarloConfig, args))
