"""The README's install and test commands are the ones CI runs, and its commands parse."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from quav_sitl.tools import cli

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _block_after(heading: str) -> str:
    section = README.split(f"## {heading}\n", 1)[1]
    return re.search(r"```sh\n(.*?)```", section, re.S).group(1).strip()


def test_ci_runs_exactly_the_readme_install_and_test_commands() -> None:
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    for heading in ("Install", "Test"):
        command = _block_after(heading)
        marker = ci.index(f"# README: {heading.lower()}")
        following = [line for line in ci[marker + 1 :] if line and not line.startswith(("#", "set "))]
        assert following[0] == command, f"README {heading} command differs from .ci/run"


def test_ci_installs_pinned_torch_first() -> None:
    ci = (ROOT / ".ci" / "run").read_text()
    assert ci.index("torch==2.13.0") < ci.index("# README: install")


@pytest.mark.parametrize("line", [m for m in re.findall(r"`(quav [^`]+)`", README) if "{" not in m])
def test_every_quav_command_in_the_readme_parses(line: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = shlex.split(line)[1:]
    name = argv[0] if argv and not argv[0].startswith("-") else None
    if name is None:
        return
    assert name in {c.name for c in cli.SUBCOMMANDS}, f"README names an unknown command: {line}"
    with pytest.raises(SystemExit) as info:
        cli.main([*argv, "--help"])
    assert info.value.code == 0, capsys.readouterr().err


def _block_commands() -> list[str]:
    """Every `.venv/bin/quav …` line of the README's shell blocks (comments dropped)."""
    lines = []
    for block in re.findall(r"```sh\n(.*?)```", README, re.S):
        for line in block.splitlines():
            line = line.split(" #", 1)[0].strip()
            if line.startswith(".venv/bin/quav "):
                lines.append(line.removeprefix(".venv/bin/"))
    return lines


@pytest.mark.parametrize("line", _block_commands())
def test_every_quav_command_in_the_readme_shell_blocks_parses(
    line: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = shlex.split(line)[1:]
    if not argv or argv[0].startswith("-"):
        return
    with pytest.raises(SystemExit) as info:
        cli.main([*argv, "--help"])
    assert info.value.code == 0, capsys.readouterr().err


@pytest.mark.slow
def test_the_quick_start_runs_as_written_for_a_bounded_time(tmp_path: Path) -> None:
    """`quav up` from the README's quick start, as written, plus a sim-time bound and private ports."""
    import socket
    import subprocess
    import sys

    quick = next(line for line in _block_commands() if line.startswith("quav up "))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        router = s.getsockname()[1]
    extra = ["--duration", "3", "--instance", "60", "--zenoh-listen", f"tcp/127.0.0.1:{router}"]
    proc = subprocess.run(
        [sys.executable, "-m", "quav_sitl.tools.cli", *shlex.split(quick)[1:], *extra],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "quav up: the stack is ready" in proc.stdout
    assert "every plant has flown its run" in proc.stderr


def test_the_readme_names_every_shipped_scenario_vehicle_gains_and_noise_file() -> None:
    table = README[README.index("### Scenarios and parameter files") :]
    rows = {line.split("|")[1].strip(): line for line in table.splitlines() if line.startswith("| ")}
    data = ROOT / "quav_sitl" / "data"
    for kind in ("scenarios", "vehicles", "gains", "noise"):
        for path in sorted((data / kind).glob("*.toml")):
            assert f"`{path.stem}`" in rows[kind], f"README's {kind} row leaves out {path.stem}"
