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
from dataclasses import dataclass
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


SPEEDS = ("auto", "max")  # the named speeds; anything else is a sim/wall ratio


def speed_argument(text: str) -> float | str:
    """``--speed``: ``auto`` (from the scenario: `pacing`), ``max`` (as fast as the lockstep goes) or a
    sim/wall ratio > 0 (1.0 = real time)."""
    if text in SPEEDS:
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto', 'max' or a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def check_speed(speed: float | str) -> None:
    """A config's ``speed`` (``auto``, ``max`` or a finite ratio > 0), or InvalidValue("speed", reason)."""
    if isinstance(speed, str):
        ok = speed in SPEEDS
    else:
        ok = not isinstance(speed, bool) and speed > 0 and math.isfinite(speed)
    if not ok:
        raise InvalidValue("speed", f"must be 'auto', 'max' or a finite number > 0, got {speed!r}")


@dataclass(frozen=True)
class Pacing:
    """How fast a plant runs, and why: ``ratio`` of sim time to wall time, None for as fast as the
    controller answers. ``str()`` is the line a process logs at startup."""

    ratio: float | None
    why: str

    def __str__(self) -> str:
        return f"speed {'max' if self.ratio is None else repr(self.ratio)} ({self.why})"


def pacing(speed: float | str, *, scenario: str, autostart: bool) -> Pacing:
    """What ``--speed`` means for a plant flying ``scenario``. ``auto`` (the default): real time for a
    scenario that does not autostart (``interactive``, ``external``: it waits on the ground for a ground
    station or an external firmware to fly it, docs/design.md §5), ``max`` for every other (a batch run)."""
    check_speed(speed)
    if speed == "auto":
        if not autostart:
            why = (
                f"real time: scenario {scenario} waits on the ground for a ground station or an external "
                "firmware to fly it; --speed max to run flat out"
            )
            return Pacing(1.0, why)
        why = (
            f"as fast as the controller answers: scenario {scenario} flies itself, a batch run; "
            "--speed 1.0 for real time"
        )
        return Pacing(None, why)
    if speed == "max":
        return Pacing(None, "as fast as the controller answers, as given")
    ratio = float(speed)
    return Pacing(ratio, "real time, as given" if ratio == 1.0 else f"{ratio:g}x real time, as given")


DurationKind = Literal["scenario", "sim", "wall"]

# What ``--duration SECONDS`` means, by the kind of process (`add_common_arguments`): a process that flies
# a scenario flies that much sim time (default: the scenario's ``duration_s``); one that records sim
# time stops once it reaches it; one that has no sim time (the router, the predictor, `quav alerts`)
# runs that many wall-clock seconds (its ``max_runtime_s``; also ``--max-runtime``).
_DURATION_HELP: dict[str, str] = {
    "scenario": "fly this many seconds of sim time (default: the scenario's duration_s)",
    "sim": "stop once sim time reaches this many seconds (default: run until stopped)",
    "wall": "stop after this many wall-clock seconds: this process has no sim time (default: run until "
    "stopped)",
}


