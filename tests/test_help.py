"""What `quav COMMAND --help` says is what the code does (issue 23 item 4): every option's stated default is
its config's default, the config key its help names is the key `--config` takes, the README's table of
common options is the parsers', and `--speed` defaults to real time exactly where a ground station or an
external firmware is meant to fly."""

from __future__ import annotations

import argparse
import enum
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from quav_sitl.contracts.config import ConfigError
from quav_sitl.contracts.params import load_scenario, shipped
from quav_sitl.lockstep.server import PlantConfig
from quav_sitl.tools import cli, options, up

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTED = [c.name for c in cli.SUBCOMMANDS if c.config is not None]
# the notes that end every option's help: "(...; default: 0.3 m; config key: warning_m)"
NOTES = re.compile(
    r"(?:default: (?P<default>[^;()]*); )?config key: (?P<key>[\w.]+)(?: = (?P<sets>true|false))?\)$"
)


def _options(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The parser's options that set a config key (not --help, --config, --set)."""
    skip = ("help", "config", "overrides")
    return [a for a in parser._actions if a.option_strings and a.dest not in skip]


def _dotted(obj: Any, key: str) -> Any:
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def test_only_the_commands_owned_elsewhere_leave_their_options_undocumented() -> None:
    assert {c.name for c in cli.SUBCOMMANDS if c.config is None} == set()


@pytest.mark.parametrize("name", DOCUMENTED)
def test_each_option_states_its_config_default_and_the_key_it_sets(name: str) -> None:
    parser = cli.subcommand_parser(name)
    cls = cli.config_class(name)
    assert cls is not None
    built = _build(name, _BASE.get(name, []))  # what a command line without these options runs with
    for action in _options(parser):
        flag = action.option_strings[0]
        # no default of the parser's own: the config's is the one that applies (and --config can set it)
        assert action.default is argparse.SUPPRESS, flag
        notes = NOTES.search(action.help or "")
        assert notes is not None, f"{name} {flag}: {action.help!r} does not end with its config key"
        key = notes["key"]
        assert key == options.config_key(action.dest), flag
        default = options.config_default(cls, key)  # KeyError: the help names a key the config lacks
        if action.dest != "out" and flag not in _BASE.get(name, []):  # (a base option is given)
            assert _dotted(built, key) == default, f"{name} {flag}: runs with {_dotted(built, key)!r}"
        stated = options.stated_default(action, default, key)
        if action.nargs == 0:  # a flag: it names the value it sets, and that is not the default
            assert notes["sets"] == options.render_default(action.const, ""), flag
            assert action.const != default, flag
        elif stated is not None:
            assert notes["default"] is not None, f"{name} {flag}: the default {stated} is not stated"
            assert re.match(rf"{re.escape(stated)}\b", notes["default"]), (
                name,
                flag,
                notes["default"],
                stated,
            )
        # a default is stated once, in the notes: not also, by hand, elsewhere in the help
        body = (action.help or "")[: notes.start()]
        assert "default" not in body, f"{name} {flag}: {action.help!r}"
        if stated is not None:
            assert f"({stated})" not in body and f"({stated};" not in body, f"{name} {flag}: {action.help!r}"


def test_the_predictor_says_what_its_thresholds_are() -> None:
    helps = {a.dest: a.help for a in _options(cli.subcommand_parser("predictor"))}
    assert helps["warning_m"] == (
        "raise a warning alert when the forecast's peak tracking error exceeds M metres for --consecutive "
        "forecasts in a row (default: 0.3 m; config key: warning_m)"
    )
    assert helps["max_runtime_s"] == (
        "stop after this many wall-clock seconds: this process has no sim time (default: run until "
        "stopped; config key: max_runtime_s)"
    )


def test_a_help_of_its_own_default_keeps_it_and_gains_the_key() -> None:
    port = options.help_with_key("TCP port (default: 4560 + instance)", key="port", default=None)
    assert port == "TCP port (default: 4560 + instance; config key: port)"
    listen = options.help_with_key(
        "endpoint (repeatable)", key="zenoh.listen", default=("tcp/a:1", "tcp/b:2")
    )
    assert listen == "endpoint (repeatable; default: tcp/a:1,tcp/b:2; config key: zenoh.listen)"
    flag = options.help_with_key("no plot", key="plot", default=True, sets=False)
    assert flag == "no plot (config key: plot = false)"
    remark = options.help_with_key("runs (0 = forever)", key="repeat", default=1)
    assert remark == "runs (0 = forever) (default: 1; config key: repeat)"


def test_an_option_whose_key_the_config_lacks_is_refused() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--speeed", default=argparse.SUPPRESS, help="typo")
    with pytest.raises(ValueError) as info:
        options.document_options(parser, PlantConfig)
    assert str(info.value) == "--speeed sets 'speeed', which PlantConfig lacks"


# ------------------------------------------------------------- the key in the help is the key --config takes

# a value for each option that differs from its default and passes validation (strings cannot be guessed)
_VALUES: dict[str, str] = {
    "scenario": "hover", "host": "127.0.0.2", "home": "47.0,8.0,500.0", "record": "run.csv",
    "model_dir": "some/model", "model": "some/model", "out_dir": "rec", "controller": "pid",
    "gcs": "udpout:127.0.0.1:14560", "router_connect": "tcp/127.0.0.2:7447", "connect": "tcp/127.0.0.2:7447",
    "zenoh_connect": "tcp/127.0.0.2:7447", "zenoh_listen": "tcp/127.0.0.1:46001", "signing_key": "key.bin",
    "tlog": "gcs.tlog", "speed": "2.0", "vary": "disturbance.omega", "warning_m": "0.5", "critical_m": "2.0",
    "clear_m": "0.1", "vehicles": "2", "vehicle": "2", "record_every": "3", "scenarios": "hover",
    "controllers": "pid", "data": "other.csv", "heldout": "held.csv", "ship_split": "held-out",
}  # fmt: skip
_BASE: dict[str, list[str]] = {  # what a command needs to build at all
    "montecarlo": ["--out", "mc.npz"],
    "dataset": ["--scenario", "hover", "--out", "data.csv"],
    "train": ["--data", "data.csv"],
}
_OUT = {
    "montecarlo": "other.npz",
    "simulate": "run.npz",
    "paper": "other-out",
    "dataset": "other.csv",
    "train": "other-model",
}


def _base_without(name: str, action: argparse.Action) -> list[str]:
    """``name``'s `_BASE` without ``action``'s own option (and its value): so that the option can be set
    from a file, which a flag would beat."""
    base, out = _BASE.get(name, []), []
    k = 0
    while k < len(base):
        if base[k] in action.option_strings:
            k += 2
            continue
        out.append(base[k])
        k += 1
    return out


def _argv(name: str, action: argparse.Action, default: Any, tmp_path: Path) -> list[str]:
    """The command line that sets ``action``'s key to something other than its default."""
    flag = action.option_strings[0]
    if action.nargs == 0:
        return [flag]
    if action.dest == "zenoh_config":
        path = tmp_path / "zenoh.json5"
        path.write_text("{}\n")
        return [flag, str(path)]
    if action.dest == "zenoh_role_config":
        path = tmp_path / "plant.json5"
        path.write_text("{}\n")
        return [flag, f"plant={path}"]
    if action.dest == "out":
        return [flag, _OUT[name]]
    if action.dest in _VALUES:
        return [flag, _VALUES[action.dest]]
    if action.choices:
        return [flag, next(str(c) for c in action.choices if c != default)]
    if isinstance(default, bool) or not isinstance(default, int | float | type(None)):
        raise AssertionError(f"{name} {flag}: give the test a value for it ({default!r})")
    if action.type is int or (isinstance(default, int) and action.type is not float):
        return [flag, str((default or 2) + 1)]
    return [flag, repr(default * 2 if default else 7.5)]


def _toml(key: str, value: Any) -> str:
    def literal(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, enum.Enum):
            return json.dumps(v.value)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, tuple | list):
            return "[" + ", ".join(literal(e) for e in v) + "]"
        return repr(v)

    *tables, last = key.split(".")
    if key == "zenoh_role_config":
        return f"[zenoh_role_config]\nplant = {literal(value.plant)}\n"
    return "".join(f"[{t}]\n" for t in tables) + f"{last} = {literal(value)}\n"


