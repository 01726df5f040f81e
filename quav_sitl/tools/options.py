"""The options every process shares, and how a process's config is assembled from them.

A process's config is a frozen dataclass (see `quav_sitl.contracts.config`). It is built, in order of rising
precedence, from the dataclass defaults, ``--config FILE.toml`` (a TOML file whose keys are the
dataclass's fields, with a ``[zenoh]`` table), the command-line flags the user actually gave, and
``--set key=value`` (a dotted key into the same table). Keys of ``--set`` that name no field of a
config with a ``scenario_overrides`` field go there instead, to reach inside the scenario
(``quav simulate --set gains.smc.c1=5``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar

from quav_sitl.contracts.config import (
    ConfigError,
    InvalidValue,
    from_mapping,
    merge,
    overrides_to_mapping,
    read_toml,
)
from quav_sitl.contracts.frames import ZURICH, GeoPoint, enu_to_geodetic

T = TypeVar("T")
_WithHome = TypeVar("_WithHome", bound=Any)  # a frozen config dataclass with a ``home: str | None``

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")

# Vehicle numbering (docs/design.md §2): instance i is vehicle (MAVLink sysid) i + 1; its plant listens on
# TCP 4560 + i; ground stations get UDP 14550 (all vehicles) and 14540 + i.
PLANT_BASE_PORT = 4560
GCS_PORT = 14550
GCS_INSTANCE_BASE_PORT = 14540
# Spawn points: instance i's home (the origin of its local ENU frame, where it starts) lies
# SPAWN_SPACING_M · i east of PX4's default SITL home, so that vehicles neither collide nor overlap on
# a map; each flies its scenario in its own local frame, as PX4's multi-vehicle SITL does.
SPAWN_SPACING_M = 5.0


def vehicle_id(instance: int) -> int:
    return instance + 1


def home_for_instance(instance: int) -> GeoPoint:
    """The geodetic home of vehicle instance ``instance`` (ZURICH for instance 0)."""
    if instance == 0:
        return ZURICH
    return enu_to_geodetic(ZURICH, (SPAWN_SPACING_M * instance, 0.0, 0.0))


# A home given by the user (`quav plant --home LAT,LON,ALT`, or PX4's PX4_HOME_LAT/LON/ALT environment
# variables, which PX4's SITL scripts hand to the simulator) is that vehicle's home as given: the 5 m·i
# spawn offset applies only to the default home, where every instance would otherwise sit on one point.
HOME_ENV = ("PX4_HOME_LAT", "PX4_HOME_LON", "PX4_HOME_ALT")
HOME_LAT_LIMIT_DEG = 85.0  # the locally flat ENU frame (frames.py) degenerates towards the poles
HOME_ALT_RANGE_M = (-500.0, 9000.0)  # the ISA troposphere of the barometer model


def parse_home(text: str) -> GeoPoint:
    """``LAT,LON,ALT`` (degrees, degrees, metres AMSL) → a GeoPoint; ValueError with a one-line reason."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise ValueError(f"expected LAT,LON,ALT (degrees, degrees, metres AMSL), got {text!r}")
    values = []
    for name, part in zip(("latitude", "longitude", "altitude"), parts, strict=True):
        try:
            value = float(part)
        except ValueError:
            raise ValueError(f"{name} {part!r} is not a number (expected LAT,LON,ALT)") from None
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {part!r}")
        values.append(value)
    return check_home(GeoPoint(*values))


def check_home(home: GeoPoint) -> GeoPoint:
    """``home`` if it is a usable home, else ValueError naming the bad coordinate."""
    lat, lon, alt = home.lat_deg, home.lon_deg, home.alt_m
    if not all(math.isfinite(v) for v in (lat, lon, alt)):
        raise ValueError(f"home coordinates must be finite, got {lat}, {lon}, {alt}")
    if abs(lat) > HOME_LAT_LIMIT_DEG:
        limit = HOME_LAT_LIMIT_DEG
        raise ValueError(f"latitude {lat:g} is outside [-{limit:g}, {limit:g}] degrees")
    if not -180.0 <= lon <= 180.0:
        raise ValueError(f"longitude {lon:g} is outside [-180, 180] degrees")
    lo, hi = HOME_ALT_RANGE_M
    if not lo <= alt <= hi:
        raise ValueError(f"altitude {alt:g} m is outside [{lo:g}, {hi:g}] m AMSL")
    return home


def checked_home_option(home: str | None) -> None:
    """A config's ``home`` option (None, or ``LAT,LON,ALT``), or InvalidValue("home", reason)."""
    if home is not None:
        try:
            parse_home(home)
        except ValueError as exc:
            raise InvalidValue("home", str(exc)) from None


def home_from_environment(environ: Mapping[str, str]) -> str | None:
    """The home PX4's environment variables name, as ``LAT,LON,ALT``, or None when none is set.

    Each variable is taken on its own, as PX4's simulators do; one that is not set keeps Zürich's value
    (PX4's default). A set variable that is not a number is a ValueError naming it.
    """
    given = {name: environ[name].strip() for name in HOME_ENV if environ.get(name, "").strip()}
    if not given:
        return None
    values = []
    for name, default in zip(HOME_ENV, (ZURICH.lat_deg, ZURICH.lon_deg, ZURICH.alt_m), strict=True):
        text = given.get(name)
        if text is None:
            values.append(default)
            continue
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{name}={text!r} is not a number") from None
        if not math.isfinite(value):
            raise ValueError(f"{name}={text!r} is not finite")
        values.append(value)
    try:
        check_home(GeoPoint(*values))
    except ValueError as exc:
        raise ValueError(f"{', '.join(f'{k}={v}' for k, v in given.items())}: {exc}") from None
    return ",".join(repr(v) for v in values)