def add_common_arguments(
    parser: argparse.ArgumentParser,
    *,
    instance: bool = True,
    duration: DurationKind | Literal[False] = "scenario",
    zenoh: bool | Literal["listen", "client"] = True,
) -> None:
    """Add the shared options. Defaults are suppressed so that only flags the user gave are seen (each
    option's default is its config's, stated in its help by `document_options`).

    ``duration`` says what ``--duration`` means (`_DURATION_HELP`), False: no ``--duration``.
    ``zenoh="listen"`` offers only ``--zenoh-listen`` and ``--zenoh-config`` (for the router);
    ``zenoh="client"`` all but ``--zenoh-mode`` (`quav up`: its sessions and children join as clients).
    """
    group = parser.add_argument_group("common options")
    sup = argparse.SUPPRESS
    group.add_argument(
        "--config",
        metavar="FILE.toml",
        default=None,
        help="read options from a TOML file: its keys are the config keys each option's help names, "
        "the zenoh ones in a [zenoh] table",
    )
    group.add_argument(
        "--set",
        dest="overrides",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one config key or scenario key, e.g. --set duration_s=10 (repeatable; TOML values)",
    )
    if instance:
        group.add_argument(
            "--instance",
            type=_non_negative_int,
            metavar="I",
            default=sup,
            help="vehicle instance i: vehicle id and MAVLink sysid i+1, plant port 4560+i",
        )
    if duration:
        names = ("--duration", "--max-runtime") if duration == "wall" else ("--duration",)
        group.add_argument(
            *names,
            dest="max_runtime_s" if duration == "wall" else "duration_s",
            type=_positive_float,
            metavar="SECONDS",
            default=sup,
            help=_DURATION_HELP[duration],
        )
    if zenoh is True:
        group.add_argument(
            "--zenoh-mode", choices=("client", "peer", "router"), default=sup, help="zenoh mode"
        )
    if zenoh is True or zenoh == "client":
        group.add_argument(
            "--zenoh-connect",
            metavar="ENDPOINT",
            action="append",
            default=sup,
            help="zenoh endpoint to connect to (repeatable)",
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
    group.add_argument("--log-level", choices=LOG_LEVELS, default=sup, help="logging level")


_ZENOH_FLAGS = {
    "zenoh_mode": "mode",
    "zenoh_connect": "connect",
    "zenoh_listen": "listen",
    "zenoh_config": "config_file",
}
_NOT_CONFIG_KEYS = ("config", "overrides", "command")  # parsed options that are not config keys


def config_key(dest: str) -> str:
    """The config key (dotted: a ``[zenoh]`` table's key is ``zenoh.KEY``) an option's ``dest`` sets, as
    `explicit_options` and `build_config` set it and as ``--config`` and ``--set`` take it."""
    return f"zenoh.{_ZENOH_FLAGS[dest]}" if dest in _ZENOH_FLAGS else dest


def explicit_options(args: argparse.Namespace) -> dict[str, Any]:
    """The options the user gave on the command line, as a TOML-like table (zenoh flags nested)."""
    data: dict[str, Any] = {}
    for name, value in vars(args).items():
        if name in _NOT_CONFIG_KEYS:
            continue
        node = data
        *tables, last = config_key(name).split(".")
        for table in tables:
            node = node.setdefault(table, {})
        node[last] = value
    return data


def config_default(cls: type, key: str) -> Any:
    """The default of the dotted config ``key`` of the config dataclass ``cls`` (inside a table, the value
    its default, built by its factory, holds); KeyError if ``cls`` has no such key."""
    value: Any = None
    owner: Any = cls
    for part in key.split("."):
        if not dataclasses.is_dataclass(owner):
            raise KeyError(key)
        fields = {f.name: f for f in dataclasses.fields(owner) if f.init}
        if part not in fields:
            raise KeyError(key)
        field = fields[part]
        if not isinstance(owner, type):  # inside a table whose default is an instance: its own value
            value = getattr(owner, part)
        elif field.default is not dataclasses.MISSING:
            value = field.default
        elif field.default_factory is not dataclasses.MISSING:
            value = field.default_factory()
        else:
            raise KeyError(key)  # a required key: every process option has a default
        owner = value if dataclasses.is_dataclass(value) else type(value)
    return value


# units of a key's suffix, for the default a help states ("units stay in key names": duration_s)
_UNITS = (("_hz", "Hz"), ("_us", "µs"), ("_kg", "kg"), ("_mps", "m/s"), ("_m", "m"), ("_s", "s"))


def render_default(value: Any, key: str) -> str | None:
    """A config default as an option's help states it (``0.3 m`` for ``warning_m``), or None when it
    is no value to state (None, empty: the help says what that means)."""
    if (
        value is None
        or value == ""
        or value == ()
        or isinstance(value, dict)
        or dataclasses.is_dataclass(value)
    ):
        return None
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    text = repr(value) if isinstance(value, float) else str(value)
    if isinstance(value, int | float):
        unit = next((u for suffix, u in _UNITS if key.endswith(suffix)), None)
        if unit is not None:
            return f"{text} {unit}"
    return text


def stated_default(action: argparse.Action, value: Any, key: str) -> str | None:
    """`render_default` for ``action``'s help: a list the option takes as several words (``nargs="+"``,
    ``--scenarios a b``) is stated as it is typed, space-separated; other lists comma-separated."""
    if isinstance(value, tuple) and value and action.nargs in ("+", "*"):
        return " ".join(str(v) for v in value)
    return render_default(value, key)


def final_group(text: str) -> int | None:
    """Where the parenthesised group that ends ``text`` starts (None if ``text`` ends in none)."""
    if not text.endswith(")"):
        return None
    depth = 0
    for k in range(len(text) - 1, -1, -1):
        depth += {")": 1, "(": -1}.get(text[k], 0)
        if depth == 0:
            return k
    return None


def help_with_key(text: str, *, key: str, default: Any, sets: Any = None) -> str:
    """An option's help ending with its default and the config key it sets, in a final parenthesised
    group (a help's own final ``(repeatable ...)`` or ``(default: ...)`` group takes them): ``... (repeatable;
    default: tcp/127.0.0.1:7447; config key: zenoh.connect)``. A help that states its own ``default:``
    there (a default that is no plain value: ``4560 + instance``) keeps it; a flag (``sets``: the value
    it stores) names the value: ``(config key: publish_truth = false)``."""
    text = text.rstrip()
    start = final_group(text)
    group = "" if start is None else text[start:]
    if not group.startswith("(repeatable") and "default:" not in group:
        group = ""  # a remark of its own, not the option's notes: the notes follow in a group of theirs
    if sets is not None:
        note = f"config key: {key} = {render_default(sets, '')}"
    elif "default:" in group or (stated := render_default(default, key)) is None:
        note = f"config key: {key}"
    else:
        note = f"default: {stated}; config key: {key}"
    return f"{text[:-1]}; {note})" if group else f"{text} ({note})"


def set_help(parser: argparse.ArgumentParser, dest: str, text: str) -> None:
    """Reword the help of ``parser``'s option ``dest`` (a common option that means more in one process)."""
    for action in parser._actions:  # argparse has no public list of its actions
        if action.dest == dest:
            action.help = text
            return
    raise ValueError(f"no option sets {dest!r}")


def document_options(parser: argparse.ArgumentParser, cls: type) -> None:
    """End every option's help with its default and the config key it sets (`help_with_key`), from the
    config dataclass ``cls`` that `build_config` builds (one place: the key is `config_key`, the same
    mapping `explicit_options` uses). An option whose key ``cls`` lacks is a ValueError."""
    for action in parser._actions:  # argparse has no public list of its actions
        if not action.option_strings or action.dest in (*_NOT_CONFIG_KEYS, "help") or action.help is None:
            continue
        key = config_key(action.dest)
        try:
            default = config_default(cls, key)
        except KeyError:
            raise ValueError(f"{action.option_strings[0]} sets {key!r}, which {cls.__name__} lacks") from None
        sets = action.const if action.nargs == 0 else None
        stated = stated_default(action, default, key)  # as the help states it, already rendered
        action.help = help_with_key(action.help, key=key, default=stated, sets=sets)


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