def _build(name: str, argv: list[str]) -> Any:
    args = cli.subcommand_parser(name).parse_args(argv)
    if name == "up":
        return up.config_from_args(args)
    return options.build_config(cli.config_class(name), args)  # type: ignore[arg-type]


@pytest.mark.parametrize("name", DOCUMENTED)
def test_the_config_key_in_each_help_lands_from_a_config_file(name: str, tmp_path: Path) -> None:
    parser = cli.subcommand_parser(name)
    cls = cli.config_class(name)
    for action in _options(parser):
        base = _base_without(name, action)  # a flag would beat the file
        key = NOTES.search(action.help or "")["key"]  # type: ignore[index]
        default = options.config_default(cls, key)  # type: ignore[arg-type]
        extra = ["--no-router"] if (name, action.dest) == ("up", "zenoh_connect") else []
        from_flag = _dotted(_build(name, [*base, *extra, *_argv(name, action, default, tmp_path)]), key)
        assert from_flag != default, (name, key)
        path = tmp_path / f"{action.dest}.toml"
        path.write_text(_toml(key, from_flag))
        from_file = _dotted(_build(name, [*base, *extra, "--config", str(path)]), key)
        assert from_file == from_flag, (name, key)


# ------------------------------------------------------------------------------ the README's common options


def _readme_paragraph() -> str:
    text = (ROOT / "README.md").read_text()
    start = text.index("Every command takes")
    return text[start : text.index("\n\n", text.index("|---|", start))] + "\n"


