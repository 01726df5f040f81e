"""What `quav montecarlo --vary` randomises, and how: one run's ``--set``-style overrides, drawn.

The vocabulary and the ranges are `quav dataset`'s (`dataset_variants.VariantRanges`, defaults), per
field rather than all at once:

- ``mass.values_kg``: every mass of the schedule uniform in [0.9, 3.5] kg (3 decimals), the shipped
  step times kept; the controllers are told the take-off mass (``gains.smc.mass_hat_initial_kg``,
  ``gains.pid.hover_mass_kg``, ``gains.se3.mass_kg``), as an operator configures it;
- ``mass.times_s``: the step times (as many as shipped) uniform in the middle 70 % of the flight,
  sorted, to 10 ms;
- ``disturbance.amplitude``: per axis, a sinusoid's amplitude and offset, or a constant's value, times a
  factor uniform in [0.5, 2.0] for d_F and [0.5, 1.0] for d_Γ;
- ``disturbance.omega``: per axis, a sinusoid's frequency times a factor uniform in [0.75, 1.33];
- ``disturbance.phase``: per axis, a sinusoid's phase uniform in [0, 2π).

Run k draws from its own generator, ``default_rng(SeedSequence(seed).spawn(runs)[k])``: a run is the
same whatever ``--runs``. Within a run the keys draw in the order above, d_F before d_Γ. A run is the
scenario plus its overrides: ``load_setup(scenario, overrides=...)`` flies it again; `apply_overrides`
builds the same `Setup` from the base one without reading the files again (tests hold the two equal).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from firmware_bridge.harness.dataset_variants import TWO_PI, VariantRanges, _r
from quav_sitl.contracts.params import (
    ConstantDisturbance,
    MassSchedule,
    Setup,
    SinusoidDisturbance,
)

VARY: dict[str, str] = {
    "mass.times_s": "the mass step times, uniform in the middle 70 % of the flight (as many as shipped)",
    "mass.values_kg": "every mass of the schedule, uniform in [0.9, 3.5] kg (the controllers are told the "
    "take-off mass)",
    "disturbance.amplitude": "per axis, sinusoid amplitude and offset (or constant value) times U(0.5, 2.0) "
    "for d_F, U(0.5, 1.0) for d_Γ",
    "disturbance.omega": "per axis, sinusoid frequency times U(0.75, 1.33)",
    "disturbance.phase": "per axis, sinusoid phase uniform in [0, 2π)",
}
ORDER = tuple(VARY)
CHANNELS = ("force_n", "torque_nm")
OMEGA_FACTOR = (0.75, 1.33)


def unknown_keys(keys: Sequence[str]) -> list[str]:
    return [k for k in keys if k not in VARY]


def inapplicable(keys: Sequence[str], base: Setup) -> str | None:
    """Why one of ``keys`` cannot vary this scenario (None: all can)."""
    dist = base.scenario.disturbance
    name = base.scenario.name
    kinds = {getattr(dist, ch).kind for ch in CHANNELS}
    for key in keys:
        if key == "mass.times_s" and len(base.scenario.mass.times_s) < 2:
            return f"--vary mass.times_s: scenario '{name}' has no mass step to move"
        if key in ("disturbance.omega", "disturbance.phase") and "sinusoid" not in kinds:
            return f"--vary {key}: scenario '{name}' has no sinusoidal disturbance"
        if key == "disturbance.amplitude" and not kinds & {"sinusoid", "constant"}:
            return f"--vary {key}: scenario '{name}' has no sinusoidal or constant disturbance"
    return None


def _vec(values: Any) -> list[float]:
    return [_r(float(v)) for v in values]


def draw_overrides(
    rng: np.random.Generator, base: Setup, keys: Sequence[str], *, ranges: VariantRanges | None = None
) -> dict[str, Any]:
    """One run's overrides for the ``keys`` (a subset of `VARY`), drawn from ``rng`` (see the docstring)."""
    ranges = ranges if ranges is not None else VariantRanges()
    sc = base.scenario
    wanted = set(keys)
    out: dict[str, Any] = {}
    times, values = list(sc.mass.times_s), list(sc.mass.values_kg)
    if "mass.times_s" in wanted:
        d = sc.duration_s
        drawn = sorted(round(float(t), 2) for t in rng.uniform(0.15 * d, 0.85 * d, len(times) - 1))
        for i in range(1, len(drawn)):  # strictly increasing (a tie has probability ~0)
            drawn[i] = max(drawn[i], round(drawn[i - 1] + 0.01, 2))
        times = [0.0, *drawn]
    if "mass.values_kg" in wanted:
        values = [round(float(m), 3) for m in rng.uniform(ranges.mass_min_kg, ranges.mass_max_kg, len(times))]
        # The operator configures the take-off mass; only the in-flight changes are unknown.
        m0 = values[0]
        out["gains"] = {
            "smc": {"mass_hat_initial_kg": m0},
            "pid": {"hover_mass_kg": m0},
            "se3": {"mass_kg": m0},
        }
    if wanted & {"mass.times_s", "mass.values_kg"}:
        out["mass"] = {"times_s": times, "values_kg": values}
    tables: dict[str, dict[str, Any]] = {ch: {} for ch in CHANNELS}
    factors = {"force_n": ranges.force_factor, "torque_nm": ranges.torque_factor}
    for key in ORDER[2:]:
        if key not in wanted:
            continue
        for ch in CHANNELS:
            dist, table = getattr(sc.disturbance, ch), tables[ch]
            if key == "disturbance.amplitude" and isinstance(dist, SinusoidDisturbance):
                f = rng.uniform(*factors[ch], size=3)
                table["amplitude"] = _vec(np.multiply(dist.amplitude, f))
                table["offset"] = _vec(np.multiply(dist.offset, f))
            elif key == "disturbance.amplitude" and isinstance(dist, ConstantDisturbance):
                table["value"] = _vec(np.multiply(dist.value, rng.uniform(*factors[ch], size=3)))
            elif key == "disturbance.omega" and isinstance(dist, SinusoidDisturbance):
                table["omega_rad_s"] = _vec(np.multiply(dist.omega_rad_s, rng.uniform(*OMEGA_FACTOR, size=3)))
            elif key == "disturbance.phase" and isinstance(dist, SinusoidDisturbance):
                table["phase_rad"] = _vec(rng.uniform(0.0, TWO_PI, size=3))
    disturbance = {ch: t for ch, t in tables.items() if t}
    if disturbance:
        out["disturbance"] = disturbance
    return out


