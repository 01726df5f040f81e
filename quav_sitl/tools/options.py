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
from pathlib import Path
from typing import Any, Literal, TypeVar

from quav_sitl.contracts.config import from_mapping, merge, overrides_to_mapping, read_toml
from quav_sitl.contracts.frames import ZURICH, GeoPoint, enu_to_geodetic

T = TypeVar("T")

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
