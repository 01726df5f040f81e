"""`quav dataset`: training recordings from in-process flights of randomised scenario variants.

>>> variants = draw_variants("sitl-time-varying", runs=4, rng=np.random.default_rng(0))
>>> run = fly_variant(variants[1], run_id=2)  # a `LoopbackRun`

Each scenario is flown ``runs`` times through the loopback MAVLink link (`fly_loopback`: the same
encode/decode, estimator and firmware as SITL, without sockets). Variant 0 is the scenario as shipped;
variants 1… are drawn from one explicit `np.random.Generator` per scenario (spawned from ``--seed``), so
the same seed gives the same dataset:

- mass schedule: 0 to ``max_mass_steps`` step times uniform in the middle 70 % of the flight, every mass
  uniform in [``mass_min_kg``, ``mass_max_kg``] (default 0.9–3.5 kg: the shipped schedules' range, where
  the vehicles keep a thrust-to-weight ratio of at least 2); the controllers are told the take-off
  mass (``gains.smc.mass_hat_initial_kg``, ``gains.pid.hover_mass_kg``, ``gains.se3.mass_kg``), as an
  operator would configure it, so only the in-flight changes are unknown to them;
- disturbances, per channel (force d_F, torque d_Γ) and of the scenario's own kind: amplitudes, offsets,
  constant values, gust means and σ scaled per axis by factors from ``force_factor`` / ``torque_factor``
  (the torque's upper bound is 1: the shipped d_Γ is already sized to the rotors' authority, and
  ``disturbance.torque_scale`` is kept as the scenario has it); sinusoid phases uniform in [0, 2π) and
  frequencies scaled by 0.75–1.33; a ramp's start and length drawn within the flight, its final value
  scaled by ``ramp_factor`` (0.5–1.25: a ramp is meant to pass the vehicle's authority, as in
  ``alert-ramp``, not to blow it away) and its horizontal direction turned about the vertical by a
  heading uniform in ``ramp_heading_rad`` (default [0, 0]: the scenario's own direction; nothing is
  drawn then, so the other draws are unchanged); a gust's correlation time scaled by 0.5–2;
- optional gusts: a channel the scenario leaves without disturbance gets, with probability
  ``gust_probability``, a Gauss–Markov gust (force σ 0.2–0.8 N, mean within ±0.5 N; torque σ up to
  0.02 N·m, the range of ``sitl-gust``);
- the plant seed (sensor noise and gust draws).

A variant is a scenario name plus ``--set``-style overrides (a nested mapping, JSON in the file's
metadata), so any flight can be flown again with ``load_setup(name, overrides=...)``.

With ``--no-shipped`` (``shipped = false``) variant 0 is left out and variants 1 … runs are flown, e.g.
to keep a scenario that evaluates a model (``alert-ramp`` as shipped) out of its training data.

Output: ONE CSV recording (docs/design.md §7) with the columns of `quav record`
(`quav_sitl.tools.recorder.COLUMNS`,
rows built by the same `joined_row`): one flight per (vehicle, run_id), run_ids ``first_run_id``,
``first_run_id + 1``, …, rows at the telemetry rate (50 Hz), each a telemetry sample joined with the
truth of the same ``t_us`` (the target ``err_norm_m`` = ‖P − P_d‖ from the controller's estimate).
Metadata lines name the scenarios, the seed and every flight's variant. The writer flushes after every
flight (and every ``flush_every`` rows), so a crash leaves a readable prefix of whole flights.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge.control import ControllerSpecError
from firmware_bridge.flight import FlightSoftware
from firmware_bridge.harness.dataset_variants import (  # noqa: F401 (re-exported)
    TWO_PI,
    Variant,
    VariantRanges,
    _deep_copy,
    draw_variant,
    draw_variants,
)
from firmware_bridge.lockstep.loopback import LoopbackRun, fly_loopback
from quav_sitl import __version__
from quav_sitl.contracts import schema
from quav_sitl.contracts.config import ConfigError, InvalidValue
from quav_sitl.contracts.params import FidelityMode, StateSource, load_setup
from quav_sitl.contracts.recording import CsvRecordingWriter
from quav_sitl.tools import options, recorder
from quav_sitl.tools.options import build_config
from quav_sitl.tools.process import Interrupted, SignalGuard

log = logging.getLogger("firmware_bridge.harness.dataset")

DATASET_FORMAT = "quav.dataset/1"

# The variants (`VariantRanges`, `Variant`, `draw_variant`, `draw_variants`) live in dataset_variants and
# stay importable from here; this module flies them and writes the recording.


# ------------------------------------------------------------------------------------- flights


def fly_variant(
    variant: Variant,
    *,
    run_id: int,
    controller: str = "smc",
    state_source: str = StateSource.ESTIMATE,
    vehicle_id: int = 1,
) -> LoopbackRun:
    """Fly one variant through the loopback link."""
    return fly_loopback(
        variant.setup(),
        controller=controller,
        state_source=state_source,
        seed=variant.seed,
        run_id=run_id,
        vehicle_id=vehicle_id,
    )


def _truth_records(run: LoopbackRun, vehicle_id: int) -> dict[int, schema.Truth]:
    tr = run.truth
    out: dict[int, schema.Truth] = {}
    for k in range(len(tr["t_us"])):
        t_us = int(tr["t_us"][k])
        out[t_us] = schema.Truth(
            vehicle=vehicle_id,
            run_id=run.run_id,
            t_s=t_us / 1e6,
            t_us=t_us,
            pos_enu_m=tuple(float(v) for v in tr["pos_enu_m"][k]),
            vel_enu_mps=tuple(float(v) for v in tr["vel_enu_mps"][k]),
            euler_rad=tuple(float(v) for v in tr["euler_rad"][k]),
            mass_kg=float(tr["mass_kg"][k]),
            d_f_n=tuple(float(v) for v in tr["d_f_n"][k]),
            d_tau_nm=tuple(float(v) for v in tr["d_tau_nm"][k]),
        )
    return out


def flight_rows(run: LoopbackRun, *, vehicle_id: int = 1) -> list[list[Any]]:
    """The run's rows in `recorder.COLUMNS`: every telemetry sample joined with the truth of its ``t_us``
    (a truth sample without telemetry, e.g. the final tick, is not a training row and is left out)."""
    truth = _truth_records(run, vehicle_id)
    return [recorder.joined_row(tel, truth.get(tel.t_us)) for tel in run.telemetry]


# ------------------------------------------------------------------------------------- process shell


@dataclass(frozen=True)
class DatasetConfig:
    """`quav dataset`'s options (also readable from ``--config FILE.toml``)."""

    scenarios: tuple[str, ...] = ()
    out: str = ""
    runs: int = 1
    seed: int = 0
    state_source: str = StateSource.ESTIMATE
    controller: str = "smc"
    duration_s: float | None = None  # default: each scenario's own
    first_run_id: int = 1
    shipped: bool = True  # False: leave variant 0 (the scenario as shipped) out, fly variants 1 … runs
    instance: int = 0  # vehicle id instance + 1
    force: bool = False  # replace an existing --out file
    progress: bool = True
    flush_every: int = 500
    ranges: VariantRanges = field(default_factory=VariantRanges)
    log_level: str = "INFO"

    def __post_init__(self) -> None:
        if not self.scenarios:
            raise InvalidValue("scenarios", "give at least one scenario (--scenario NAME)")
        if not self.out:
            raise InvalidValue("out", "give the output file (--out FILE.csv)")
        if not self.out.endswith(".csv"):
            raise InvalidValue("out", f"must end in .csv, got '{self.out}'")
        if self.runs < 1:
            raise InvalidValue("runs", f"must be >= 1, got {self.runs}")
        if not 0 <= self.seed < 2**63:
            raise InvalidValue("seed", f"must be in [0, 2**63), got {self.seed}")
        if self.state_source not in tuple(StateSource):
            raise InvalidValue(
                "state_source", f"must be one of {', '.join(StateSource)}, got '{self.state_source}'"
            )
        if self.duration_s is not None and not 0 < self.duration_s < math.inf:
            raise InvalidValue("duration_s", f"must be a finite number > 0, got {self.duration_s}")
        n_flights = self.runs * len(self.scenarios)
        if not 0 <= self.first_run_id <= 2**31 - n_flights:
            raise InvalidValue(
                "first_run_id",
                f"must be in [0, 2**31 - {n_flights}] for {n_flights} flights, got {self.first_run_id}",
            )
        if not 0 <= self.instance <= 254:
            raise InvalidValue("instance", f"must be in [0, 254], got {self.instance}")
        if self.flush_every < 1:
            raise InvalidValue("flush_every", f"must be >= 1, got {self.flush_every}")