def plant_home(instance: int, home: str | None = None) -> GeoPoint:
    """Vehicle ``instance``'s home: the given ``LAT,LON,ALT`` as is, else `home_for_instance`."""
    return home_for_instance(instance) if home is None else parse_home(home)


def with_environment_home(config: _WithHome, environ: Mapping[str, str]) -> _WithHome:
    """``config`` with PX4's PX4_HOME_LAT/LON/ALT as its home when none was given (--home, --config,
    --set); a bad variable is a ConfigError (one line, exit 2). For `quav plant` and `quav controller`."""
    if config.home is not None:
        return config
    try:
        home = home_from_environment(environ)
    except ValueError as exc:
        raise ConfigError(f"bad home in the environment: {exc}") from None
    return config if home is None else dataclasses.replace(config, home=home)


def plant_port(instance: int, port: int | None = None) -> int:
    """The plant's TCP port for ``instance``, unless an explicit ``port`` is given."""
    return PLANT_BASE_PORT + instance if port is None else port


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def speed_argument(text: str) -> float | str:
    """``--speed``: ``max`` (as fast as the lockstep goes) or a sim/wall ratio > 0 (1.0 = real time)."""
    if text == "max":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'max' or a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def add_common_arguments(
    parser: argparse.ArgumentParser,
    *,
    instance: bool = True,
    duration: bool = True,
    zenoh: bool | Literal["listen"] = True,
) -> None:
    """Add the shared options. Defaults are suppressed so that only flags the user gave are seen.

    ``zenoh="listen"`` offers only ``--zenoh-listen`` and ``--zenoh-config`` (for the router).
    """
    group = parser.add_argument_group("common options")
    sup = argparse.SUPPRESS
    group.add_argument(
        "--config", metavar="FILE.toml", default=None, help="read options from a TOML file (keys as below)"
    )
    group.add_argument(
        "--set",
        dest="overrides",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one option or scenario key, e.g. --set duration_s=10 (repeatable; TOML values)",
    )
    if instance:
        group.add_argument(
            "--instance",
            type=_non_negative_int,
            metavar="I",
            default=sup,
            help="vehicle instance i (vehicle id and MAVLink sysid i+1, plant port 4560+i); default 0",
        )
    if duration:
        group.add_argument(
            "--duration",
            dest="duration_s",
            type=_positive_float,
            metavar="SECONDS",
            default=sup,
            help="stop after this many seconds of sim time",
        )
    if zenoh is True:
        group.add_argument(
            "--zenoh-mode", choices=("client", "peer", "router"), default=sup, help="zenoh mode (client)"
        )
        group.add_argument(
            "--zenoh-connect",
            metavar="ENDPOINT",
            action="append",
            default=sup,
            help="zenoh endpoint to connect to (repeatable; default tcp/127.0.0.1:7447)",
        )
    if zenoh:
        group.add_argument(
            "--zenoh-listen",
            metavar="ENDPOINT",
            action="append",
            default=sup,
            help="zenoh endpoint to listen on (repeatable)",
        )
        group.add_argument(
            "--zenoh-config", metavar="FILE.json5", default=sup, help="a zenoh config file, applied first"
        )
    group.add_argument("--log-level", choices=LOG_LEVELS, default=sup, help="logging level (INFO)")


_ZENOH_FLAGS = {
    "zenoh_mode": "mode",
    "zenoh_connect": "connect",
    "zenoh_listen": "listen",
    "zenoh_config": "config_file",
}


def explicit_options(args: argparse.Namespace) -> dict[str, Any]:
    """The options the user gave on the command line, as a TOML-like table (zenoh flags nested)."""
    data: dict[str, Any] = {}
    for name, value in vars(args).items():
        if name in ("config", "overrides", "command"):
            continue
        if name in _ZENOH_FLAGS:
            data.setdefault("zenoh", {})[_ZENOH_FLAGS[name]] = value
        else:
            data[name] = value
    return data


def build_config(cls: type[T], args: argparse.Namespace) -> T:
    """Assemble and validate the process config ``cls`` from defaults, --config, flags and --set."""
    data: dict[str, Any] = {}
    source = "command line"
    if getattr(args, "config", None):
        data = read_toml(args.config)
        source = f"{Path(args.config).name} and command line"
    data = merge(data, explicit_options(args))
    overrides = overrides_to_mapping(getattr(args, "overrides", []) or [])
    fields = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    if "scenario_overrides" in fields:
        to_scenario = {k: v for k, v in overrides.items() if k not in fields}
        overrides = {k: v for k, v in overrides.items() if k in fields}
        if to_scenario:
            data["scenario_overrides"] = merge(data.get("scenario_overrides", {}), to_scenario)
    data = merge(data, overrides)
    return from_mapping(cls, data, source=source)
