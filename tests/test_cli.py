"""The `quav` dispatcher: help for every subcommand, exit codes and messages for bad arguments."""

from __future__ import annotations

import argparse
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from quav_sitl.contracts.config import ConfigError
from quav_sitl.tools import cli
from quav_sitl.tools.options import add_common_arguments, build_config
from quav_sitl.tools.zenoh_io import ZenohOptions

NAMES = [c.name for c in cli.SUBCOMMANDS]


def test_every_design_subcommand_is_registered() -> None:
    assert set(NAMES) == {
        "up", "router", "plant", "controller", "predictor", "simulate", "paper", "dataset", "montecarlo",
        "record", "train", "alerts",
    }  # fmt: skip


def test_top_level_help_lists_every_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        cli.main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for name in NAMES:
        assert f"    {name}" in out


@pytest.mark.parametrize("name", NAMES)
def test_each_subcommand_help_explains_itself(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        cli.main([name, "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: quav {name}")
    assert "--config FILE.toml" in out and "--set KEY=VALUE" in out
    command = next(c for c in cli.SUBCOMMANDS if c.name == name)
    assert command.description.split()[0] in out


def test_no_arguments_prints_help_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main([]) == 2
    assert "usage: quav" in capsys.readouterr().err


def test_unknown_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        cli.main(["fly"])
    assert info.value.code == 2
    assert "quav: error: argument COMMAND: invalid choice: 'fly'" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["plant", "--instance", "-1"], "quav plant: error: argument --instance: must be >= 0, got -1"),
        (["plant", "--instance", "one"], "quav plant: error: argument --instance: expected a whole number, got 'one'"),
        (["plant", "--duration", "0"], "quav plant: error: argument --duration: must be a finite number > 0, got 0"),
        (["plant", "--duration", "soon"], "quav plant: error: argument --duration: expected a number of seconds, got 'soon'"),
        (["record", "--zenoh-mode", "mesh"], "quav record: error: argument --zenoh-mode: invalid choice: 'mesh'"),
        (["router", "--instance", "1"], "quav router: error: unrecognized arguments: --instance 1"),
    ],
)  # fmt: skip
def test_bad_arguments_exit_2_with_a_message(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    assert message in capsys.readouterr().err


def test_console_script_and_python_m_entry_points() -> None:
    quav = Path(sys.executable).with_name("quav")
    assert quav.exists(), "the console script is installed beside the interpreter"
    out = subprocess.run([str(quav), "--version"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.startswith("quav ")
    for package, name in (
        ("quav_sitl", "plant"),
        ("firmware_bridge", "controller"),
        ("predictor_service", "predictor"),
    ):
        run = subprocess.run(
            [sys.executable, "-m", package, "--help"], capture_output=True, text=True, timeout=60
        )
        assert run.returncode == 0, run.stderr
        assert run.stdout.startswith(f"usage: quav {name}")


def test_help_does_not_import_heavy_packages() -> None:
    code = (
        "import sys; from quav_sitl.tools import cli\n"
        "try:\n    cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in ('torch', 'zenoh', 'matplotlib', 'firmware_bridge', 'predictor_service')"
        " if m in sys.modules))"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.stdout.strip().splitlines()[-1] == "[]"


# --------------------------------------------------------------------- config assembly


@dataclass(frozen=True)
class _Demo:
    scenario: str = "hover"
    instance: int = 0
    duration_s: float | None = None
    log_level: str = "INFO"
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    scenario_overrides: dict[str, Any] = field(default_factory=dict)


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_common_arguments(parser)
    parser.add_argument("--scenario", default=argparse.SUPPRESS)
    return parser.parse_args(argv)


def test_config_precedence_defaults_file_flags_set(tmp_path: Path) -> None:
    path = tmp_path / "run.toml"
    path.write_text('scenario = "alert-ramp"\ninstance = 3\nduration_s = 7.0\n[zenoh]\nmode = "peer"\n')
    assert build_config(_Demo, _parse([])) == _Demo()
    config = build_config(_Demo, _parse(["--config", str(path)]))
    assert (config.scenario, config.instance, config.duration_s, config.zenoh.mode) == (
        "alert-ramp",
        3,
        7.0,
        "peer",
    )
    config = build_config(
        _Demo, _parse(["--config", str(path), "--instance", "1", "--zenoh-connect", "tcp/127.0.0.1:1"])
    )
    assert (config.instance, config.zenoh.connect) == (1, ("tcp/127.0.0.1:1",))
    config = build_config(_Demo, _parse(["--config", str(path), "--instance", "1", "--set", "instance=2"]))
    assert config.instance == 2


def test_set_keys_outside_the_config_go_to_the_scenario() -> None:
    config = build_config(
        _Demo, _parse(["--set", "gains.smc.c1=5", "--set", "seed=9", "--set", "log_level=DEBUG"])
    )
    assert config.scenario_overrides == {"gains": {"smc": {"c1": 5}}, "seed": 9}
    assert config.log_level == "DEBUG"


def test_bad_config_file_key_is_named(tmp_path: Path) -> None:
    path = tmp_path / "run.toml"
    path.write_text("instance = -2.5\n")
    with pytest.raises(ConfigError) as info:
        build_config(_Demo, _parse(["--config", str(path)]))
    assert str(info.value) == "run.toml and command line: key 'instance': must be an integer, got float"


def test_bad_zenoh_endpoint_is_a_clean_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["record", "--zenoh-connect", "localhost"]) == 2
    err = capsys.readouterr().err
    assert err == (
        "quav record: error: command line: key 'zenoh': zenoh endpoint 'localhost' must look like "
        "tcp/127.0.0.1:7447\n"
    )
