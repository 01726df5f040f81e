"""Parameter and scenario files: frozen, validated dataclasses loaded from TOML.

Four kinds of file ship in ``quav_sitl/data/``, each loaded by name or by path:

- ``vehicles/<name>.toml`` → `Vehicle`: mass, inertia, motor constants (eqs. 8–9), rotor geometry;
- ``gains/<name>.toml`` → `ControllerGains`: the controllers' gains;
- ``noise/<name>.toml`` → `NoiseProfile`: sensor noise;
- ``scenarios/<name>.toml`` → `Scenario`: a run — mode, files above, rates, initial state, mass
  schedule, disturbances, reference, duration, seed.

`load_setup` loads a scenario together with the vehicle, gains and noise files it names, applying
``--set`` overrides. All errors are `ConfigError`s naming the file and the key (see
`quav_sitl.contracts.config`).
Frames: ENU world, FLU body (docs/design.md §2). Units are in the field names.

The dataclasses live by subject in `quav_sitl.contracts.vehicle`, `.gains`, `.noise`, `.scenario` (with
the enums in `.modes`); this module loads them and every name it had stays importable from here.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = [
    "KINDS",
    "Actuators",
    "ConfigError",
    "ConstantDisturbance",
    "ControllerGains",
    "Disturbance",
    "Disturbances",
    "FidelityMode",
    "GpsNoise",
    "GustDisturbance",
    "HoverReference",
    "InitialState",
    "InvalidValue",
    "MassSchedule",
    "Motor",
    "NoDisturbance",
    "NoiseProfile",
    "PidGains",
    "RampDisturbance",
    "Rates",
    "Reference",
    "Rotor",
    "Scenario",
    "Se3Gains",
    "SensorNoise",
    "Setup",
    "SinusoidDisturbance",
    "SmcGains",
    "SpiralReference",
    "StateSource",
    "Vec3",
    "Vehicle",
    "WaypointsReference",
    "from_mapping",
    "load_gains",
    "load_noise",
    "load_scenario",
    "load_setup",
    "load_vehicle",
    "merge",
    "read_toml",
    "resolve",
    "shipped",
]

from quav_sitl.contracts.checks import Vec3
from quav_sitl.contracts.config import ConfigError, InvalidValue, from_mapping, merge, read_toml
from quav_sitl.contracts.gains import ControllerGains, PidGains, Se3Gains, SmcGains
from quav_sitl.contracts.modes import FidelityMode, StateSource
from quav_sitl.contracts.noise import GpsNoise, NoiseProfile, SensorNoise
from quav_sitl.contracts.scenario import (
    ConstantDisturbance,
    Disturbance,
    Disturbances,
    GustDisturbance,
    HoverReference,
    InitialState,
    MassSchedule,
    NoDisturbance,
    RampDisturbance,
    Rates,
    Reference,
    Scenario,
    SinusoidDisturbance,
    SpiralReference,
    WaypointsReference,
)
from quav_sitl.contracts.vehicle import Actuators, Motor, Rotor, Vehicle

KINDS = ("vehicles", "gains", "noise", "scenarios")


@dataclass(frozen=True)
class Setup:
    """A scenario with the vehicle, gains and noise profile it names, all loaded and validated."""

    scenario: Scenario
    vehicle: Vehicle
    gains: ControllerGains
    noise: NoiseProfile


# --------------------------------------------------------------------------------------------- loading


def shipped(kind: str) -> list[str]:
    """The names of the shipped files of one kind (``vehicles``, ``gains``, ``noise``, ``scenarios``)."""
    folder = resources.files("quav_sitl") / "data" / kind
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def _is_path(name: str) -> bool:
    return name.endswith(".toml") or "/" in name or "\\" in name


def resolve(kind: str, name: str, *, relative_to: Path | None = None) -> Path:
    """The file for ``name``: a shipped name, or a path (relative paths from ``relative_to``)."""
    if _is_path(name):
        path = Path(name).expanduser()
        if not path.is_absolute() and relative_to is not None:
            path = relative_to / path
        return path
    names = shipped(kind)
    if name not in names:
        raise ConfigError(f"unknown {kind.removesuffix('s')} '{name}' (shipped: {', '.join(names)})")
    return Path(str(resources.files("quav_sitl") / "data" / kind / f"{name}.toml"))


_CLASSES: dict[str, type] = {
    "vehicles": Vehicle,
    "gains": ControllerGains,
    "noise": NoiseProfile,
    "scenarios": Scenario,
}


def _load(kind: str, name: str, overrides: dict[str, Any] | None, relative_to: Path | None) -> Any:
    path = resolve(kind, name, relative_to=relative_to)
    data = read_toml(path)
    if overrides:
        data = merge(data, overrides)
    return from_mapping(_CLASSES[kind], data, source=path.name)


def load_vehicle(name: str, *, overrides: dict[str, Any] | None = None) -> Vehicle:
    return _load("vehicles", name, overrides, None)


def load_gains(name: str, *, overrides: dict[str, Any] | None = None) -> ControllerGains:
    return _load("gains", name, overrides, None)


def load_noise(name: str, *, overrides: dict[str, Any] | None = None) -> NoiseProfile:
    return _load("noise", name, overrides, None)


def load_scenario(name: str, *, overrides: dict[str, Any] | None = None) -> Scenario:
    return _load("scenarios", name, overrides, None)


def load_setup(name: str, *, overrides: dict[str, Any] | None = None) -> Setup:
    """Load a scenario and the files it names.

    ``overrides`` is a nested mapping (from ``--set``). Its ``vehicle``, ``gains`` and ``noise``
    entries, when they are tables, override inside those files (``--set vehicle.mass_kg=2``); as
    strings they choose another file (``--set vehicle=px4-quadx``). Everything else overrides the
    scenario (``--set duration_s=10``).
    """
    overrides = dict(overrides or {})
    inner = {k: overrides.pop(k) for k in ("vehicle", "gains", "noise") if isinstance(overrides.get(k), dict)}
    scenario_path = resolve("scenarios", name)
    scenario: Scenario = _load("scenarios", name, overrides, None)
    base = scenario_path.parent
    for kind, key in (("vehicles", "vehicle"), ("gains", "gains"), ("noise", "noise")):
        # a name or path that finds no file: say which file and key named it (the file's own errors
        # below name that file)
        try:
            path = resolve(kind, getattr(scenario, key), relative_to=base)
        except ConfigError as exc:
            raise ConfigError(f"{scenario_path.name}: key '{key}': {exc}") from None
        if not path.is_file():
            raise ConfigError(f"{scenario_path.name}: key '{key}': no such file {str(path)!r}")
    return Setup(
        scenario=scenario,
        vehicle=_load("vehicles", scenario.vehicle, inner.get("vehicle"), base),
        gains=_load("gains", scenario.gains, inner.get("gains"), base),
        noise=_load("noise", scenario.noise, inner.get("noise"), base),
    )