def plan(config: DatasetConfig) -> list[Variant]:
    """Every flight of the dataset, in order: per scenario (a generator spawned from the seed each),
    variants 0 … runs-1 (1 … runs without ``shipped``). Raises ConfigError for an unknown or
    non-realistic scenario."""
    children = np.random.SeedSequence(config.seed).spawn(len(config.scenarios))
    variants: list[Variant] = []
    for name, child in zip(config.scenarios, children, strict=True):
        mode = load_setup(name).scenario.mode
        if mode != FidelityMode.REALISTIC:
            raise ConfigError(
                f"scenario '{name}' is a {mode}-mode scenario; quav dataset flies realistic scenarios "
                "(through the loopback MAVLink link)"
            )
        rng = np.random.default_rng(child)
        drawn = draw_variants(
            name, runs=config.runs + (0 if config.shipped else 1), rng=rng, duration_s=config.duration_s,
            ranges=config.ranges,
        )  # fmt: skip
        variants += drawn if config.shipped else drawn[1:]
    return variants


def _metadata(config: DatasetConfig, variants: Sequence[Variant], vehicle_id: int) -> dict[str, Any]:
    return {
        "writer": "quav dataset",
        "dataset": DATASET_FORMAT,
        "quav_version": __version__,
        "scenarios": list(config.scenarios),
        "runs": config.runs,
        "shipped": config.shipped,
        "seed": config.seed,
        "state_source": config.state_source,
        "controller": config.controller,
        "duration_s": config.duration_s,
        "vehicle": vehicle_id,
        "ranges": _deep_copy(vars(config.ranges)),
        "flights": [
            {"run_id": config.first_run_id + i, "vehicle": vehicle_id, **v.as_json()}
            for i, v in enumerate(variants)
        ],
    }