def draw_runs(base: Setup, keys: Sequence[str], *, runs: int, seed: int) -> list[dict[str, Any]]:
    """Runs 0 … runs-1: run k from ``default_rng(SeedSequence(seed).spawn(runs)[k])``."""
    children = np.random.SeedSequence(seed).spawn(runs)
    return [draw_overrides(np.random.default_rng(c), base, keys) for c in children]


def _tuple3(values: Sequence[float]) -> tuple[float, float, float]:
    return (float(values[0]), float(values[1]), float(values[2]))


def apply_overrides(base: Setup, overrides: Mapping[str, Any]) -> Setup:
    """``base`` with one run's overrides (`draw_overrides`' keys only): what ``load_setup(scenario,
    overrides=...)`` gives, without reading and validating the files again."""
    sc = base.scenario
    changes: dict[str, Any] = {}
    if "mass" in overrides:
        m = overrides["mass"]
        changes["mass"] = MassSchedule(
            times_s=tuple(float(t) for t in m["times_s"]), values_kg=tuple(float(v) for v in m["values_kg"])
        )
    if "disturbance" in overrides:
        dist = sc.disturbance
        channels = {
            ch: dataclasses.replace(getattr(dist, ch), **{k: _tuple3(v) for k, v in table.items()})
            for ch, table in overrides["disturbance"].items()
        }
        changes["disturbance"] = dataclasses.replace(dist, **channels)
    setup = dataclasses.replace(base, scenario=dataclasses.replace(sc, **changes)) if changes else base
    if "gains" in overrides:
        g, table = setup.gains, overrides["gains"]
        setup = dataclasses.replace(
            setup,
            gains=dataclasses.replace(
                g,
                smc=dataclasses.replace(g.smc, **table["smc"]),
                pid=dataclasses.replace(g.pid, **table["pid"]),
                se3=dataclasses.replace(g.se3, **table["se3"]),
            ),
        )
    return setup


def describe() -> str:
    """The --vary help text: every key and its distribution."""
    return "; ".join(f"{k}: {v}" for k, v in VARY.items())