def test_the_readme_says_which_command_takes_which_common_option() -> None:
    assert cli.common_options_table() in _readme_paragraph()


def test_every_command_takes_config_set_and_log_level() -> None:
    for command in cli.SUBCOMMANDS:
        flags = {s for a in cli.subcommand_parser(command.name)._actions for s in a.option_strings}
        assert {"--config", "--set", "--log-level"} <= flags, command.name


def test_the_table_tells_sim_time_from_wall_time() -> None:
    rows = {line.split(" | ")[0].strip("| `"): line for line in cli.common_options_table().splitlines()}
    assert rows["quav plant"] == (
        "| `quav plant` | yes | sim time | `--zenoh-mode`, `--zenoh-connect`, `--zenoh-listen`, `--zenoh-config` |"
    )
    assert rows["quav predictor"].split(" | ")[1:3] == ["—", "wall time (`max_runtime_s`)"]
    assert rows["quav router"] == (
        "| `quav router` | — | wall time (`max_runtime_s`) | `--zenoh-connect` (routers to mesh with), "
        "`--zenoh-listen`, `--zenoh-config` |"
    )


@pytest.mark.parametrize("name", ["predictor", "alerts", "router"])
def test_duration_bounds_a_process_without_sim_time_in_wall_seconds(name: str) -> None:
    config = _build(name, ["--duration", "2.5"])
    assert config.max_runtime_s == 2.5
    assert _build(name, ["--max-runtime", "3"]).max_runtime_s == 3.0  # the older name still works


def test_record_duration_is_sim_time() -> None:
    assert _build("record", ["--duration", "4"]).duration_s == 4.0


# ------------------------------------------------------------------------------------------------ --speed

REAL_TIME = (
    "speed 1.0 (real time: scenario {} waits on the ground for a ground station or an external firmware to "
    "fly it; --speed max to run flat out)"
)
BATCH = "speed max (as fast as the controller answers: scenario {} flies itself, a batch run; --speed 1.0 for real time)"


@pytest.mark.parametrize("name", shipped("scenarios"))
def test_auto_speed_is_real_time_exactly_where_a_ground_station_or_px4_flies(name: str) -> None:
    scenario = load_scenario(name)
    line = str(options.pacing("auto", scenario=scenario.name, autostart=scenario.autostart))
    assert line == (REAL_TIME if name in ("interactive", "external") else BATCH).format(name)


@pytest.mark.parametrize(
    ("speed", "line"),
    [
        ("max", "speed max (as fast as the controller answers, as given)"),
        (1.0, "speed 1.0 (real time, as given)"),
        (2.0, "speed 2.0 (2x real time, as given)"),
    ],
)
def test_a_given_speed_says_so(speed: float | str, line: str) -> None:
    assert str(options.pacing(speed, scenario="interactive", autostart=False)) == line


def test_the_plant_and_up_default_to_auto() -> None:
    assert _build("plant", []).speed == "auto"
    assert _build("up", []).speed == "auto"
    assert _build("plant", ["--speed", "auto"]).speed == "auto"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--set", "speed='fast'"], "command line: key 'speed': must be 'auto', 'max' or a finite number > 0, got 'fast'"),
        (["--set", "speed=0"], "command line: key 'speed': must be 'auto', 'max' or a finite number > 0, got 0.0"),
        (["--set", "speed=-1.5"], "command line: key 'speed': must be 'auto', 'max' or a finite number > 0, got -1.5"),
    ],
)  # fmt: skip
@pytest.mark.parametrize("name", ["plant", "up"])
def test_a_bad_speed_in_a_config_is_one_exact_line(name: str, argv: list[str], message: str) -> None:
    with pytest.raises(ConfigError) as info:
        _build(name, argv)
    assert str(info.value) == message


def test_a_bad_speed_flag_is_an_argparse_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        cli.main(["plant", "--speed", "fast"])
    assert info.value.code == 2
    assert "quav plant: error: argument --speed: expected 'auto', 'max' or a number, got 'fast'" in (
        capsys.readouterr().err
    )


@pytest.mark.slow
def test_the_plant_says_its_speed_and_why_before_it_is_ready() -> None:
    """A real `quav plant` on instance 40 (TCP 4600), no zenoh: the speed line comes before "listening"."""
    env = {**os.environ, "QUAV_TICK_PROFILE": "0"}
    argv = [sys.executable, "-m", "quav_sitl.tools.cli", "plant", "--scenario", "interactive", "--instance", "40",
            "--no-truth", "--set", "max_runtime_s=0.5"]  # fmt: skip
    run = subprocess.run(argv, capture_output=True, text=True, timeout=110, env=env)
    assert run.returncode == 0, run.stderr
    lines = [line.split(" INFO ", 1)[-1] for line in run.stderr.splitlines()]
    speed = lines.index(REAL_TIME.format("interactive"))
    listening = next(
        k for k, line in enumerate(lines) if line.startswith("plant listening on tcp 127.0.0.1:4600")
    )
    assert speed < listening