def main(config: DatasetConfig) -> int:
    """Fly every variant and write the dataset; 0 on success, 2 on a bad option or unwritable output.

    SIGINT/SIGTERM stop it within a flight and it exits 0: the flight in the air is dropped, every
    flight already flown is in the file, whole (its rows are written with signals held)."""
    from quav_sitl.tools.process import setup_logging

    setup_logging(config.log_level, name=log.name)
    with SignalGuard() as guard:
        try:
            return _make_dataset(config, guard)
        except Interrupted as stop:
            log.info("stopped by %s; %s holds every flight flown before it, whole", stop, config.out)
            return 0


def _make_dataset(config: DatasetConfig, guard: SignalGuard) -> int:
    from tqdm import tqdm

    out = Path(config.out)
    vehicle_id = options.vehicle_id(config.instance)
    try:
        variants = plan(config)
        # Build the firmware once before any file exists: a bad controller or estimator fails here.
        FlightSoftware(
            variants[0].setup(),
            controller=config.controller,
            state_source=config.state_source,
            vehicle_id=vehicle_id,
        )
    except (ConfigError, ControllerSpecError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    if out.exists():
        if not config.force:
            log.error("%s exists (use --force to replace it)", out)
            return 2
        out.unlink()
    if not out.parent.is_dir():
        log.error("cannot write %s: directory %s does not exist", out, out.parent)
        return 2
    wall0 = time.perf_counter()
    rows = 0
    metadata = _metadata(config, variants, vehicle_id)
    try:
        with guard.deferred():  # the header is written whole
            writer = CsvRecordingWriter(
                out, recorder.COLUMNS, metadata=metadata, flush_every=config.flush_every
            )
    except OSError as exc:
        log.error("cannot write %s: %s", out, exc)
        return 2
    with (
        writer,
        tqdm(total=len(variants), desc="quav dataset", unit="run", disable=not config.progress) as bar,
    ):
        for i, variant in enumerate(variants):
            run_id = config.first_run_id + i
            bar.set_postfix_str(f"{variant.scenario} #{variant.index}")
            try:
                run = fly_variant(
                    variant,
                    run_id=run_id,
                    controller=config.controller,
                    state_source=config.state_source,
                    vehicle_id=vehicle_id,
                )
            except (ConfigError, ControllerSpecError) as exc:
                log.error("%s", exc)
                return 2
            flight = flight_rows(run, vehicle_id=vehicle_id)
            with guard.deferred():  # a signal waits until the flight is written: files hold whole flights
                for row in flight:
                    writer.write_row(row)
                writer.flush()  # a crash leaves whole flights
                rows += len(flight)
            err = np.array([tel.err_norm_m for tel in run.telemetry])
            log.debug(
                "run %d (%s #%d): %d rows, RMS error %.4f m, max %.4f m, %.1f s wall",
                run_id, variant.scenario, variant.index, len(flight),
                float(np.sqrt(np.mean(err**2))) if len(err) else math.nan,
                float(err.max()) if len(err) else math.nan, run.wall_s,
            )  # fmt: skip
            bar.update(1)
    log.info(
        "wrote %s: %d flights, %d rows in %.1f s wall", out, len(variants), rows, time.perf_counter() - wall0
    )
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``quav dataset`` options (the CLI adds the common ones). Defaults live in `DatasetConfig`."""
    sup = argparse.SUPPRESS
    parser.add_argument(
        "--scenario", dest="scenarios", metavar="NAME", action="append", default=sup,
        help="a realistic scenario name or path (repeatable)",
    )  # fmt: skip
    parser.add_argument("--out", metavar="FILE.csv", default=sup, help="the dataset file to write")
    parser.add_argument(
        "--runs",
        type=int,
        metavar="K",
        default=sup,
        help="variants per scenario; variant 0 is as shipped",
    )
    parser.add_argument("--seed", type=int, metavar="S", default=sup, help="seed of the variants")
    parser.add_argument(
        "--state-source", dest="state_source", choices=[s.value for s in StateSource], default=sup,
        help="what the controller sees: the estimator's output or the plant's truth",
    )  # fmt: skip
    parser.add_argument("--controller", default=sup, help="smc, pid, se3 or package.module:Class")
    parser.add_argument(
        "--first-run-id", dest="first_run_id", type=int, metavar="N", default=sup,
        help="run_id of the first flight; the others follow",
    )  # fmt: skip
    parser.add_argument(
        "--no-shipped", dest="shipped", action="store_false", default=sup,
        help="leave variant 0 (each scenario as shipped) out: fly variants 1 … runs",
    )  # fmt: skip
    parser.add_argument("--force", action="store_true", default=sup, help="replace an existing --out file")
    parser.add_argument(
        "--no-progress", dest="progress", action="store_false", default=sup, help="no progress bar"
    )


def run(args: argparse.Namespace) -> int:
    return main(build_config(DatasetConfig, args))
