"""The flight set of `quav dataset`: randomised variants of a scenario (the ranges and their draws are
described in `firmware_bridge.harness.dataset`).

Variant 0 is the scenario as shipped; variants 1… are drawn from one explicit `np.random.Generator`
within `VariantRanges`. A `Variant` is a scenario name plus ``--set``-style overrides (a nested mapping),
so any flight can be flown again with ``load_setup(name, overrides=...)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from quav_sitl.contracts.config import InvalidValue
from quav_sitl.contracts.params import (
    ConstantDisturbance,
    Disturbance,
    GustDisturbance,
    NoDisturbance,
    RampDisturbance,
    Setup,
    SinusoidDisturbance,
    load_setup,
)

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class VariantRanges:
    """Where the randomised variants are drawn from (see the module docstring)."""

    mass_min_kg: float = 0.9
    mass_max_kg: float = 3.5
    max_mass_steps: int = 2
    force_factor: tuple[float, float] = (0.5, 2.0)
    torque_factor: tuple[float, float] = (0.5, 1.0)
    ramp_factor: tuple[float, float] = (0.5, 1.25)
    ramp_heading_rad: tuple[float, float] = (0.0, 0.0)
    gust_probability: float = 0.5

    def __post_init__(self) -> None:
        if not 0 < self.mass_min_kg < self.mass_max_kg:
            raise InvalidValue(
                "mass_max_kg",
                f"need 0 < mass_min_kg < mass_max_kg, got {self.mass_min_kg}, {self.mass_max_kg}",
            )
        if self.max_mass_steps < 0:
            raise InvalidValue("max_mass_steps", f"must be >= 0, got {self.max_mass_steps}")
        for name in ("force_factor", "torque_factor", "ramp_factor"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise InvalidValue(name, f"must be [low, high] with 0 <= low <= high, got [{lo}, {hi}]")
        lo, hi = self.ramp_heading_rad
        if not -math.pi <= lo <= hi <= math.pi:
            raise InvalidValue(
                "ramp_heading_rad", f"must be [low, high] with -pi <= low <= high <= pi, got [{lo}, {hi}]"
            )
        if not 0 <= self.gust_probability <= 1:
            raise InvalidValue("gust_probability", f"must be in [0, 1], got {self.gust_probability}")


@dataclass(frozen=True)
class Variant:
    """One flight to fly: a scenario, its variant index (0 = as shipped), plant seed and overrides."""

    scenario: str
    index: int
    seed: int
    overrides: Mapping[str, Any]

    def setup(self) -> Setup:
        return load_setup(self.scenario, overrides=_deep_copy(self.overrides))

    def as_json(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "variant": self.index, "seed": self.seed,
                "overrides": _deep_copy(self.overrides)}  # fmt: skip


def _deep_copy(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _deep_copy(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_deep_copy(v) for v in value]
    return value


def _r(x: float) -> float:
    """Variant parameters are rounded to 6 significant digits so that the metadata reads cleanly."""
    return float(f"{x:.6g}")


def _vec(values: Sequence[float]) -> list[float]:
    return [_r(float(v)) for v in values]


def _factors(rng: np.random.Generator, bounds: tuple[float, float]) -> np.ndarray:
    return rng.uniform(bounds[0], bounds[1], size=3)


def _draw_mass(rng: np.random.Generator, duration_s: float, ranges: VariantRanges) -> dict[str, Any]:
    n_steps = int(rng.integers(0, ranges.max_mass_steps + 1))
    times = sorted({round(float(t), 2) for t in rng.uniform(0.15 * duration_s, 0.85 * duration_s, n_steps)})
    masses = rng.uniform(ranges.mass_min_kg, ranges.mass_max_kg, size=len(times) + 1)
    return {"times_s": [0.0, *times], "values_kg": [round(float(m), 3) for m in masses]}


def _draw_disturbance(
    rng: np.random.Generator,
    shipped: Disturbance,
    *,
    duration_s: float,
    factor: tuple[float, float],
    ramp_factor: tuple[float, float],
    channel: str,
    gust_probability: float,
    ramp_heading_rad: tuple[float, float] = (0.0, 0.0),
) -> dict[str, Any] | None:
    """A new table for one disturbance channel (None: leave the scenario's)."""
    if isinstance(shipped, SinusoidDisturbance):
        f = _factors(rng, factor)
        return {
            "kind": "sinusoid",
            "amplitude": _vec(np.multiply(shipped.amplitude, f)),
            "offset": _vec(np.multiply(shipped.offset, f)),
            "omega_rad_s": _vec(np.multiply(shipped.omega_rad_s, rng.uniform(0.75, 1.33, size=3))),
            "phase_rad": _vec(rng.uniform(0.0, TWO_PI, size=3)),
        }
    if isinstance(shipped, ConstantDisturbance):
        return {"kind": "constant", "value": _vec(np.multiply(shipped.value, _factors(rng, factor)))}
    if isinstance(shipped, RampDisturbance):
        final = np.multiply(shipped.rate_per_s, shipped.stop_s - shipped.start_s) * _factors(rng, ramp_factor)
        start = float(rng.uniform(0.1, 0.4)) * duration_s
        length = float(rng.uniform(0.3, 0.5)) * duration_s
        if ramp_heading_rad[1] > ramp_heading_rad[0]:
            heading = float(rng.uniform(*ramp_heading_rad))
            c, s = math.cos(heading), math.sin(heading)
            final = np.array([c * final[0] - s * final[1], s * final[0] + c * final[1], final[2]])
        return {
            "kind": "ramp",
            "start_s": _r(start),
            "stop_s": _r(start + length),
            "rate_per_s": _vec(final / length),
        }
    if isinstance(shipped, GustDisturbance):
        return {
            "kind": "gust",
            "sigma": _vec(np.multiply(shipped.sigma, _factors(rng, factor))),
            "mean": _vec(np.multiply(shipped.mean, _factors(rng, factor))),
            "correlation_time_s": _r(shipped.correlation_time_s * float(rng.uniform(0.5, 2.0))),
        }
    assert isinstance(shipped, NoDisturbance)
    if not rng.uniform() < gust_probability:
        return None
    if channel == "force_n":
        return {
            "kind": "gust",
            "sigma": _vec(rng.uniform(0.2, 0.8, size=3)),
            "mean": _vec(rng.uniform(-0.5, 0.5, size=3)),
            "correlation_time_s": _r(float(rng.uniform(1.0, 5.0))),
        }
    return {
        "kind": "gust",
        "sigma": _vec(rng.uniform(0.0, 0.02, size=3)),
        "correlation_time_s": _r(float(rng.uniform(0.5, 2.0))),
    }


def draw_variant(
    scenario: str,
    index: int,
    rng: np.random.Generator,
    *,
    duration_s: float | None = None,
    ranges: VariantRanges | None = None,
) -> Variant:
    """Variant ``index`` of ``scenario``: 0 is the scenario as shipped (``rng`` untouched), others are drawn
    from ``rng`` within ``ranges``. ``duration_s`` (default: the scenario's) bounds the drawn times."""
    ranges = ranges if ranges is not None else VariantRanges()
    base: dict[str, Any] = {} if duration_s is None else {"duration_s": duration_s}
    sc = load_setup(scenario, overrides=dict(base)).scenario
    if index == 0:
        return Variant(scenario, 0, sc.seed, base)
    duration = sc.duration_s
    seed = int(rng.integers(0, 2**31))
    mass = _draw_mass(rng, duration, ranges)
    takeoff_kg = mass["values_kg"][0]
    overrides: dict[str, Any] = {
        **base,
        "seed": seed,
        "mass": mass,
        # The operator configures the take-off mass; only the in-flight changes are unknown.
        "gains": {
            "smc": {"mass_hat_initial_kg": takeoff_kg},
            "pid": {"hover_mass_kg": takeoff_kg},
            "se3": {"mass_kg": takeoff_kg},
        },
    }
    disturbance: dict[str, Any] = {}
    for channel, factor in (("force_n", ranges.force_factor), ("torque_nm", ranges.torque_factor)):
        table = _draw_disturbance(
            rng,
            getattr(sc.disturbance, channel),
            duration_s=duration,
            factor=factor,
            ramp_factor=ranges.ramp_factor,
            channel=channel,
            gust_probability=ranges.gust_probability,
            ramp_heading_rad=ranges.ramp_heading_rad,
        )
        if table is not None:
            disturbance[channel] = table
    if disturbance:
        overrides["disturbance"] = disturbance
    return Variant(scenario, index, seed, overrides)


def draw_variants(
    scenario: str,
    *,
    runs: int,
    rng: np.random.Generator,
    duration_s: float | None = None,
    ranges: VariantRanges | None = None,
) -> list[Variant]:
    """Variants 0 … runs-1 of ``scenario``, in order, from one generator."""
    return [draw_variant(scenario, k, rng, duration_s=duration_s, ranges=ranges) for k in range(runs)]
